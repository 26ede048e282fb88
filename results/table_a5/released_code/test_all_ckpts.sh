#!/usr/bin/env bash
# Test every checkpoint of a released run in one tester, as the released HP search does
# (random_hp_search.py hands AllenAct's start_test the run's checkpoint directory):
#   test_all_ckpts.sh EXP OUTDIR SEED   (kwargs from OUTDIR/train_cmd.txt; NUM_TEST_TASKS, default 200)
# The tester seeds torch with 12345 once and tests the checkpoints in order of their steps, so
# each one samples its actions from where the one before stopped. test_ckpt.sh tests one alone.
set -euo pipefail
EXP=$1; OUTDIR=$(cd "$2" && pwd); SEED=$3
ROOT=${RELEASED_ROOT:-/work/released}
source "$ROOT/venv/bin/activate"
export PYTHONPATH="$ROOT/allenact:$ROOT/allenact/projects/advisor:${PYTHONPATH:-}"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 CUDA_VISIBLE_DEVICES=""
cd "$ROOT/allenact"
KW=$(head -1 "$OUTDIR/train_cmd.txt" | sed 's/^train config_kwargs: //' | python -c 'import json,sys; d=json.load(sys.stdin); d["NUM_TEST_TASKS"]=int(__import__("os").environ.get("NUM_TEST_TASKS","200")); print(json.dumps(d))')
CKDIR=$(dirname "$(find "$OUTDIR/checkpoints" -name '*.pt' | head -1)")
python main.py "$EXP" -b projects/advisor/minigrid_and_pd_experiments -o "$OUTDIR" -s "$SEED" -m 1 --eval -c "$CKDIR" \
    --config_kwargs "$KW" > "$OUTDIR/test_all.log" 2>&1
grep -o "num_test_tasks_complete ${NUM_TEST_TASKS:-200}.*" "$OUTDIR/test_all.log" | tail -4
