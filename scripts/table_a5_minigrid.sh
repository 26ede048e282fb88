#!/usr/bin/env bash
# Table A.5's MiniGrid columns on one machine: the sweeps one after another, in the order they
# are to finish (WC Corrupt, ADVISOR and PPO on WC Corrupt at other seeds, LC Once Switch, then
# the other six tasks). Each sweep keeps its
# finished trials and resumes a killed one, so after an interruption the same command goes on
# where it stopped; a sweep that is complete only checks its trials and hands over to the next.
#
#     RUNS=../runs/sweeps JOBS=2 scripts/table_a5_minigrid.sh      (from the checkout)
#
# A sweep that ends with failed trials is reported here and the next one still starts; run the
# same command again to retry them. On a machine that has no $RUNS/<sweep> yet, the sweep starts
# from the snapshot committed in results/table_a5/<sweep>/ (its spec, plan and records), so only
# the trials that snapshot lacks are trained.
set -uo pipefail
RUNS=${RUNS:-../runs/sweeps}
JOBS=${JOBS:-2}
SPECS=coopnav_advisor/experiments/specs
for sweep in wc_corrupt_table_a5:wc_corrupt wc_corrupt_advisor_reseeded:wc_corrupt_advisor_reseeded \
             wc_corrupt_ppo_reseeded:wc_corrupt_ppo_reseeded \
             lc_once_switch_table_a5:lc_once_switch table_a5_other_minigrid:other_minigrid; do
    spec=${sweep%%:*}
    out=${sweep##*:}
    snapshot=results/table_a5/$out
    if [[ ! -e "$RUNS/$out/records.jsonl" && -f "$snapshot/records.jsonl" ]]; then
        mkdir -p "$RUNS/$out"
        cp "$snapshot/spec.toml" "$snapshot/plan.json" "$snapshot/records.jsonl" "$RUNS/$out/"
        echo "table_a5_minigrid.sh: $out starts from the snapshot in $snapshot" >&2
    fi
    advisor-sweep run "$SPECS/$spec.toml" --out "$RUNS/$out" --jobs "$JOBS" --threads 1 \
        || echo "table_a5_minigrid.sh: $spec ended with status $?; going on with the next sweep" >&2
done
