"""GRPO's learning check: does the loop raise a reward it can move?

The tiny random Qwen2.5-VL (``rmdata.testing.tiny_qwen``, built here) plays single-round episodes of a real
ManiSkill3 task (the collector's workers, the policy behind rmdata's OpenAI-compatible server) and is trained by
``rmdata.train.grpo`` on the verifiable ``format`` reward (per answer: 1/3 for writing ``ACTION``, 1/3 for an ACTION
that parses, 1/3 for a goal above the table). A random model never succeeds at the task, so the paper's success
reward would give no signal; this one checks that the sampling, the advantages, the masked loss and the optimiser
move the policy the way the reward points. With ``--control`` the same run with learning rate 0 beside it (the same
sampling and rollouts, no learning): the reward's rise must come from the updates.

Prints the reward per step, the mean of the first and the last 10 steps and their difference, and saves the curve
as a PNG (``--png``). Target: the last 10 steps' mean reward above the first 10's.

    .venv/bin/python benchmarks/bench_grpo.py                     # ~50 steps, several minutes on 2 cores
    .venv/bin/python benchmarks/bench_grpo.py --steps 20 --control
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def run(model: Path, out: Path, args: argparse.Namespace, learning_rate: float) -> list[float]:
    from rmdata.train.grpo import METRICS, load_grpo_recipe, run_grpo

    recipe = load_grpo_recipe("grpo_tiny_cpu", [
        f"model={model}", f"output_dir={out}", f"steps={args.steps}", f"seeds_per_step={args.seeds}",
        f"group_size={args.k}", "max_rounds=1", f"max_new_tokens={args.tokens}", f"learning_rate={learning_rate}",
        f"save_steps={args.steps}", f"tasks={args.task}", "reward=format", "temperature=1.0"])
    t = time.perf_counter()
    run_grpo(recipe, log=lambda line: print("  " + line, flush=True))
    rows = [json.loads(x) for x in (out / METRICS).read_text().splitlines()]
    print(f"  {len(rows)} steps in {time.perf_counter() - t:.0f} s")
    return [float(r["reward_mean"]) for r in rows]


def summary(name: str, rewards: list[float]) -> tuple[float, float]:
    n = min(10, len(rewards) // 2)
    first, last = statistics.fmean(rewards[:n]), statistics.fmean(rewards[-n:])
    print(f"{name:8s} first {n} steps {first:.3f}  last {n} steps {last:.3f}  rise {last - first:+.3f}")
    return first, last


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--seeds", type=int, default=4, help="initial states per step")
    ap.add_argument("--k", type=int, default=4, help="rollouts per initial state")
    ap.add_argument("--tokens", type=int, default=32, help="max new tokens per answer")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--task", default="stack_cube")
    ap.add_argument("--control", action="store_true", help="also run with learning rate 0")
    ap.add_argument("--png", default="bench_grpo.png")
    args = ap.parse_args()

    from rmdata.testing.tiny_qwen import build_tiny_qwen25vl

    curves: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="rmdata-bench-grpo-") as tmp:
        model = build_tiny_qwen25vl(Path(tmp) / "tiny")
        print(f"GRPO, lr {args.lr}: {args.steps} steps x {args.seeds} seeds x K={args.k}, reward format")
        curves["grpo"] = run(model, Path(tmp) / "grpo", args, args.lr)
        if args.control:
            print("control, lr 0 (same sampling, no learning)")
            curves["control"] = run(model, Path(tmp) / "control", args, 0.0)
    print("step  " + "  ".join(f"{k:>8s}" for k in curves))
    for i in range(args.steps):
        print(f"{i + 1:4d}  " + "  ".join(f"{c[i]:8.3f}" for c in curves.values()))
    first, last = summary("grpo", curves["grpo"])
    if "control" in curves:
        summary("control", curves["control"])
    print(f"target: the last steps' mean above the first steps' -> {'met' if last > first else 'NOT met'}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, c in curves.items():
        ax.plot(range(1, len(c) + 1), c, label=name)
    ax.set(xlabel="step", ylabel="mean format reward", title="GRPO learning check (tiny Qwen2.5-VL, ManiSkill3)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.png, dpi=120)
    print(f"curve saved: {args.png}")


if __name__ == "__main__":
    main()
