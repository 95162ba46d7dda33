"""Per-round cost of rmdata's own work against the simulator floor, measured in one run.

floor = simulator physics (execute) + rendering (one observation per round)
own   = scene extraction (deprojection + PCA) + prompt (text + image encoding) + action parsing + episode writing
The scripted teacher and annotator stand in for a model and a person and are reported apart. Target: own <= 12 % of
the floor (the scene table is done with numpy, scipy and OpenCV, not hand-compiled loops: a round with a real
teacher takes seconds, and the ~1 ms those loops saved is not felt).

Then the throughput of the machine with the scripted teacher and annotator: kept episodes per minute for 1 and 2
worker processes (``--workers``; each worker a warm simulator, its start-up printed apart), through the collector.

    .venv/bin/python benchmarks/bench_loop.py --task stack_cube --rounds 40
    .venv/bin/python benchmarks/bench_loop.py --task mw_close_drawer --workers ""   # the per-round figures only
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="stack_cube")
    ap.add_argument("--rounds", type=int, default=40, help="rounds to measure (whole episodes are run)")
    ap.add_argument("--image-size", type=int, default=256)
    ap.add_argument("--quiet", action="store_true", help="only the totals, no per-round rows")
    ap.add_argument("--workers", default="1,2", help="worker counts for the throughput rows (empty: none)")
    ap.add_argument("--episodes-per-worker", type=int, default=3)
    args = ap.parse_args()

    from rmdata.collect.annotators.scripted import ScriptedAnnotator
    from rmdata.collect.episode import run_episode
    from rmdata.collect.teachers.oracle import ScriptedTeacher
    from rmdata.format import store
    from rmdata.sim.tasks import get_task

    entry = get_task(args.task)
    sim = entry.make(image_size=args.image_size)
    teacher, annotator = ScriptedTeacher(), ScriptedAnnotator()
    rows = []
    out = Path(tempfile.mkdtemp(prefix="rmdata-bench-"))
    seed = 0
    # A process's first episode carries one-time costs of a worker's start: the first render compiles shaders, and
    # the first frame encoded, prompt built and file written import cv2, build the prompt templates and set up the
    # MCAP writer and reader (the first round of a cold process measured ~40 ms more). One episode, written to a
    # scratch folder, runs before the clock; the measured episodes are the same seeds from 0.
    warm = run_episode(sim, teacher, annotator, seed=0, max_rounds=15, episode_id="warm-up", main_part=entry.parts[0])
    store.write_episode(out / "warm-up", warm)
    while len(rows) < args.rounds:
        ep = run_episode(sim, teacher, annotator, seed=seed, max_rounds=15, episode_id="bench",
                         main_part=entry.parts[0])
        eid, partial = store.reserve_episode_id(out)
        ep = replace(ep, meta=replace(ep.meta, episode_id=eid))
        t = time.perf_counter()
        store.write_episode(out, ep, partial)
        write_per_round = (time.perf_counter() - t) / len(ep.rounds)
        for r in ep.rounds:
            tm = r.timings
            floor = tm["sim"] + tm["render"]
            own = tm["scene"] + tm["prompt"] + tm["parse"] + write_per_round
            rows.append((seed, r.index, floor, own, tm["teacher"] + tm["annotate"]))
        seed += 1
    sim.close()
    if not args.quiet:
        print(f"{'seed':>4} {'round':>5} {'floor ms':>9} {'own ms':>8} {'own/floor':>9} {'scripted ms':>11}")
        for s, i, floor, own, other in rows:
            print(f"{s:>4} {i:>5} {floor * 1e3:>9.1f} {own * 1e3:>8.2f} {own / floor:>9.1%} {other * 1e3:>11.2f}")
    F = sum(r[2] for r in rows)
    O = sum(r[3] for r in rows)
    X = sum(r[4] for r in rows)
    n = len(rows)
    print(f"\n{args.task}: {n} rounds in {seed} episodes; per round: floor (sim+render) {F / n * 1e3:.1f} ms, "
          f"rmdata own {O / n * 1e3:.2f} ms, scripted teacher+annotator {X / n * 1e3:.2f} ms")
    print(f"own / floor = {O / F:.1%}  (target <= 12 %)")
    counts = [int(n) for n in args.workers.split(",") if n.strip()]
    if counts:
        _throughput(args.task, counts, args.episodes_per_worker, args.image_size, out)


def _throughput(task: str, counts: list[int], per_worker: int, image_size: int, tmp: Path) -> None:
    """Kept episodes per minute of ``rmdata collect`` with the scripted teacher and annotator, per worker count: the
    window from all workers ready to the last episode (start-up apart)."""
    import os

    from rmdata.collect.collector import run_collect, run_parallel
    from rmdata.collect.config import CollectConfig

    print(f"\n{task}, scripted teacher and annotator, {os.cpu_count()} CPU cores")
    print(f"{'workers':>7} {'episodes':>8} {'kept':>5} {'start-up s':>10} {'window s':>9} {'kept/min':>8}")
    for n in counts:
        cfg = CollectConfig(task=task, episodes=per_worker * n, out=tmp / f"workers-{n}", image_size=image_size,
                            progress=False, workers=n)
        s = run_parallel(cfg) if n == 1 else run_collect(cfg)  # N = 1 in a worker process too, as N > 1
        rate = 60 * s.kept / s.collect_seconds if s.collect_seconds > 0 else 0.0
        print(f"{n:>7} {s.attempted:>8} {s.kept:>5} {s.startup_seconds:>10.1f} {s.collect_seconds:>9.1f} "
              f"{rate:>8.1f}")


if __name__ == "__main__":
    main()
