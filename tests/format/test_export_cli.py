"""`rmdata export` end to end: the target's files, the summary line, and the dataset card beside the export."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import pytest

from rmdata.format.store import write_episode
from rmdata.testing.episodes import make_test_episode


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rmdata", *args], capture_output=True, text=True, timeout=300)


def _source(tmp_path):
    ds = tmp_path / "src"
    for k in range(2):
        ep = make_test_episode(3, episode_id=f"ep_{k + 1:06d}", tag=f"e{k}", image_format="jpeg")
        write_episode(ds, replace(ep, meta=replace(ep.meta, episode_id=f"ep_{k + 1:06d}")))
    return ds


@pytest.mark.proc
def test_export_writes_the_target_and_its_card(tmp_path):
    src = _source(tmp_path)
    out = tmp_path / "bags"
    p = run("export", str(src), "--to", "rosbag2", "--out", str(out), "--no-progress")
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("rosbag2: 2 episodes exported") and str(out) in p.stdout
    assert len([d for d in out.iterdir() if d.is_dir() and not d.name.startswith(".")]) == 2
    card = (out / "README.md").read_text()
    assert card.startswith("---\nlicense:") and "2 episodes (2 successful, 100 %) with 6 rounds" in card
    assert "AnyReader" in card and "- rosbag2" in card
    again = run("export", str(src), "--to", "rosbag2", "--out", str(out), "--no-progress")
    assert again.returncode == 0 and "0 episodes exported, 2 already there" in again.stdout, again.stdout


@pytest.mark.proc
def test_export_refuses_what_it_cannot_do_without_a_traceback(tmp_path):
    src = _source(tmp_path)
    p = run("export", str(tmp_path / "missing"), "--to", "trl", "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "missing" in p.stderr and "Traceback" not in p.stderr
    p = run("export", str(src), "--to", "parquet", "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "invalid choice" in p.stderr
    p = run("export", "--help")
    assert p.returncode == 0 and all(t in p.stdout for t in ("lerobot", "rosbag1", "llamafactory", "qwen-vl"))
