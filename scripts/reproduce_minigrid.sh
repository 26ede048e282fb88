#!/usr/bin/env bash
# Issue 6's experiments: ppo, bc, dagger, bc_then_ppo and advisor on LC Once Switch and WC Corrupt,
# 3 seeds x 1M steps, JOBS runs at a time (one torch thread each). Seed by seed, so that a cut-short
# queue still leaves whole tables. A run with a summary.json is skipped; a killed run starts over.
#
#     OUT=runs/minigrid JOBS=2 scripts/reproduce_minigrid.sh
#     python -m coopnav_advisor.ppo.minigrid_report --runs-dir runs/minigrid
set -euo pipefail
OUT=${OUT:-runs/minigrid}
JOBS=${JOBS:-2}
mkdir -p "$OUT"
for seed in 0 1 2; do
  for task in lc_once_switch wc_corrupt; do
    for method in advisor ppo bc dagger bc_then_ppo; do
      [ -f "$OUT/$task-$method-s$seed/summary.json" ] || echo "$task $method $seed"
    done
  done
done | OUT="$OUT" xargs -P "$JOBS" -L 1 sh -c '
  advisor-grid-train --task "$0" --method "$1" --seed "$2" --total-steps 1000000 \
    --eval-every 500000 --eval-episodes 100 --out-dir "$OUT" --progress false \
    > "$OUT/$0-$1-s$2.log" 2>&1 && echo "done $0 $1 $2" || echo "FAILED $0 $1 $2 (see $OUT/$0-$1-s$2.log)"'
