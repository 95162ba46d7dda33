#!/usr/bin/env bash
# Rebuilds datasets/rm65: the paper's SFT set reproduced with rmdata's scripted teacher and annotator. 65 successful
# dialogues over the seven SIMPLER-style tasks (10/10/10/10/10/8/7), the teacher erring in its reasoning with
# probability 0.3 per round so that the annotator's hints are folded into the dialogues; as in the paper's set, every
# dialogue is user-guided (--min-hints 1: an episode no hint opened a round of is not kept). Seeds are fixed: task i
# starts at 6000 + 100 i, and a seed that fails (or gave no hint) is replaced by the next unused one, so a rebuild
# gives the same episodes. Frames are 128 px JPEG to keep the set small (a few MB).
#
#   datasets/build_rm65.sh            # into datasets/rm65 (replaces it)
#   datasets/build_rm65.sh OUT        # elsewhere
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-datasets/rm65}
PY=${RMDATA_PYTHON:-.venv/bin/python}
TASKS=(lift_can move_near stack_cube put_carrot_on_plate put_spoon_on_towel open_drawer close_drawer)
COUNTS=(10 10 10 10 10 8 7)
rm -rf "$OUT.building"
for i in "${!TASKS[@]}"; do
  task=${TASKS[$i]} want=${COUNTS[$i]} seed=$((6000 + 100 * i))
  have=0
  while [ "$have" -lt "$want" ]; do
    need=$((want - have))
    "$PY" -m rmdata collect --task "$task" --episodes "$need" --seed "$seed" --teacher-noise 0.3 --min-hints 1 \
      --image-size 128 --image-format jpeg --out "$OUT.building" --no-progress | sed -n 1p
    seed=$((seed + need))
    have=$("$PY" -c "import sys; from rmdata.format.store import summarize
print(summarize(sys.argv[1])['tasks'].get(sys.argv[2], {}).get('successes', 0))" "$OUT.building" "$task")
    if [ "$seed" -ge $((6000 + 100 * i + 100)) ]; then echo "too many failures for $task" >&2; exit 1; fi
  done
done
"$PY" -m rmdata validate --strict "$OUT.building" >/dev/null
rm -rf "$OUT"
mv "$OUT.building" "$OUT"
# The card after the move: it names the folder it describes in its loading example.
"$PY" -m rmdata card "$OUT" > "$OUT/README.md.tmp"
mv "$OUT/README.md.tmp" "$OUT/README.md"
"$PY" -m rmdata info "$OUT"
