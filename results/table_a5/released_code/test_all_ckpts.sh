#!/usr/bin/env bash
# Test every checkpoint of a released run in one tester, as the released HP search does
# (random_hp_search.py hands AllenAct's start_test the run's checkpoint directory):
#   test_all_ckpts.sh EXP OUTDIR SEED   (NUM_TEST_TASKS, default 200)
# The tester seeds torch with 12345 once and tests the checkpoints in order of their steps, so
# each one samples its actions from where the one before stopped. test_ckpt.sh tests one alone.
set -euo pipefail
# a run directory of run_released.sh holds one checkpoint directory (a resumed run would hold two)
CKDIRS=$(find "$2/checkpoints" -name '*.pt' -printf '%h\n' | sort -u)
[ "$(echo "$CKDIRS" | wc -l)" = 1 ] || { echo "test_all_ckpts.sh: more than one checkpoint directory in $2" >&2; exit 1; }
CKDIR=$CKDIRS
exec "$(dirname "$0")/test_ckpt.sh" "$1" "$2" "$CKDIR" "$3"
