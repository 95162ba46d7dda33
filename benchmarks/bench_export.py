"""Export speed against each ecosystem's own floor, measured in one run on the same episodes:

- LeRobot v3: rmdata's export (frames per second) next to LeRobot's own recording loop of the same frames
  (create / add_frame / save_episode / finalize, written plainly, each episode read back and turned into frames as
  it goes, as the rosbag2 loop reads its episodes), and next to those LeRobot calls alone fed frames decoded
  beforehand (the writer's floor; ``_export_lerobot.py``);
- rosbag2: rmdata's export (messages per second) next to a plain rosbags Writer loop of the same messages
  (``_export_rosbag.py``).

Target: each ratio (rmdata / floor) at least 1.0. The source is a dataset of test episodes (``--episodes``,
``--rounds``, 256 x 192 JPEG frames), or a dataset folder of your own with ``--source``.

    .venv/bin/python benchmarks/bench_export.py
    .venv/bin/python benchmarks/bench_export.py --source datasets/rm65
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the two halves live beside this script


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default="", help="a dataset folder (default: test episodes made here)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=6)
    args = ap.parse_args()

    import _export_lerobot
    import _export_rosbag

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(args.source) if args.source else Path(tmp) / "dataset"
        if not args.source:
            from rmdata.format.store import write_episode
            from rmdata.testing.episodes import make_test_episode

            for i in range(args.episodes):
                write_episode(src, make_test_episode(args.rounds, episode_id=f"ep_{i + 1:06d}", tag=f"b{i}",
                                                     image_format="jpeg", image_size=(256, 192), noise_images=True))
        le = _export_lerobot.run(src, Path(tmp) / "lerobot")
        ros = _export_rosbag.run(src, Path(tmp) / "rosbag")
    print(f"source: {args.source or f'{args.episodes} test episodes of {args.rounds} rounds'}")
    print(f"LeRobot v3  rmdata {le['rmdata_fps']:8.1f} frames/s   LeRobot's own loop {le['lerobot_fps']:8.1f} frames/s"
          f"   ratio {le['ratio']:.2f}  (target >= 1.0)")
    print(f"            LeRobot's writer alone, frames decoded beforehand {le['writer_fps']:8.1f} frames/s"
          f"   ratio {le['writer_ratio']:.2f}  (what reading and crash safety cost)")
    print(f"rosbag2     rmdata {ros['rmdata_msgs_per_s']:8.1f} msgs/s     plain rosbags loop "
          f"{ros['plain_msgs_per_s']:8.1f} msgs/s     ratio {ros['ratio']:.2f}  (target >= 1.0)")


if __name__ == "__main__":
    main()
