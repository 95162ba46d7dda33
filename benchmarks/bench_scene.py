"""Accuracy and stability of the scene table: the boxes estimated from the camera's points against the exact boxes
of the same frames (collision meshes / MuJoCo geoms), per task, over scripted episodes.

Each seed is reset and run for a few rounds by the scripted oracle (``run_episode``, as the collector does); every
round's ``sim.scene_with_truth(obs)`` gives the table the teacher saw and the exact boxes of that moment.

    .venv/bin/python benchmarks/bench_scene.py
    .venv/bin/python benchmarks/bench_scene.py --tasks stack_cube,mw_stack --seeds 5 --rounds 8

Printed per task, separately for fully visible parts (Part.source "points") and partly occluded ones
("points-occluded": covered by the arm or another part, or cut by the image border), median and p95 of:
centre error (mm), size error (mm: each estimated extent against the exact extent along the matching axis), the
sign-free angle between the estimated and the exact longitudinal axis (deg), and the same angle to the nearest
symmetry-equivalent exact axis ("sym": exact extents within 15 % of the longitudinal's, a cube's three faces; for
round parts any direction in the round plane), and that of the normal. Then, for parts that moved less than 5 mm
between two rounds (exact centres), the share of round pairs whose longitudinal axis jumped more than 60 degrees or
whose size changed more than 5 mm, and the rows breaking the stated convention (l >= w >= h): strictly (by more than
1 mm) and beyond the 15 % within which extents count as tied. Exact-box fallbacks of hidden parts are counted only.
Targets: fully visible p95 centre <= 5 mm, size <= 5 mm, axis <= 5 deg; still-part axis jumps <= 0.5 %.
"""

from __future__ import annotations

import argparse
import itertools
import time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

TIE = 1.15  # extents within this ratio are symmetry-equivalent
STILL = 0.005  # m: a part whose exact centre moved less than this between rounds stands still
JUMP_DEG = 60.0
SIZE_JUMP = 0.005  # m
# Parts whose cross-section is round (spheres, ellipsoids, discs, cylinders, capsules): every direction among their
# equal extents is equivalent, not only the box's axes.
ROUND = {"apple", "orange", "plate", "basketball", "soccer ball", "hoop", "can body", "carrot"}


class Recorder:
    """The simulator as ``run_episode`` sees it, keeping every round's (estimated, exact) scene."""

    def __init__(self, sim):
        self.sim = sim
        self.frames: list[tuple[int, object, object]] = []  # (seed, estimated SceneInfo, exact SceneInfo)
        self.seed = 0

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def reset(self, seed: int):
        self.seed = seed
        return self.sim.reset(seed)

    def scene(self, obs):
        est, exact = self.sim.scene_with_truth(obs)
        self.frames.append((self.seed, est, exact))
        return est


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Sign-free angle between two unit vectors, degrees."""
    return float(np.degrees(np.arccos(np.clip(abs(float(a @ b)), 0.0, 1.0))))


def _frame(p) -> np.ndarray:
    return np.stack([p.longitudinal, p.binormal, p.normal])  # rows, in size order


def size_error(est, exact) -> float:
    """Largest |extent - exact extent| with each estimated axis matched to an exact one (best permutation)."""
    cos = np.abs(_frame(est) @ _frame(exact).T)
    perm = max(itertools.permutations(range(3)), key=lambda p: sum(cos[i, p[i]] for i in range(3)))
    return float(max(abs(est.size[i] - exact.size[perm[i]]) for i in range(3)))


def sym_angle(v: np.ndarray, exact, k: int) -> float:
    """Angle of ``v`` to the exact axis ``k`` (0 longitudinal, 1 binormal, 2 normal) or to any axis equivalent to it:
    the exact axes whose extents are within TIE of axis k's; for round parts, any direction they span."""
    F, s = _frame(exact), exact.size
    eq = [j for j in range(3) if max(s[j], s[k]) <= TIE * min(s[j], s[k]) + 1e-9]
    if exact.name in ROUND and len(eq) > 1:
        if len(eq) == 3:
            return 0.0
        other = F[next(j for j in range(3) if j not in eq)]  # the axis out of the round plane
        return float(np.degrees(np.arcsin(np.clip(abs(float(v @ other)), 0.0, 1.0))))
    return min(_angle(v, F[j]) for j in eq)


