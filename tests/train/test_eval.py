"""``rmdata eval``: the policy alone against the real simulators, rates computed from the episodes on disk, resumed
runs, and the paper-shaped report. The end-to-end test drives a real stub OpenAI server process whose script makes
every episode answer malformed, then unreachable, then as the oracle, so the rates are known in advance."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rmdata.errors import ConfigError
from rmdata.train.eval import (
    RESULTS_CSV,
    RESULTS_JSON,
    CellResult,
    EvalConfig,
    EvalResults,
    load_results,
    plan_cells,
    resolve_tasks,
    run_eval,
    wilson_interval,
    write_results,
)
from rmdata.train.report import PAPER_ROWS, QUOTED, build_tables, render_markdown, write_report

MALFORMED = "<think>\nI move down.\n</think>\n<answer>\nACTION: np.array([0.1, 0.2])\n</answer>"
UNREACHABLE = ("<think>\nI go far away.\n</think>\n<answer>\nACTION: np.array([3.0, 3.0, 3.0, 0.0, 0.0, -1.0, 0.0, "
               "1.0, 0.0, 0])\n</answer>")


def test_wilson_interval_matches_its_formula_and_edges():
    lo, hi = wilson_interval(10, 20)
    assert (round(lo, 4), round(hi, 4)) == (0.2993, 0.7007)  # the textbook value for 10/20
    lo, hi = wilson_interval(0, 30)
    assert lo == 0.0 and 0.10 < hi < 0.12  # not empty at zero successes
    lo, hi = wilson_interval(30, 30)
    assert hi == 1.0 and 0.88 < lo < 0.90
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_tasks_views_and_groups():
    assert resolve_tasks("simpler") == ["lift_can", "move_near", "stack_cube", "put_carrot_on_plate",
                                        "put_spoon_on_towel", "open_drawer", "close_drawer"]
    assert resolve_tasks("metaworld,mw_stack,lift_can") == ["mw_grasp_basketball", "mw_soccer", "mw_stack",
                                                            "mw_close_drawer", "lift_can"]
    with pytest.raises(ConfigError, match="unknown task"):
        resolve_tasks("lift_can,nope")
    cells = plan_cells(EvalConfig(tasks="mw_stack,lift_can", views=("1", "2")))
    assert cells == [("mw_stack", "1"), ("mw_stack", "2"), ("lift_can", "default")]
    with pytest.raises(ConfigError, match="view '7'"):
        plan_cells(EvalConfig(tasks="mw_stack", views=("7",)))


@pytest.mark.sim
@pytest.mark.proc
def test_eval_against_a_stub_server_counts_what_the_stub_was_told(tmp_path):
    """Two tasks x 3 episodes, 3 rounds each: every episode's first answer does not parse, its second asks for a pose
    3 m away, its third is the oracle's; so a third of the rounds fail to parse, a third are unreachable, and no
    episode succeeds in three rounds. A rerun asks the server nothing; another policy into the folder is refused."""
    from rmdata.testing.stub_server import launch

    script = [{"text": MALFORMED}, {"text": UNREACHABLE}, {"oracle": True}]
    out = tmp_path / "run"
    with launch(script, tmp_path / "stub", cycle=True) as stub:
        cfg = EvalConfig(out=out, policy="openai", policy_url=stub.url, policy_model="stub-model",
                         policy_options={"max_retries": 0}, tasks="lift_cube,stack_cube", episodes=3, max_rounds=3,
                         seed=5, progress=False)
        results = run_eval(cfg)
        asked = len(stub.requests())
        assert asked == 2 * 3 * 3
        again = run_eval(cfg)
        assert len(stub.requests()) == asked  # resumed: nothing left to run
    assert [c.task for c in results.cells] == ["lift_cube", "stack_cube"]
    for c in results.cells:
        assert (c.episodes, c.planned, c.rounds, c.successes) == (3, 3, 9, 0)
        assert c.seeds == (5, 6, 7) and c.missing_seeds == ()
        assert c.parse_failure_rate == pytest.approx(1 / 3)
        assert c.unreachable_rate == pytest.approx(1 / 3)
        assert c.mean_rounds == 3.0 and c.mean_seconds > 0
        assert c.ci95 == pytest.approx(wilson_interval(0, 3))
    on_disk = json.loads((out / RESULTS_JSON).read_text())
    assert on_disk["cells"][0]["parse_failure_rate"] == pytest.approx(1 / 3)
    assert on_disk["policy"] == {"name": "openai", "model": "stub-model", "url": results.policy["url"],
                                 "options": {"max_retries": 0}}
    assert again.cells == results.cells
    csv_lines = (out / RESULTS_CSV).read_text().splitlines()
    assert csv_lines[0].startswith("task,view,episodes") and len(csv_lines) == 3
    # every episode is kept, failures included, as a dataset folder per cell
    assert len(list((out / "episodes" / "lift_cube").rglob("*.mcap"))) == 3
    with pytest.raises(ConfigError, match="another policy"):
        run_eval(EvalConfig(out=out, tasks="lift_cube", episodes=3, max_rounds=3, seed=5, progress=False))


def _results(rates: dict[tuple[str, str], tuple[int, int]], name: str = "scripted",
             representation: str = "axis") -> EvalResults:
    cells = tuple(CellResult(task=t, view=v, episodes=n, planned=n, successes=k, success_rate=k / n,
                             ci95=wilson_interval(k, n), mean_rounds=5.0, mean_seconds=2.0, rounds=5 * n,
                             parse_failure_rate=0.0, unreachable_rate=0.0, seeds=tuple(range(n)))
                  for (t, v), (k, n) in rates.items())
    return EvalResults(policy={"name": name, "model": None, "url": None, "options": {}},
                       representation=representation, seed=0, episodes=20, max_rounds=15, rmdata_version="x",
                       created="2026-01-01T00:00:00+00:00", cells=cells)


def test_report_of_two_runs_puts_both_rows_in_one_table(tmp_path):
    a, b = tmp_path / "oracle", tmp_path / "model"
    write_results(a, _results({("lift_can", "default"): (20, 20), ("move_near", "default"): (15, 20),
                               ("mw_stack", "1"): (10, 20), ("mw_stack", "2"): (8, 20)}))
    write_results(b, _results({("lift_can", "default"): (5, 20)}, name="openai"))
    files = write_report([a, b], tmp_path / "report", paper=True)
    lines = files.text.splitlines()
    assert lines[0].startswith("Table 1 layout")
    row_a = next(x for x in lines if x.startswith("oracle (scripted)"))
    assert "100.0" in row_a and "75.0" in row_a and "87.5*2" in row_a  # the average of the two tasks it covers
    assert any(x.startswith("model (openai)") and "25.0" in x for x in lines)
    assert any(x.startswith(f"ReasonManip SFT {QUOTED}") and "40.0" in x for x in lines)  # 280/7, the paper's
    assert any(x.startswith("Table 2 layout") for x in lines) and "50.0" in files.text
    assert "Table 4" not in files.text  # no Euler run
    md = files.markdown.read_text()
    assert "| oracle (scripted) | 100.0 (84–100, n=20) | 75.0 (53–89, n=20) |" in md
    assert files.png is not None and files.png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = files.csv.read_text().splitlines()
    assert rows[0].startswith("table,row,column,success_pct") and any(",yes" in r for r in rows)
    assert sum(PAPER_ROWS["table1"][f"ReasonManip SFT+GRPO {QUOTED}"]) / 7 == pytest.approx(45.43, abs=0.01)


def test_an_euler_run_adds_the_table_4_layout():
    runs = [(Path("axis"), _results({("lift_can", "default"): (19, 20)})),
            (Path("euler"), _results({("lift_can", "default"): (9, 20)}, representation="euler"))]
    t4 = next(t for t in build_tables(runs) if t.key == "table4")
    assert [lab for lab, _ in t4.rows] == ["axis (scripted) [axis]", "euler (scripted) [euler]"]
    assert "| euler (scripted) [euler] | 45.0" in render_markdown([t4])


@pytest.mark.proc
def test_report_refuses_a_folder_without_results(tmp_path):
    with pytest.raises(ConfigError, match="not an `rmdata eval` run folder"):
        load_results(tmp_path)
    p = subprocess.run([sys.executable, "-m", "rmdata", "eval", "report", str(tmp_path)], capture_output=True,
                       text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "results.json" in p.stderr
