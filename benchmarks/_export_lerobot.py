"""rmdata's LeRobot export against LeRobot's own recording loop, on the same frames, in one run.

rmdata:  ``export_lerobot`` over the source folder, with its defaults: reads and decodes every episode file (each
         whole before its first frame is written), writes batches of episodes into a staging dataset (create or
         resume, add_frame, save_episode per episode, finalize) and publishes each batch (the crash safety); from
         16 files per core on, one such writer per core (forked processes, each on a contiguous part of the
         files), the parts joined by LeRobot's ``aggregate_datasets``.
lerobot: the plain loop a LeRobot user writes to convert these files, as LeRobot's own recording loop does it: one
         ``create``; per episode, its observations acquired (the file read back with the store's ``load_episode``,
         as the rosbag2 benchmark's plain loop does) and turned into frames (``episode_frames``: the same dicts
         rmdata writes), ``add_frame`` per frame, ``save_episode``; one ``finalize``.
writer:  the same LeRobot calls alone, fed frames decoded before its clock starts: the floor of LeRobot's own work,
         printed so that the cost of reading and of the per-batch crash safety stays visible (``rmdata / writer``).
All use the same features (``lerobot_features``), image mode, fps, streaming encoding and video backend, after a
warm-up episode, with LeRobot imported before any clock starts; they take turns, ``repeats`` times each, and each
side's best time counts. ``ratio`` = rmdata_fps / lerobot_fps (target >= 1.0).

    .venv/bin/python benchmarks/_export_lerobot.py --episodes 10 --rounds 6 --size 256x192 --image-format jpeg
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

from rmdata.format.export import ExportSelection, iter_selected, selected_files
from rmdata.format.lerobot_export import VIDEO_BACKEND, LeRobotExportConfig, export_lerobot
from rmdata.format.lerobot_frames import episode_frames, lerobot_features
from rmdata.format.store import load_episode


def _record(episodes: Iterable[Iterable[dict[str, Any]]], features: dict, root: Path,
            cfg: LeRobotExportConfig) -> None:
    """LeRobot's recording loop, written plainly: the frames of each episode as ``episodes`` yields them."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.utils import SuppressProgressBars

    video = cfg.image_mode == "video"
    ds = LeRobotDataset.create(cfg.repo_id, cfg.fps, features, root=root, use_videos=video,
                               video_backend=VIDEO_BACKEND, streaming_encoding=video)
    with SuppressProgressBars():
        for frames in episodes:
            for frame in frames:
                ds.add_frame(dict(frame))  # add_frame pops "task": keep prepared frames intact
            ds.save_episode()
    ds.finalize()


