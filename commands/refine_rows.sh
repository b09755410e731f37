#!/usr/bin/env bash
# The refinement comparison (README, "Measured here", the table "Every refinement mode and the
# classical anchors on the first 100 poses"): servo-sim with one backbone and every
# --refine MODE on the same first POSES poses, per poster and perturbation,
# under the authors' protocol; then `vitvs report`, whose precision.md has the medians, the runs
# within 2 mm / 0.2 deg, the time per controller stage and each mode's cost against `none`.
#
#   [POSES=100] [WORKERS=2] [OUT=runs/refine] [MODES="none subpatch stride local guided"] \
#   [PERTURBS="none authors clipped"] [POSTERS="builtin coffee"] [BACKBONE=dense-sift] \
#   [MAX_ITERATIONS=300] [ROTATION_FINE=0] [ROTATION_SCORE=paper] \
#   bash commands/refine_rows.sh [more servo-sim options]
#
# POSTERS: "builtin" (the procedural poster), "coffee" (scikit-image's public-domain photo,
# needs `.venv/bin/pip install -e '.[photo]'`; written to $OUT/poster_coffee.png by
# commands/coffee_poster.py) or an image file.
# Each row has its own run directory $OUT/<poster>_<perturb>_<mode>; running again resumes
# (finished runs are skipped), so POSES can grow from one sitting to the next; ROTATION_FINE=1
# adds --rotation-fine and "_fine" to each directory name; ROTATION_SCORE (paper, buddies,
# geometric) is passed as --rotation-score, and a score other than paper is appended to the
# name ("_geometric"), so a row keeps its meaning whatever servo-sim's default. The README's
# rows ran with BACKBONE=dense-sift (no DINOv2 weights here); with the weights,
# BACKBONE=dinov2_vits14 runs the same rows unchanged. MAX_ITERATIONS=300 is the earliest stop
# the authors' rules allow (their cap is 1500).
set -euo pipefail
cd "$(dirname "$0")/.."
POSES=${POSES:-100}
WORKERS=${WORKERS:-2}
OUT=${OUT:-runs/refine}
MODES=${MODES:-none subpatch stride local guided}
PERTURBS=${PERTURBS:-none authors clipped}
POSTERS=${POSTERS:-builtin coffee}
BACKBONE=${BACKBONE:-dense-sift}
MAX_ITERATIONS=${MAX_ITERATIONS:-300}
VITVS=${VITVS:-.venv/bin/vitvs}
fine_opts=(--no-rotation-fine) tag=""  # named either way: a row never depends on the default
case ${ROTATION_FINE:-0} in
0) ;;
1) fine_opts=(--rotation-fine) tag=_fine ;;
*) echo "refine_rows: ROTATION_FINE must be 0 or 1, got $ROTATION_FINE" >&2; exit 2 ;;
esac
score=${ROTATION_SCORE:-paper}
case $score in
paper) ;;
buddies | geometric) tag="${tag}_$score" ;;
*) echo "refine_rows: ROTATION_SCORE must be paper, buddies or geometric, got $score" >&2; exit 2 ;;
esac
mkdir -p "$OUT"

failed=()
for poster in $POSTERS; do
  poster_opts=()
  name=$poster
  if [ "$poster" = coffee ]; then
    file="$OUT/poster_coffee.png"
    .venv/bin/python commands/coffee_poster.py "$file"
    poster_opts=(--poster "$file")
  elif [ "$poster" != builtin ]; then
    [ -f "$poster" ] || { echo "refine_rows: poster $poster: no such file" >&2; exit 2; }
    poster_opts=(--poster "$poster")
    name=$(basename "${poster%.*}")
  fi
  for perturb in $PERTURBS; do
    perturb_opts=()
    [ "$perturb" != none ] && perturb_opts=(--perturb "$perturb")
    for mode in $MODES; do
      dir="$OUT/${name}_${perturb}_${mode}${tag}"
      echo "refine_rows: $name, perturbation $perturb, --refine $mode -> $dir"
      if ! "$VITVS" servo-sim --method vitvs --backbone "$BACKBONE" --refine "$mode" \
        --protocol authors --max-iterations "$MAX_ITERATIONS" --poses "$POSES" \
        --workers "$WORKERS" --record none --no-progress -o "$dir" \
        --rotation-score "$score" "${poster_opts[@]}" "${perturb_opts[@]}" "${fine_opts[@]}" "$@"; then
        echo "refine_rows: $dir failed; continuing with the others" >&2
        failed+=("$dir")
      fi
    done
  done
done
"$VITVS" report "$OUT" --out "$OUT/report" --trajectories 0
if [ ${#failed[@]} -gt 0 ]; then
  echo "refine_rows: failed rows: ${failed[*]}" >&2
  exit 1
fi
