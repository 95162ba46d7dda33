"""The shipped Foxglove layout names what rmdata's MCAP files hold; ``rmdata info --plot`` draws the numbers of the
folder."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

from rmdata.cli.main import main
from rmdata.collect.episode import TIMING_KEYS
from rmdata.format import store
from rmdata.testing.episodes import make_test_episode
from rmdata.view.foxglove_layout import layout
from rmdata.view.plots import STAGES, collect_stats


def _panel_ids(tree) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    return _panel_ids(tree["first"]) + _panel_ids(tree["second"])


def test_the_foxglove_layout_shows_the_topics_the_files_hold(tmp_path, capsys):
    assert main(["foxglove-layout"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == layout()
    path = store.write_episode(tmp_path, make_test_episode(3))
    with open(path, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    config = printed["configById"]
    ids = _panel_ids(printed["layout"])
    assert sorted(ids) == sorted(config)  # every panel placed once, nothing placed that is not configured
    named = {c["topicPath"] for k, c in config.items() if k.startswith("RawMessages!")}
    named |= {config["Image!rmdata"]["imageMode"]["imageTopic"]} | set(config["3D!rmdata"]["topics"])
    assert named <= topics, named - topics
    assert {"/rmdata/user_turn", "/rmdata/assistant_turn", "/rmdata/hint", "/camera/image", "/scene/parts",
            "/tf"} <= named
    assert any(k.startswith("Image!") for k in ids) and any(k.startswith("3D!") for k in ids)


def test_info_plot_draws_the_folders_numbers(tmp_path, capsys):
    data = tmp_path / "data"
    for i, n in enumerate((2, 3, 4)):
        store.write_episode(data, make_test_episode(n, episode_id=f"ep_{i + 1:06d}", tag=f"p{i}",
                                                     task="pick_cube" if i else "stack_cube"))
    out = tmp_path / "plot.png"
    assert main(["info", str(data), "--plot", str(out)]) == 0
    assert f"plot       {out}" in capsys.readouterr().out
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    s = collect_stats(data)
    assert s["tasks"] == {"stack_cube": [1, 1], "pick_cube": [2, 2]}
    assert sorted(s["rounds"]) == [2, 3, 4]
    eps = [store.load_episode(p) for p in store.episode_files(data)]
    assert sorted(s["hints"]) == sorted(sum(r.hint is not None for r in e.rounds) for e in eps)
    assert STAGES == TIMING_KEYS  # the stages drawn are the ones the collector times
    rounds = [r for e in eps if e.meta.task == "pick_cube" for r in e.rounds]
    assert s["stages"]["pick_cube"]["sim"] == sum(r.timings.get("sim", 0.0) for r in rounds) / len(rounds)


@pytest.mark.proc
def test_the_view_cli_serves_and_explains_its_errors(tmp_path, capsys):
    import re
    import signal
    import subprocess
    import sys

    import httpx

    store.write_episode(tmp_path / "d", make_test_episode(2))
    proc = subprocess.Popen([sys.executable, "-m", "rmdata", "view", str(tmp_path / "d"), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        url = re.search(r"http://127\.0\.0\.1:\d+/", line).group(0)
        assert "1 episode file(s)" in line
        assert httpx.get(url + "api/episodes", timeout=30).json()["total"] == 1
    finally:
        proc.send_signal(signal.SIGINT)  # Ctrl-C: a clean stop
        assert proc.wait(timeout=30) == 0
    assert main(["view", str(tmp_path / "nothing")]) == 2
    assert "is not a folder of episodes" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "d"), "--port", "70000"]) == 2
    assert "between 0 and 65535" in capsys.readouterr().err
