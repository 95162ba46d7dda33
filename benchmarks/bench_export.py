"""Export speed against each ecosystem's own floor, measured in one run on the same episodes:

- LeRobot v3: rmdata's export (frames per second) next to LeRobot's own recording loop of the same frames
  (create / add_frame / save_episode / finalize, written plainly, each episode read back and turned into frames as
  it goes, as the rosbag2 loop reads its episodes), and next to those LeRobot calls alone fed frames decoded
  beforehand (the writer's floor; ``_export_lerobot.py``);
- rosbag2: rmdata's export (messages per second) next to a plain rosbags Writer loop of the same messages
  (``_export_rosbag.py``).

Target: each ratio (rmdata / floor) at least 1.0. The source is the bundled ``datasets/rm65`` (65 collected
dialogues of the seven SIMPLER-style tasks, real simulator frames), or a dataset folder of your own with
``--source``, or ``--source test`` for ``--episodes`` test episodes of ``--rounds`` rounds (256 x 192 JPEG noise).

Two more LeRobot rows, of test episodes:
- a small export (``--small``, default 10 episodes; 0 skips it): below 16 files per core rmdata writes with one
  process, so it makes LeRobot's very calls plus its crash safety, and the ratio is parity (about 1.0, within the
  machine's noise); its writer-alone ratio shows what reading and the crash safety cost;
- a long export (``--long``, default 400 episodes; 0 skips it), rmdata and LeRobot's loop one turn each: LeRobot's
  own loop costs more per episode the more episodes its current video file holds (each ``save_episode`` remuxes
  that file whole to append the episode), while rmdata's batches start new files.

    .venv/bin/python benchmarks/bench_export.py
    .venv/bin/python benchmarks/bench_export.py --source test --episodes 40 --small 0 --long 0
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the two halves live beside this script


RM65 = Path(__file__).resolve().parent.parent / "datasets" / "rm65"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default=str(RM65),
                    help="a dataset folder (default: the bundled rm65), or 'test' for test episodes made here")
    ap.add_argument("--episodes", type=int, default=10, help="test episodes of --source test")
    ap.add_argument("--rounds", type=int, default=6, help="rounds of each test episode")
    ap.add_argument("--small", type=int, default=10, help="test episodes of the small LeRobot export (0: skip it)")
    ap.add_argument("--long", type=int, default=400, help="test episodes of the long LeRobot export (0: skip it)")
    args = ap.parse_args()

    import _export_lerobot
    import _export_rosbag

    with tempfile.TemporaryDirectory() as tmp:
        test = args.source == "test"
        src = Path(tmp) / "dataset" if test else Path(args.source)
        if test:
            _test_episodes(src, args.episodes, args.rounds)
        elif not src.is_dir():
            sys.exit(f"{src} is no dataset folder (build the bundled one with datasets/build_rm65.sh)")
        le = _export_lerobot.run(src, Path(tmp) / "lerobot")
        ros = _export_rosbag.run(src, Path(tmp) / "rosbag")
        small = long = None
        if args.small > 0:
            _test_episodes(Path(tmp) / "small", args.small, args.rounds)
            small = _export_lerobot.run(Path(tmp) / "small", Path(tmp) / "lerobot-small")
        if args.long > 0:
            _test_episodes(Path(tmp) / "long", args.long, args.rounds)
            long = _export_lerobot.run_long(Path(tmp) / "long", Path(tmp) / "lerobot-long")
    shown = (f"{args.episodes} test episodes of {args.rounds} rounds" if test
             else "the bundled datasets/rm65" if src.resolve() == RM65 else args.source)
    print(f"source: {shown} ({int(le['episodes'])} episodes, {int(le['frames'])} frames)")
    _lerobot_rows(le, "target >= 1.0")
    print(f"rosbag2     rmdata {ros['rmdata_msgs_per_s']:8.1f} msgs/s     plain rosbags loop "
          f"{ros['plain_msgs_per_s']:8.1f} msgs/s     ratio {ros['ratio']:.2f}  (target >= 1.0)")
    if small is not None:
        print(f"LeRobot v3, a small export: {int(small['episodes'])} test episodes of {args.rounds} rounds")
        _lerobot_rows(small, "parity: the same LeRobot calls in one process")
    if long is not None:
        print(f"LeRobot v3, {int(long['episodes'])} test episodes of {args.rounds} rounds, one turn each: rmdata "
              f"{long['rmdata_fps']:8.1f} frames/s ({long['rmdata_s']:.1f} s)   LeRobot's own loop "
              f"{long['lerobot_fps']:8.1f} frames/s ({long['lerobot_s']:.1f} s)   ratio {long['ratio']:.2f}  "
              f"(target >= 1.0; rmdata wrote with {int(long['writers'])} process(es))")


def _lerobot_rows(le: dict[str, float], note: str) -> None:
    """The two LeRobot rows of one comparison, ``note`` in the first row's parentheses."""
    print(f"LeRobot v3  rmdata {le['rmdata_fps']:8.1f} frames/s   LeRobot's own loop {le['lerobot_fps']:8.1f} frames/s"
          f"   ratio {le['ratio']:.2f}  ({note}; rmdata wrote with {int(le['writers'])} process(es))")
    print(f"            LeRobot's writer alone, frames decoded beforehand {le['writer_fps']:8.1f} frames/s"
          f"   ratio {le['writer_ratio']:.2f}  (against LeRobot's calls alone: the cost of reading and crash safety, "
          "less what parallel writers gain)")


def _test_episodes(folder: Path, episodes: int, rounds: int) -> None:
    from rmdata.format.store import write_episode
    from rmdata.testing.episodes import make_test_episode

    for i in range(episodes):
        write_episode(folder, make_test_episode(rounds, episode_id=f"ep_{i + 1:06d}", tag=f"b{i}",
                                                image_format="jpeg", image_size=(256, 192), noise_images=True))


if __name__ == "__main__":
    main()
