#!/usr/bin/env bash
# The paper's Table I: servo-sim for every method, unperturbed and perturbed, then the report.
#   [POSES=500] [WORKERS=1] [OUT=runs/table1] [PERTURB=authors] [WEIGHTS=FILE|DIR] [VITVS=.venv/bin/vitvs] \
#     [PROTOCOL=authors|strict] [FILTER=bilinear|mipmap] [METHODS="sift orb"] \
#     [CONDITIONS="none authors clipped"] bash commands/table1.sh [servo-sim options]
# Methods (METHODS, default all): pbvs (the ideal reference; unperturbed only: it does not look
# at the poster), dvs, sift, orb, akaze, and vitvs (DINOv2 ViT-S/14, the paper's method: --refine
# none --no-rotation-fine --rotation-score paper) when its weights are there: $WEIGHTS, or the
# torch hub cache (`vitvs weights where`). Without them the vitvs rows are skipped, saying so;
# nothing is downloaded. Conditions (CONDITIONS, default "none $PERTURB"): none = unperturbed,
# authors / clipped = --perturb MODE. Each configuration gets its own run directory
# $OUT/<method>-<unperturbed|perturbed-MODE>-<protocol>-<filter> (pbvs: no filter);
# running again resumes (finished runs are skipped). Then:
#   vitvs report $OUT --out $OUT/report --with-paper
set -euo pipefail
cd "$(dirname "$0")/.."
POSES=${POSES:-500}
WORKERS=${WORKERS:-1}
OUT=${OUT:-runs/table1}
PERTURB=${PERTURB:-authors}
VITVS=${VITVS:-.venv/bin/vitvs}
PROTOCOL=${PROTOCOL:-authors}
FILTER=${FILTER:-bilinear}
CONDITIONS=${CONDITIONS:-none $PERTURB}
for p in $CONDITIONS; do
  case $p in none | authors | clipped) ;;
  *) echo "table1: CONDITIONS: unknown condition $p (none authors clipped)" >&2; exit 2 ;;
  esac
done

want_vitvs=no
methods=""
for m in ${METHODS:-pbvs dvs sift orb akaze vitvs}; do
  case $m in
  vitvs) want_vitvs=yes ;;
  pbvs | dvs | sift | orb | akaze) methods="$methods $m" ;;
  *) echo "table1: METHODS: unknown method $m (pbvs dvs sift orb akaze vitvs)" >&2; exit 2 ;;
  esac
done
vitvs_opts=()
if [ "$want_vitvs" = no ]; then
  :  # no vitvs row asked for: no weights needed
elif [ -n "${WEIGHTS:-}" ]; then
  if [ ! -e "$WEIGHTS" ]; then
    echo "table1: WEIGHTS=$WEIGHTS does not exist" >&2
    exit 2
  fi
  vitvs_opts=(--weights "$WEIGHTS")
  methods="$methods vitvs"
else
  where=$("$VITVS" weights where dinov2_vits14)
  if grep -q '^found' <<<"$where"; then
    methods="$methods vitvs"
  else
    echo "table1: no DINOv2 ViT-S/14 weights ($(tr -s ' ' <<<"$where" | tr '\n' ' ')); skipping" \
      "the vitvs rows. Get them with 'vitvs weights download dinov2_vits14' or set" \
      "WEIGHTS=FILE|DIR." >&2
  fi
fi

failed=()
for m in $methods; do
  for p in $CONDITIONS; do
    [ "$m" = pbvs ] && [ "$p" != none ] && continue
    cond=$([ "$p" = none ] && echo unperturbed || echo "perturbed-$p")
    dir="$OUT/$m-$cond-$PROTOCOL-$FILTER"
    opts=(--method "$m" --poses "$POSES" --workers "$WORKERS" --no-progress --protocol "$PROTOCOL")
    if [ "$m" = pbvs ]; then
      dir="$OUT/$m-$cond-$PROTOCOL"  # it sees no texture, so no filter (servo-sim refuses one)
    else
      opts+=(--texture-filter "$FILTER")
    fi
    opts+=(-o "$dir")
    [ "$p" != none ] && opts+=(--perturb "$p")
    # the paper's method: patch-grid pairs, quarter turns by the paper's score
    [ "$m" = vitvs ] && opts+=(--refine none --no-rotation-fine --rotation-score paper "${vitvs_opts[@]}")
    echo "table1: $m $cond -> $dir"
    if ! "$VITVS" servo-sim "${opts[@]}" "$@"; then
      echo "table1: servo-sim $m $cond failed; continuing with the others" >&2
      failed+=("$m-$cond")
    fi
  done
done

"$VITVS" report "$OUT" --out "$OUT/report" --with-paper
if [ ${#failed[@]} -gt 0 ]; then
  echo "table1: failed: ${failed[*]}" >&2
  exit 1
fi
