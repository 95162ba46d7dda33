#!/usr/bin/env bash
# Rebuilds datasets/segmenter: the part segmenter's CPU default (EfficientNet-Lite0 with its ImageNet weights, frozen;
# only the correlation and refiner heads are trained and stored, ~0.3 MB), trained on datasets/support_db with the
# held-out parts its queries.json names left out, every pair also mirrored left-right. Seeded: the episodes drawn
# and the heads' initialisation repeat.
#
#   datasets/build_segmenter.sh            # into datasets/segmenter (replaces it; ~18 min on two cores)
#   datasets/build_segmenter.sh OUT        # elsewhere
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-datasets/segmenter}
PY=${RMDATA_PYTHON:-.venv/bin/python}
rm -rf "$OUT.building"
"$PY" -m rmdata segment train --db datasets/support_db --out "$OUT.building" --backbone efficientnet-lite0 \
  --shots 5 --steps 2000 --batch 8 --lr 1e-3 --seed 0 --no-progress
rm -rf "$OUT"
mv "$OUT.building" "$OUT"
rm -f "$OUT/optimizer.safetensors"  # the bundled checkpoint is for use; resuming it is a local matter
du -sh "$OUT"
