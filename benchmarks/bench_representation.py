"""The Euler ablation's floor: the scripted oracle answering in the axis representation and in Euler angles, on the
three tasks of the paper's Table 4 (lift can, move near, close drawer), the same seeds for both, in one run.

The oracle's plans are the same in both; only its reading of the scene and the writing of its answer change (the
Euler angles printed to 0.1 degree). The paper's point is that a *model* reasons worse in Euler angles; this
measures that the representation itself costs the oracle nothing, so that an Euler dataset is as solvable.

    .venv/bin/python benchmarks/bench_representation.py --episodes 20
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

TASKS = ("lift_can", "move_near", "close_drawer")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=20, help="seeds per task (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from rmdata.train.eval import EvalConfig, run_eval
    from rmdata.train.report import build_tables, render_text

    runs = []
    with tempfile.TemporaryDirectory(prefix="rmdata-bench-rep-") as tmp:
        for rep in ("axis", "euler"):
            t = time.perf_counter()
            out = Path(tmp) / rep
            res = run_eval(EvalConfig(out=out, tasks=",".join(TASKS), episodes=args.episodes, seed=args.seed,
                                      representation=rep, progress=False))
            print(f"{rep}: {sum(c.episodes for c in res.cells)} episodes in {time.perf_counter() - t:.0f} s")
            runs.append((out, res))
        table = next(t for t in build_tables(runs) if t.key == "table4")
        print()
        print(render_text([table]), end="")
        axis, euler = (r for _, r in runs)
        for task in TASKS:
            a, e = axis.cell(task), euler.cell(task)
            ratio = e.success_rate / a.success_rate if a.success_rate else float("nan")
            print(f"{task:14s} axis {100 * a.success_rate:5.1f} %  euler {100 * e.success_rate:5.1f} %  "
                  f"ratio {ratio:.2f}  rounds {a.mean_rounds:.1f} / {e.mean_rounds:.1f}")


if __name__ == "__main__":
    main()
