#!/usr/bin/env bash
# Keep the run records of a script's run directories in the repository (assets/measured/README.md):
# for every directory under OUT that holds a config.json, its config.json and run records
# (runs*.jsonl of a servo run directory, trials*.jsonl of a grasp one) go to DEST/<directory name>/ (no
# trajectories, no recordings). A run still being written is left out
# (a last line without its newline), so this may run beside a job that is still going.
#
#   bash commands/keep_records.sh OUT DEST      e.g. runs/refine assets/measured/refine
set -euo pipefail
[ $# -eq 2 ] || { echo "usage: keep_records.sh OUT DEST" >&2; exit 2; }
out=$1 dest=$2
[ -d "$out" ] || { echo "keep_records: $out: no such directory" >&2; exit 2; }
n=0
for cfg in "$out"/*/config.json; do
  [ -f "$cfg" ] || continue
  d=$(dirname "$cfg")
  t="$dest/$(basename "$d")"
  mkdir -p "$t"
  cp "$cfg" "$t/config.json"
  for log in "$d"/runs*.jsonl "$d"/trials*.jsonl; do
    [ -f "$log" ] || continue
    # up to the last newline: whole lines only
    keep=$(wc -c < "$log")
    if [ "$keep" -gt 0 ] && [ "$(tail -c 1 "$log" | wc -l)" -eq 0 ]; then
      keep=$((keep - $(tail -n 1 "$log" | wc -c)))  # the last line has no newline yet
    fi
    head -c "$keep" "$log" > "$t/$(basename "$log")"
  done
  n=$((n + 1))
done
echo "keep_records: $n run directories from $out -> $dest"
