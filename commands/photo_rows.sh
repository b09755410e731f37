#!/usr/bin/env bash
# The classical rows of the paper's Table I on a real photo poster, perturbed in both modes,
# plus the offline vitvs (dense-sift) rows, the paper's method, with and without rotation
# compensation.
#
#   POSTER=photo.png OUT=runs/photo WORKERS=2 bash commands/photo_rows.sh
#
# Without POSTER it uses scikit-image's public-domain `coffee` sample photo (needs
# `.venv/bin/pip install -e '.[photo]'`; commands/coffee_poster.py writes it to
# $OUT/poster_coffee.png, not committed).
# Pose counts per row (defaults sized for a 2-core machine): ORB_POSES=100 AKAZE_POSES=50
# SIFT_POSES=30 VITVS_POSES=30; ROWS=all|classical|vitvs picks the rows. DINOv2 rows are left
# to commands/table1.sh. PROTOCOL=authors|strict (default authors) and FILTER=bilinear|mipmap
# (default bilinear) are passed to every row and named in its directory,
# $OUT/<row>-<protocol>-<filter>.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/photo}
WORKERS=${WORKERS:-2}
VITVS=${VITVS:-.venv/bin/vitvs}
PROTOCOL=${PROTOCOL:-authors}
FILTER=${FILTER:-bilinear}
mkdir -p "$OUT"
if [ -z "${POSTER:-}" ]; then
  POSTER="$OUT/poster_coffee.png"
  .venv/bin/python commands/coffee_poster.py "$POSTER"
fi
run() {  # run NAME POSES ARGS...
  local name=$1 n=$2; shift 2
  name="$name-$PROTOCOL-$FILTER"
  echo "== $name ($n poses)"
  /usr/bin/time -f "$name: %e s wall" "$VITVS" servo-sim --poster "$POSTER" --poses "$n" \
    --protocol "$PROTOCOL" --texture-filter "$FILTER" \
    --workers "$WORKERS" --no-progress --record none -o "$OUT/$name" "$@"
}
ROWS=${ROWS:-all}
[ "$ROWS" = vitvs ] || for m in orb akaze sift; do
  n_var="$(echo "$m" | tr a-z A-Z)_POSES"
  n=${!n_var:-}
  [ -n "$n" ] || n=$([ "$m" = orb ] && echo 100 || ([ "$m" = akaze ] && echo 50 || echo 30))
  run "$m" "$n" --method "$m"
  run "$m-authors" "$n" --method "$m" --perturb authors
  run "$m-clipped" "$n" --method "$m" --perturb clipped
done
[ "$ROWS" = classical ] && exit 0
# the paper's method (--refine none --no-rotation-fine --rotation-score paper); the defaults
# would refine with local, roll finely and score the turn with geometric
run vitvs-dense-sift "${VITVS_POSES:-30}" --method vitvs --backbone dense-sift --refine none --no-rotation-fine \
  --rotation-score paper
run vitvs-dense-sift-norot "${VITVS_POSES:-30}" --method vitvs --backbone dense-sift \
  --refine none --no-rotation-fine --no-rotation-compensation
