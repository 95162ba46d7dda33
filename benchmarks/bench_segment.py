"""The part segmenter on the support database's held-out scenes, in one run:

- mIoU and FB-IoU for seen parts in held-out scenes and for held-out parts, for the CPU default (EfficientNet-Lite0,
  ImageNet weights: the bundled checkpoint, or ``--checkpoint``) and for the same network and recipe from a random
  backbone (trained here with the checkpoint's own recipe, or ``--random-checkpoint``);
- CPU latency per 256 x 256 frame on one core (``torch.set_num_threads(1)``), the part's supports cached and pruned
  to N';
- the scene table from predicted masks against the one from true masks (depth back-projected, PCA): the
  longitudinal axis's mean angle error (elongated parts) and the centre's mean error, seen parts.

Targets: mIoU >= 0.80 (seen parts, held-out scenes); <= 50 ms per frame; pretrained beats random init; axis error
<= 10 degrees and centre error <= 1 cm.

    .venv/bin/python benchmarks/bench_segment.py                 # ~15-30 min: renders 68 scenes, trains the random row
    .venv/bin/python benchmarks/bench_segment.py --per-view 2    # fewer scenes
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _training_database(recipe: dict, database: Path, work: Path) -> Path:
    """The database ``recipe`` (a checkpoint's training record) was trained on: where it says, else rebuilt from its
    support seeds (``datasets/build_segmenter.sh`` removes its training scenes after the run) and checked to be the
    same by its id; ``database`` when the recipe names neither."""
    from rmdata.segment.build import BuildConfig, build_database
    from rmdata.segment.database import INDEX_NAME, load_database
    from rmdata.segment.train import database_id

    recorded = Path(recipe.get("database", ""))
    if (recorded / INDEX_NAME).is_file():
        return recorded
    seeds = recipe.get("support_seeds")
    if not seeds:
        return database
    out = work / "train_db"
    print(f"rebuilding the training scenes (support seeds {seeds['first']}-{seeds['first'] + seeds['count'] - 1})...",
          file=sys.stderr, flush=True)
    build_database(BuildConfig(out=out, seeds=int(seeds["count"]), first_seed=int(seeds["first"]),
                               image_size=int(recipe["image_size"][0]), query_seeds=0,
                               held_out_parts=tuple(recipe.get("held_out_parts", ())), progress=False))
    got = database_id(load_database(out))
    if got != recipe.get("database_id"):
        raise SystemExit(f"the rebuilt training scenes differ from the checkpoint's ({got} != "
                         f"{recipe.get('database_id')}); pass --random-checkpoint")
    return out


def _random_row(checkpoint: Path, database: Path, work: Path, steps: int | None) -> Path:
    """The random-init twin of ``checkpoint``: the same backbone, recipe and training scenes, the backbone's
    weights not loaded."""
    from rmdata.segment.checkpoint import read_meta
    from rmdata.segment.train import TrainConfig, train

    meta = read_meta(checkpoint)
    recipe = meta["training"]
    cfg = TrainConfig(database=_training_database(recipe, database, work), out=work / "random",
                      backbone=meta["config"]["backbone"], pretrained=False,
                      shots=int(recipe["shots"]), n_keep=meta["config"].get("n_keep"),
                      steps=int(steps or recipe["steps"]), batch=int(recipe["batch"]), lr=float(recipe["lr"]),
                      seed=int(recipe["seed"]), flip=bool(recipe.get("flip", False)), progress=sys.stderr.isatty())
    print(f"training the random-init row ({cfg.steps} steps)...", file=sys.stderr, flush=True)
    print(train(cfg).line(), file=sys.stderr)
    return cfg.out


def _latency_ms(seg, frames, repeats: int = 3) -> float:
    """Median single-core milliseconds of one query (supports cached)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        times = []
        for frame in frames[:12]:
            name = next((n for n, m in frame.masks.items() if m.any() and seg.db.get(n) is not None), None)
            if name is None:
                continue
            seg.supports(name)
            seg.predict(frame.rgb, name)  # warm
            for _ in range(repeats):
                t = time.perf_counter()
                seg.predict(frame.rgb, name)
                times.append(time.perf_counter() - t)
        return 1000 * statistics.median(times)
    finally:
        torch.set_num_threads(threads)


def main() -> None:
    from rmdata.segment.defaults import DEFAULT_CHECKPOINT, DEFAULT_DATABASE

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT), help="the pretrained row's checkpoint")
    ap.add_argument("--random-checkpoint", default="", help="the random-init row's (default: trained here)")
    ap.add_argument("--random-steps", type=int, default=None, help="steps for the random row (default: the recipe's)")
    ap.add_argument("--db", default=str(DEFAULT_DATABASE))
    ap.add_argument("--per-view", type=int, default=None, help="held-out scenes per task and view (default: all)")
    ap.add_argument("--n-keep", type=int, default=5)
    ap.add_argument("--pool", type=int, default=16)
    args = ap.parse_args()

    from rmdata.segment.evaluate import evaluate, render_queries
    from rmdata.segment.segmenter import Segmenter
    from rmdata.segment.train import held_out_parts

    db, held = Path(args.db), held_out_parts(args.db)
    frames = render_queries(db, per_view=args.per_view)
    with tempfile.TemporaryDirectory(prefix="rmdata-bench-segment-") as tmp:
        random_ckpt = Path(args.random_checkpoint) if args.random_checkpoint else \
            _random_row(Path(args.checkpoint), db, Path(tmp), args.random_steps)
        rows = []
        for name, ckpt in (("EfficientNet-Lite0, ImageNet weights", Path(args.checkpoint)),
                           ("the same, random init", random_ckpt)):
            seg = Segmenter.load(ckpt, db, pool=args.pool, n_keep=args.n_keep)
            report = evaluate(seg, frames, held)
            rows.append((name, report, _latency_ms(seg, frames)))

    def f(v, fmt="{:.3f}"):
        return "-" if v is None else fmt.format(v)

    n_seen = sum(p.queries for p in rows[0][1].parts.values() if not p.held_out)
    n_held = sum(p.queries for p in rows[0][1].parts.values() if p.held_out)
    print(f"{len(frames)} held-out scenes: {n_seen} queries of seen parts, {n_held} of held-out parts "
          f"({', '.join(held) or 'none'}); N' = {args.n_keep} of {args.pool} supports")
    print("| backbone | mIoU seen (target >= 0.80) | FB-IoU seen | mIoU held-out parts | FB-IoU held-out | "
          "ms/frame, 1 core (target <= 50) | axis error deg (<= 10) | centre error cm (<= 1) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, report, ms in rows:
        deg, cen, _ = report.axis(False)
        print(f"| {name} | {f(report.miou(False))} | {f(report.fb_iou(False))} | {f(report.miou(True))} | "
              f"{f(report.fb_iou(True))} | {ms:.1f} | {f(deg, '{:.1f}')} | "
              f"{f(None if cen is None else 100 * cen, '{:.2f}')} |")
    a, b = rows[0][1].miou(False) or 0.0, rows[1][1].miou(False) or 0.0
    print(f"pretrained - random init, mIoU seen: {a - b:+.3f} (target > 0)")
    print("\nper part (pretrained):")
    print(rows[0][1].table().split("\n\n", 1)[1])


if __name__ == "__main__":
    main()
