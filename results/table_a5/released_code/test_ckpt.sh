#!/usr/bin/env bash
# Test one given checkpoint of a released run: test_ckpt.sh EXP OUTDIR CKPT SEED (kwargs from OUTDIR/train_cmd.txt).
# CKPT may also be a directory of checkpoints: one tester then tests them all, in order of their
# steps (test_all_ckpts.sh).
set -euo pipefail
EXP=$1; OUTDIR=$(cd "$2" && pwd); CKPT=$(realpath "$3"); SEED=$4
ROOT=${RELEASED_ROOT:-/work/released}
source "$ROOT/venv/bin/activate"
export PYTHONPATH="$ROOT/allenact:$ROOT/allenact/projects/advisor:${PYTHONPATH:-}"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 CUDA_VISIBLE_DEVICES=""
cd "$ROOT/allenact"
KW=$(head -1 "$OUTDIR/train_cmd.txt" | sed 's/^train config_kwargs: //' | python -c 'import json,sys; d=json.load(sys.stdin); d["NUM_TEST_TASKS"]=int(__import__("os").environ.get("NUM_TEST_TASKS","200")); print(json.dumps(d))')
if [ -d "$CKPT" ]; then
  LOG="$OUTDIR/test_all.log"; TESTS=$(ls "$CKPT"/*.pt | wc -l)
else
  LOG="$OUTDIR/test_$(basename "$CKPT" .pt | grep -o 'steps_[0-9]*').log"; TESTS=1
fi
python main.py "$EXP" -b projects/advisor/minigrid_and_pd_experiments -o "$OUTDIR" -s "$SEED" -m 1 --eval -c "$CKPT" --config_kwargs "$KW" > "$LOG" 2>&1
grep -o "num_test_tasks_complete ${NUM_TEST_TASKS:-200}.*" "$LOG" | tail -n "$TESTS"