def run(source_dir: Path, work: Path, image_mode: str = "video", repeats: int = 3) -> dict[str, float]:
    """Export ``source_dir`` the three ways into folders under ``work``; frames per second of each (best of
    ``repeats``) and the ratios."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401  (its ~10 s import stays off the clocks)

    work = Path(work)
    sel = ExportSelection(Path(source_dir))
    cfg = LeRobotExportConfig(sel, work / "rmdata", image_mode=image_mode)
    files = selected_files(sel)
    t = time.perf_counter()
    sources = list(iter_selected(sel, files))
    if not sources:
        raise ValueError(f"{source_dir} holds no selected episode")
    features = lerobot_features(sources[0].episode, image_mode)
    decoded = [list(episode_frames(s.episode, features)) for s in sources]
    read_s = time.perf_counter() - t
    frames = sum(len(e) for e in decoded)

    _record(decoded[:1], features, work / "warmup", cfg)  # first encoder and writer set-up off the clocks

    writers = []

    def rmdata_side(out: Path) -> None:
        summary = export_lerobot(replace(cfg, out=out))
        assert summary.items == frames, (summary.items, frames)
        writers.append(summary.extra["writers"])

    def lerobot_side(out: Path) -> None:
        _record((episode_frames(load_episode(p), features) for p in files), features, out, cfg)

    def writer_side(out: Path) -> None:
        _record(decoded, features, out, cfg)

    # The sides take turns, ``repeats`` times each, into fresh folders, and each side's best time counts: a shared
    # machine's slow moments then fall on all of them rather than on whichever ran last.
    sides: dict[str, Callable[[Path], None]] = {"rmdata": rmdata_side, "lerobot": lerobot_side, "writer": writer_side}
    best = dict.fromkeys(sides, float("inf"))
    for i in range(repeats):
        for name, side in sides.items():
            t = time.perf_counter()
            side(work / f"{name}-{i}")
            best[name] = min(best[name], time.perf_counter() - t)
    fps = {name: frames / s for name, s in best.items()}
    return {"rmdata_fps": fps["rmdata"], "lerobot_fps": fps["lerobot"], "writer_fps": fps["writer"],
            "ratio": fps["rmdata"] / fps["lerobot"], "writer_ratio": fps["rmdata"] / fps["writer"],
            "frames": float(frames), "episodes": float(len(decoded)), "read_s": read_s, "writers": float(writers[-1]),
            "rmdata_s": best["rmdata"], "lerobot_s": best["lerobot"], "writer_s": best["writer"]}


def run_long(source_dir: Path, work: Path, image_mode: str = "video") -> dict[str, float]:
    """rmdata's export and LeRobot's plain loop of a long source, one turn each (a run takes a minute or more, and
    the difference is many times the machine's noise): how each scales with the number of episodes.

    LeRobot's ``save_episode`` appends each episode's video to the dataset's current video file by remuxing the
    whole file into a new one (``concatenate_video_files``), so its cost per episode grows with the episodes
    before it until the file reaches LeRobot's size limit (200 MB by default: thousands of short episodes).
    rmdata's batches (``batch_seconds``) each start new files, which bounds that growth.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401  (its import stays off the clocks)

    work = Path(work)
    sel = ExportSelection(Path(source_dir))
    cfg = LeRobotExportConfig(sel, work / "rmdata", image_mode=image_mode)
    files = selected_files(sel)
    features = lerobot_features(load_episode(files[0]), image_mode)
    _record([list(episode_frames(load_episode(files[0]), features))], features, work / "warmup", cfg)
    t = time.perf_counter()
    summary = export_lerobot(cfg)
    rmdata_s = time.perf_counter() - t
    t = time.perf_counter()
    _record((episode_frames(load_episode(p), features) for p in files), features, work / "lerobot", cfg)
    lerobot_s = time.perf_counter() - t
    frames = summary.items
    return {"episodes": float(summary.episodes), "frames": float(frames), "rmdata_s": rmdata_s,
            "writers": float(summary.extra["writers"]),
            "lerobot_s": lerobot_s, "rmdata_fps": frames / rmdata_s, "lerobot_fps": frames / lerobot_s,
            "ratio": lerobot_s / rmdata_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--size", default="256x192", help="image size in pixels: WIDTHxHEIGHT, or one side (square)")
    ap.add_argument("--image-format", default="jpeg", choices=("jpeg", "png"), help="how the source images are stored")
    ap.add_argument("--image-mode", default="video", choices=("video", "images"))
    ap.add_argument("--repeats", type=int, default=3)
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
        res = run(source, Path(tmp) / "work", args.image_mode, args.repeats)
    print(f"{int(res['episodes'])} episodes, {int(res['frames'])} frames, {size[0]}x{size[1]} {args.image_format} "
          f"-> {args.image_mode}: rmdata {res['rmdata_fps']:.1f} frames/s ({res['rmdata_s']:.2f} s), "
          f"LeRobot's loop {res['lerobot_fps']:.1f} frames/s ({res['lerobot_s']:.2f} s), ratio {res['ratio']:.2f}; "
          f"LeRobot's writer alone {res['writer_fps']:.1f} frames/s ({res['writer_s']:.2f} s, frames read "
          f"beforehand in {res['read_s']:.2f} s), rmdata / writer {res['writer_ratio']:.2f}")


if __name__ == "__main__":
    main()
