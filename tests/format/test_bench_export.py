"""The export benchmark's floors stay comparable with the exports they are measured against: the plain rosbags loop
of ``benchmarks/_export_rosbag.py`` must write byte for byte the messages ``export_rosbag`` writes (its ``run`` checks
that after timing, and raises when the export changed and the loop did not follow)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from rmdata.format.store import write_episode
from rmdata.testing.episodes import make_test_episode

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture
def bench_rosbag(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import _export_rosbag

    yield _export_rosbag
    sys.modules.pop("_export_rosbag", None)


def test_plain_rosbag_loop_writes_the_exports_messages(bench_rosbag, tmp_path):
    src = tmp_path / "dataset"
    for i in range(2):  # calibrated frames (intrinsic and extrinsic recorded), with hints and a parse error
        ep = make_test_episode(3, episode_id=f"ep_{i + 1:06d}", tag=f"b{i}", image_format="jpeg",
                               image_size=(64, 48), noise_images=True)
        assert ep.rounds[0].image.intrinsic is not None
        write_episode(src, ep)
    result = bench_rosbag.run(src, tmp_path / "work", repeats=1)  # raises unless both wrote the same bytes
    assert result["messages"] > 0 and result["ratio"] > 0


def test_a_differing_message_is_caught(bench_rosbag, tmp_path, monkeypatch):
    src = tmp_path / "dataset"
    write_episode(src, make_test_episode(2, image_format="jpeg", image_size=(64, 48), noise_images=True))
    plain = bench_rosbag._plain_export

    def drifted(episodes, out, ts):  # the loop as it was before calibrations were recorded
        for ep in episodes:
            for r in ep.rounds:
                if r.image is not None:
                    object.__setattr__(r.image, "intrinsic", None)
        return plain(episodes, out, ts)

    monkeypatch.setattr(bench_rosbag, "_plain_export", drifted)
    with pytest.raises(RuntimeError, match="did not write the same messages"):
        bench_rosbag.run(src, tmp_path / "work", repeats=1)