@dataclass
class Stats:
    rows: dict[str, dict[str, list[float]]] = field(default_factory=lambda: defaultdict(lambda: defaultdict(list)))
    fallback: int = 0
    still_pairs: int = 0
    axis_jumps: int = 0
    size_jumps: int = 0
    n_rows: int = 0
    strict: int = 0
    beyond_tie: int = 0
    jumped: list[str] = field(default_factory=list)

    def add_frames(self, frames, part: str | None = None) -> None:
        last: dict[tuple[int, str], tuple] = {}
        for seed, est, exact in frames:
            for p, q in zip(est.parts, exact.parts, strict=True):
                if part is not None and p.name != part:
                    continue
                self._row(p, q)
                prev = last.get((seed, p.name))
                last[(seed, p.name)] = (p, q)
                if prev is None or np.linalg.norm(q.center - prev[1].center) >= STILL:
                    continue
                self.still_pairs += 1
                a = _angle(p.longitudinal, prev[0].longitudinal)
                if a > JUMP_DEG:
                    self.axis_jumps += 1
                    self.jumped.append(f"seed {seed} {p.name} {a:.0f} deg ({prev[0].source} -> {p.source})")
                self.size_jumps += float(np.abs(p.size - prev[0].size).max()) > SIZE_JUMP

    def _row(self, p, q) -> None:
        self.n_rows += 1
        s = p.size
        self.strict += bool(s[0] < s[1] - 0.001 or s[0] < s[2] - 0.001 or s[2] > s[1] + 0.001)
        self.beyond_tie += bool(TIE * s[0] < max(s[1], s[2]) or s[2] > TIE * min(s[0], s[1]))
        if p.source == "mesh":
            self.fallback += 1
            return
        r = self.rows["visible" if p.source == "points" else "occluded"]
        r["centre"].append(1000 * float(np.linalg.norm(p.center - q.center)))
        r["size"].append(1000 * size_error(p, q))
        r["axis"].append(_angle(p.longitudinal, q.longitudinal))
        r["axis sym"].append(sym_angle(p.longitudinal, q, 0))
        r["normal sym"].append(sym_angle(p.normal, q, 2))


METRICS = ("centre", "size", "axis", "axis sym", "normal sym")


def _cell(values: list[float]) -> str:
    if not values:
        return f"{'-':>13}"
    v = np.asarray(values)
    return f"{np.median(v):>6.1f}/{np.percentile(v, 95):<6.1f}"


