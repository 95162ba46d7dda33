#!/usr/bin/env bash
# Rebuilds datasets/segmenter: the part segmenter's CPU default (EfficientNet-Lite0 with its ImageNet weights, frozen;
# only the correlation and refiner heads are trained and stored, ~0.3 MB), with the held-out parts of
# datasets/support_db's queries.json left out, every pair also mirrored left-right. Seeded: the training scenes, the
# episodes drawn and the heads' initialisation repeat.
#
# It trains on more scenes than the bundled support database holds: support seeds 0-17 of every task and view (the
# bundled database has 0-5 of them), rendered into OUT.train_db for the run and removed after it. Three times the
# scenes raised the held-out scenes' mIoU from 0.81 to 0.83, mostly on thin parts (spoon handle 0.58 -> 0.76); the
# query seeds (10000 on) stay unseen. `benchmarks/bench_segment.py` rebuilds the same scenes for its random-init row.
#
#   datasets/build_segmenter.sh            # into datasets/segmenter (replaces it; ~20 min on two cores)
#   datasets/build_segmenter.sh OUT        # elsewhere
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-datasets/segmenter}
PY=${RMDATA_PYTHON:-.venv/bin/python}
SEEDS=18
HELD_OUT=$("$PY" -c 'import json; print(",".join(json.load(open("datasets/support_db/queries.json"))["held_out_parts"]))')
rm -rf "$OUT.building" "$OUT.train_db"
"$PY" -m rmdata segment db build "$OUT.train_db" --seeds "$SEEDS" --image-size 256 --image-format jpeg \
  --query-seeds 4 --held-out "$HELD_OUT" --no-progress
"$PY" -m rmdata segment train --db "$OUT.train_db" --out "$OUT.building" --backbone efficientnet-lite0 \
  --shots 5 --steps 2000 --batch 8 --lr 1e-3 --seed 0 --no-progress
rm -rf "$OUT" "$OUT.train_db"
mv "$OUT.building" "$OUT"
rm -f "$OUT/optimizer.safetensors"  # the bundled checkpoint is for use; resuming it is a local matter
du -sh "$OUT"
