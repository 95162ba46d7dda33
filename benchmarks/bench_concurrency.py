"""Episodes per minute against a slow remote teacher, for 1, 2, 4, 8 worker processes.

A stub OpenAI-compatible server (answers as the oracle, after ``--latency`` seconds per reply) runs as its own
process on 127.0.0.1; ``run_collect`` collects 4·N episodes of a MetaWorld task with N workers (with 2·N, the
first round's start, all workers at once, and the last episode's tail weighed 3-8 % of the window at N = 8). The
teacher's wait dominates each round, so N workers should come close to N times the serial rate: the figure printed
is the speed-up over N=1 and its ratio to N (target >= 0.9). A stub with a fixed latency answers the workers in
lock-step, the hardest case for a machine with fewer cores than workers: that is what CPU slots are for
(rmdata.collect.cpu_slots; their wait is the "slot s/rd" column). ``--task stack_cube`` runs the ManiSkill default.

Measured window: from the moment every worker is ready (the process pool's barrier: no seed is handed out before each
worker has started its process and built its simulator) to the last episode's result. Start-up is excluded from
the rate and printed apart. N=1 runs through run_parallel too (one worker process), so all rows share that window;
for N > 1 it is what run_collect dispatches to.

    .venv/bin/python benchmarks/bench_concurrency.py
    .venv/bin/python benchmarks/bench_concurrency.py --workers 1,2,4 --latency 1 --task mw_close_drawer
"""

from __future__ import annotations

import argparse
import os
import tempfile
from dataclasses import replace
from pathlib import Path

TARGET = 0.9  # speed-up / N


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="mw_close_drawer", help="a MetaWorld task (light to create)")
    ap.add_argument("--workers", default="1,2,4,8", help="comma-separated worker counts; the first is the baseline")
    ap.add_argument("--latency", type=float, default=2.0, help="seconds the stub waits before every reply")
    ap.add_argument("--episodes-per-worker", type=int, default=4)
    ap.add_argument("--image-size", type=int, default=256)
    ap.add_argument("--executor", choices=("local", "ray"), default="local",
                    help="ray: the workers as Ray actors on a local Ray instance (started once, its cost apart)")
    ap.add_argument("--ray-cpus-per-actor", type=float, default=None,
                    help="ray: CPUs per actor (default: one, or the cores shared out when N exceeds them)")
    args = ap.parse_args()

    from rmdata.collect.collector import run_collect, run_parallel
    from rmdata.collect.config import CollectConfig
    from rmdata.testing.stub_server import launch

    for name in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy"):
        os.environ.pop(name, None)  # the workers inherit the environment; a proxy would route 127.0.0.1 away
    counts = [int(n) for n in args.workers.split(",")]
    rows = []
    cores = os.cpu_count() or 1
    ray_start = None
    if args.executor == "ray":
        import time

        import ray

        t = time.perf_counter()
        ray.init(num_cpus=cores, include_dashboard=False, _node_ip_address="127.0.0.1", configure_logging=False)
        ray_start = time.perf_counter() - t
    with tempfile.TemporaryDirectory(prefix="bench_concurrency_") as tmp:
        stub = launch(None, Path(tmp) / "stub", oracle=True, latency=args.latency, lifetime=3600)
        try:
            print(f"{args.task}, openai teacher against the stub (--oracle --latency {args.latency:g}) at {stub.url}; "
                  f"{os.cpu_count()} CPU cores")
            # Warm-up, not measured: the stub's first oracle answer imports the oracle (~0.5 s), which would
            # otherwise slow the baseline row alone and flatter every ratio.
            run_collect(CollectConfig(task=args.task, episodes=1, out=Path(tmp) / "warm-up", teacher="openai",
                                      teacher_url=stub.url, teacher_model="stub-model", image_size=args.image_size,
                                      progress=False))
            for n in counts:
                cfg = CollectConfig(task=args.task, episodes=max(2, args.episodes_per_worker * n),
                                    out=Path(tmp) / f"w{n}", teacher="openai", teacher_url=stub.url,
                                    teacher_model="stub-model", image_size=args.image_size, progress=False, workers=n)
                if args.executor == "ray":
                    share = args.ray_cpus_per_actor or min(1.0, cores / n)
                    s = run_collect(replace(cfg, executor="ray", ray_num_cpus=share))
                else:
                    s = run_parallel(cfg) if n == 1 else run_collect(cfg)
                if s.errors or s.kept != s.attempted:
                    print(f"  N={n}: kept {s.kept}/{s.attempted}; errors: {s.errors[:3]}")
                rows.append((n, s))
        finally:
            stub.stop()

    base = rows[0][1].attempted / rows[0][1].collect_seconds
    base_n = rows[0][0]
    if ray_start is not None:
        print(f"Ray: local instance started once in {ray_start:.1f} s (not in any row); each row's start-up is its "
              "actors' (process and simulator)")
    print("window: from all workers ready to the last result (process and simulator start-up excluded, shown apart)")
    # Where a round's time goes, per worker: the teacher's wait (latency plus the stub's and the client's work) and
    # the rest (simulate, render, scene, prompt, write...), which is CPU work that N workers share the cores for,
    # of it the wait for a CPU slot (only with more workers than cores; rmdata.collect.cpu_slots).
    print(f"{'N':>3} {'episodes':>8} {'rounds/ep':>9} {'start-up s':>10} {'window s':>9} {'teacher s/rd':>12} "
          f"{'other s/rd':>10} {'slot s/rd':>9} {'ep/min':>7} {'ideal':>7} {'speed-up':>8} {'/N':>6}")
    worst = None
    for n, s in rows:
        rate = s.attempted / s.collect_seconds
        per_ep = s.rounds / s.attempted
        # The floor a worker cannot beat: every round waits latency seconds for its reply.
        ideal = 60.0 * n / (per_ep * args.latency)
        speedup = rate / base
        ratio = speedup / (n / base_n)
        worst = ratio if worst is None else min(worst, ratio)
        teacher = s.timings["teacher"] / s.rounds
        other = sum(v for k, v in s.timings.items() if k != "teacher") / s.rounds
        slot = s.timings.get("cpu_wait", 0.0) / s.rounds
        print(f"{n:>3} {s.attempted:>8} {per_ep:>9.1f} {s.startup_seconds:>10.1f} {s.collect_seconds:>9.1f} "
              f"{teacher:>12.2f} {other:>10.2f} {slot:>9.2f} {60 * rate:>7.1f} {ideal:>7.1f} "
              f"{speedup:>7.2f}x {ratio:>6.2f}")
    if args.executor == "local":
        print("CPU slots (one per core when workers > cores): " + ", ".join(f"N={n}: {s.cpu_slots or 'none'}"
                                                                           for n, s in rows))
    print(f"speed-up / N: worst {worst:.2f} (target >= {TARGET}): {'met' if worst >= TARGET else 'NOT met'}")
    return 0


if __name__ == "__main__":  # spawned workers import this module again: only the parent runs the benchmark
    raise SystemExit(main())
