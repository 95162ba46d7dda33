"""`rmdata validate` on exports: a clean export of the bundled rm65 set passes, and each kind of damage is found."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from rmdata.format.export import ExportSelection
from rmdata.format.export_check import check_export, export_kind
from rmdata.format.exporters import ExportRequest, run_export

RM65 = Path(__file__).resolve().parents[2] / "datasets" / "rm65"


def _export(tmp_path, target, **kw) -> Path:
    out = tmp_path / target
    run_export(ExportRequest(target=target, selection=ExportSelection(RM65, tasks=("stack_cube",)), out=out, **kw))
    return out


def test_a_clean_sft_export_passes_and_damage_is_found(tmp_path):
    out = _export(tmp_path, "qwen-vl")
    assert export_kind(out) == "sft"
    check = check_export(out)
    assert check.ok, check.problems
    assert check.items == 10
    data = json.loads((out / "data.json").read_text())
    # an ACTION whose axes are not unit as written, one image gone, one sample fewer than the manifest says
    turn = next(m for m in data[0]["conversations"] if m["from"] == "gpt")
    head, action = turn["value"].rsplit("ACTION: np.array([", 1)
    numbers = action.split("]", 1)[0].split(",")
    numbers[5] = " -0.990"  # the longitudinal axis [0, 0, -1] written 1 % short: the parser re-normalises it
    turn["value"] = f"{head}ACTION: np.array([{','.join(numbers)}]{action.split(']', 1)[1]}"
    (out / data[1]["image"][0]).unlink()
    del data[2]
    (out / "data.json").write_text(json.dumps(data))
    problems = " | ".join(check_export(out).problems)
    assert "not unit/orthogonal" in problems and "image file(s) missing" in problems
    assert "9 samples, the manifest says 10" in problems


def test_an_export_is_checked_against_its_source(tmp_path):
    out = _export(tmp_path, "rosbag2")
    assert export_kind(out) == "rosbag" and check_export(out).ok
    # all of rm65's stack_cube episodes, but not its other tasks: the source check counts the rest as missing
    assert "episodes exported" in " ".join(check_export(out, RM65).problems)
    bag = next(p for p in out.iterdir() if p.is_dir() and not p.name.startswith("."))
    (bag / "metadata.yaml").unlink()
    assert any("unfinished" in p for p in check_export(out).problems)
    shutil.rmtree(bag)
    assert check_export(tmp_path).problems == [f"{tmp_path} is not an rmdata export"]
