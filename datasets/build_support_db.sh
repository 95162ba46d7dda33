#!/usr/bin/env bash
# Rebuilds datasets/support_db: the part segmenter's support database, rendered from every task's simulator with the
# simulators' own part masks. 256 px frames, support seeds 0-5 per task and camera view (each reset frame and the
# frame after a hover above the manipulated part), JPEG images and PNG masks; queries.json lists the held-out query
# scenes (seeds 10000-10003, never support seeds) and the held-out parts training leaves out. Deterministic: the
# simulators' resets are seeded, so a rebuild gives the same pairs.
#
#   datasets/build_support_db.sh            # into datasets/support_db (replaces it)
#   datasets/build_support_db.sh OUT        # elsewhere
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-datasets/support_db}
PY=${RMDATA_PYTHON:-.venv/bin/python}
HELD_OUT="orange,blue cube,drawer"  # one part per kind of object the other parts teach: fruit, cube, drawer
rm -rf "$OUT.building"
"$PY" -m rmdata segment db build "$OUT.building" --seeds 6 --image-size 256 --image-format jpeg \
  --query-seeds 4 --held-out "$HELD_OUT" --no-progress
"$PY" -m rmdata segment db check "$OUT.building"
rm -rf "$OUT"
mv "$OUT.building" "$OUT"
du -sh "$OUT"