def print_tables(stats: dict[str, Stats]) -> None:
    label = max(12, *(len(t) for t in stats))
    for kind, title in (("visible", "fully visible"), ("occluded", "partly occluded")):
        print(f"\n{title} parts: median/p95 (centre, size: mm; axes: deg)")
        print(f"{'task':{label}} {'rows':>5} " + " ".join(f"{m:>13}" for m in METRICS))
        for task, st in stats.items():
            r = st.rows[kind]
            print(f"{task:{label}} {len(r['centre']):>5} " + " ".join(_cell(r[m]) for m in METRICS))
        pooled = {m: [x for st in tasks_only(stats) for x in st.rows[kind][m]] for m in METRICS}
        print(f"{'all':{label}} {len(pooled['centre']):>5} " + " ".join(_cell(pooled[m]) for m in METRICS))
    print(f"\nstability (still parts: exact centre moved < {STILL * 1000:.0f} mm between rounds) and convention")
    print(f"{'task':{label}} {'pairs':>6} {'axis>60':>8} {'size>5mm':>9} {'rows':>6} {'l>=w>=h':>8} "
          f"{'beyond15%':>10} {'fallback':>9}")
    tot = Stats()
    for task, st in stats.items():
        _stability_line(task, st, label)
        if ":" in task:
            continue
        for k in ("still_pairs", "axis_jumps", "size_jumps", "n_rows", "strict", "beyond_tie", "fallback"):
            setattr(tot, k, getattr(tot, k) + getattr(st, k))
    _stability_line("all", tot, label)
    visible = {m: [x for st in tasks_only(stats) for x in st.rows["visible"][m]] for m in METRICS}
    checks = [(f"visible p95 centre {_p95(visible['centre']):.2f} mm", _p95(visible["centre"]) <= 5.0),
              (f"size {_p95(visible['size']):.2f} mm", _p95(visible["size"]) <= 5.0),
              (f"axis (sym) {_p95(visible['axis sym']):.2f} deg", _p95(visible["axis sym"]) <= 5.0),
              (f"still-part axis jumps {_pct(tot.axis_jumps, tot.still_pairs)}",
               tot.axis_jumps <= 0.005 * tot.still_pairs)]
    print("\ntargets: " + "; ".join(f"{text} {'ok' if ok else 'MISSED'}" for text, ok in checks))


def tasks_only(stats: dict[str, Stats]) -> list[Stats]:
    return [st for task, st in stats.items() if ":" not in task]


def _p95(values: list[float]) -> float:
    return float(np.percentile(values, 95)) if values else float("nan")


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.1f}%" if n else "-"


def _stability_line(task: str, st: Stats, label: int) -> None:
    print(f"{task:{label}} {st.still_pairs:>6} {_pct(st.axis_jumps, st.still_pairs):>8} "
          f"{_pct(st.size_jumps, st.still_pairs):>9} {st.n_rows:>6} {_pct(st.strict, st.n_rows):>8} "
          f"{_pct(st.beyond_tie, st.n_rows):>10} {st.fallback:>9}")


def run_task(name: str, seeds: int, rounds: int, by_part: bool = False) -> dict[str, Stats]:
    """The task's Stats (key ``name``), and with ``by_part`` one per part too (key ``name:part``)."""
    from rmdata.collect.annotators.scripted import ScriptedAnnotator
    from rmdata.collect.episode import run_episode
    from rmdata.collect.teachers.oracle import ScriptedTeacher
    from rmdata.sim.tasks import get_task

    entry = get_task(name)
    sim = Recorder(entry.make(scene_source="points"))
    try:
        for seed in range(seeds):
            run_episode(sim, ScriptedTeacher(), ScriptedAnnotator(), seed=seed, max_rounds=rounds,
                        episode_id="bench", main_part=entry.parts[0])
    finally:
        sim.sim.close()
    out = {name: Stats()}
    out[name].add_frames(sim.frames)
    for part in entry.parts if by_part else ():
        out[f"{name}:{part}"] = Stats()
        out[f"{name}:{part}"].add_frames(sim.frames, part)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="", help="comma-separated subset (default: all)")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=10, help="at most this many rounds per episode")
    ap.add_argument("--show-jumps", action="store_true", help="list every still-part axis jump")
    ap.add_argument("--by-part", action="store_true", help="a line per part too")
    args = ap.parse_args()

    from rmdata.sim.tasks import TASKS

    chosen = [t for t in args.tasks.split(",") if t] or list(TASKS)
    stats: dict[str, Stats] = {}
    t0 = time.perf_counter()
    for name in chosen:
        t = time.perf_counter()
        stats.update(run_task(name, args.seeds, args.rounds, args.by_part))
        print(f"{name}: {stats[name].n_rows} rows in {time.perf_counter() - t:.0f} s", flush=True)
        if args.show_jumps:
            for j in stats[name].jumped:
                print("   jump:", j)
    print_tables(stats)
    print(f"\n{len(chosen)} tasks, {args.seeds} seeds, up to {args.rounds} rounds: {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
