"""rmdata's LeRobot export against LeRobot's own recording loop, on the same frames, in one run.

rmdata:  ``export_lerobot`` over the source folder: reads and decodes every episode file (in a thread, one episode
         ahead), writes batches of episodes into a staging dataset (create or resume, add_frame, save_episode per
         episode, finalize) and publishes each batch (the crash safety).
lerobot: the plain loop a LeRobot user writes: one ``create``, ``add_frame`` per frame, ``save_episode`` per episode,
         one ``finalize``, fed the frames rmdata builds (``episode_frames``), decoded beforehand (``read_s``).
Both use the same features (``lerobot_features``), image mode, fps, streaming encoding and video backend, after a
warm-up episode, with LeRobot imported before either clock starts; they take turns, 3 times each, and each side's
best time counts. ``ratio`` = rmdata_fps / lerobot_fps: what the
reading, decoding and per-batch crash safety cost, at 1.0 none.

    .venv/bin/python benchmarks/_export_lerobot.py --episodes 10 --rounds 6 --size 256x192 --image-format jpeg
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from rmdata.format.export import ExportSelection, iter_selected
from rmdata.format.lerobot_export import VIDEO_BACKEND, LeRobotExportConfig, export_lerobot
from rmdata.format.lerobot_frames import episode_frames, lerobot_features


def _plain_loop(episodes: list[list[dict[str, Any]]], features: dict, root: Path, cfg: LeRobotExportConfig) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.utils import SuppressProgressBars

    video = cfg.image_mode == "video"
    ds = LeRobotDataset.create(cfg.repo_id, cfg.fps, features, root=root, use_videos=video,
                               video_backend=VIDEO_BACKEND, streaming_encoding=video)
    with SuppressProgressBars():
        for frames in episodes:
            for frame in frames:
                ds.add_frame(dict(frame))  # add_frame pops "task": keep the prepared frames intact
            ds.save_episode()
    ds.finalize()


def run(source_dir: Path, work: Path, image_mode: str = "video", repeats: int = 3) -> dict[str, float]:
    """Export ``source_dir`` both ways into folders under ``work``; frames per second of each (best of ``repeats``)
    and their ratio."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401  (its ~10 s import stays off the clocks)

    work = Path(work)
    sel = ExportSelection(Path(source_dir))
    cfg = LeRobotExportConfig(sel, work / "rmdata", image_mode=image_mode)
    t = time.perf_counter()
    sources = list(iter_selected(sel))
    if not sources:
        raise ValueError(f"{source_dir} holds no selected episode")
    features = lerobot_features(sources[0].episode, image_mode)
    episodes = [list(episode_frames(s.episode, features)) for s in sources]
    read_s = time.perf_counter() - t
    frames = sum(len(e) for e in episodes)

    _plain_loop(episodes[:1], features, work / "warmup", cfg)  # first encoder and writer set-up off the clocks

    # The two take turns, ``repeats`` times each, into fresh folders, and each side's best time counts: a shared
    # machine's slow moments then fall on both rather than on whichever ran second.
    rmdata_s = lerobot_s = float("inf")
    for i in range(repeats):
        t = time.perf_counter()
        summary = export_lerobot(replace(cfg, out=work / f"rmdata-{i}"))
        rmdata_s = min(rmdata_s, time.perf_counter() - t)
        assert summary.items == frames, (summary.items, frames)
        t = time.perf_counter()
        _plain_loop(episodes, features, work / f"lerobot-{i}", cfg)
        lerobot_s = min(lerobot_s, time.perf_counter() - t)
    rmdata_fps, lerobot_fps = frames / rmdata_s, frames / lerobot_s
    return {"rmdata_fps": rmdata_fps, "lerobot_fps": lerobot_fps, "ratio": rmdata_fps / lerobot_fps,
            "frames": float(frames), "episodes": float(len(episodes)), "read_s": read_s, "rmdata_s": rmdata_s,
            "lerobot_s": lerobot_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--size", default="256x192", help="image size in pixels: WIDTHxHEIGHT, or one side (square)")
    ap.add_argument("--image-format", default="jpeg", choices=("jpeg", "png"), help="how the source images are stored")
    ap.add_argument("--image-mode", default="video", choices=("video", "images"))
    args = ap.parse_args()
    width, _, height = args.size.partition("x")
    size = (int(width), int(height or width))

    from rmdata.format import store
    from rmdata.testing.episodes import make_test_episode

    with tempfile.TemporaryDirectory(prefix="rmdata-bench-lerobot-") as tmp:
        source = Path(tmp) / "source"
        for i in range(args.episodes):
            store.write_episode(source, make_test_episode(args.rounds, episode_id=f"ep_{i + 1:06d}", tag=f"b{i}",
                                                          image_format=args.image_format, image_size=size,
                                                          noise_images=True))
        res = run(source, Path(tmp) / "work", args.image_mode)
    print(f"{int(res['episodes'])} episodes, {int(res['frames'])} frames, {size[0]}x{size[1]} {args.image_format} "
          f"-> {args.image_mode}: "
          f"rmdata {res['rmdata_fps']:.1f} frames/s ({res['rmdata_s']:.2f} s, reading ~{res['read_s']:.2f} s), "
          f"LeRobot's loop {res['lerobot_fps']:.1f} frames/s ({res['lerobot_s']:.2f} s), ratio {res['ratio']:.2f}")


if __name__ == "__main__":
    main()
