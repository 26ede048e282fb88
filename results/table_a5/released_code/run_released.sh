#!/usr/bin/env bash
# Train + test one released ADVISOR-project MiniGrid/PD experiment with the released code
# (AllenAct 894c2ce1 + allenai/advisor in projects/advisor), the way
# projects/advisor/minigrid_and_pd_scripts/random_hp_search.py does it:
#   train with 1 sampler process per worker, then test the LAST checkpoint.
#
# Usage:
#   run_released.sh EXP ENV LR ALPHA_OR_none TF_OR_none SEED STEPS OUTDIR
#     EXP    experiment file in projects/advisor/minigrid_and_pd_experiments (e.g. advisor, ppo, bc, dagger ...)
#     ENV    task name (e.g. WallCrossingCorruptExpertS25N10)
#     LR     learning rate                      -> config_kwargs "LR"
#     ALPHA  FIXED_ALPHA, or "none" to omit     -> config_kwargs "FIXED_ALPHA"
#     TF     TF_RATIO, or "none" to omit        -> config_kwargs "TF_RATIO"
#     SEED   allenact --seed
#     STEPS  total training steps               -> config_kwargs "MG_TOTAL_TRAIN_STEPS" (patched to be a field)
#     OUTDIR output directory (allenact -o); logs go to OUTDIR/train.log, OUTDIR/test.log
# Env vars (optional):
#   NUM_TEST_TASKS (default 200)  number of test tasks (first N of the released test seed list)
#   SKIP_TRAIN=1                  only run the test on the last checkpoint already in OUTDIR
set -euo pipefail

if [ $# -ne 8 ]; then
  sed -n 2,20p "$0"; exit 1
fi
EXP=$1; ENVNAME=$2; LR=$3; ALPHA=$4; TF=$5; SEED=$6; STEPS=$7; OUTDIR=$8
NUM_TEST_TASKS=${NUM_TEST_TASKS:-200}

ROOT=${RELEASED_ROOT:-/work/released}
source "$ROOT/venv/bin/activate"
export PYTHONPATH="$ROOT/allenact:$ROOT/allenact/projects/advisor:${PYTHONPATH:-}"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
export CUDA_VISIBLE_DEVICES=""

mkdir -p "$OUTDIR"
OUTDIR=$(cd "$OUTDIR" && pwd)
cd "$ROOT/allenact"

# config_kwargs as the released HP search builds them: task_name, GPU_ID, TEST_SEED_OFFSET + hp kwargs
mk_kwargs() {  # $1 = extra json fragment
  python - "$ENVNAME" "$LR" "$ALPHA" "$TF" "$STEPS" "$1" <<'EOF'
import json, sys
env, lr, alpha, tf, steps, extra = sys.argv[1:]
kw = {"task_name": env, "GPU_ID": None, "TEST_SEED_OFFSET": 0, "LR": float(lr)}
if alpha.lower() != "none": kw["FIXED_ALPHA"] = float(alpha)
if tf.lower() != "none": kw["TF_RATIO"] = float(tf)
kw["MG_TOTAL_TRAIN_STEPS"] = int(float(steps))
kw.update(json.loads(extra))
print(json.dumps(kw))
EOF
}

BASE=projects/advisor/minigrid_and_pd_experiments
TRAIN_KW=$(mk_kwargs '{}')
TEST_KW=$(mk_kwargs "{\"NUM_TEST_TASKS\": $NUM_TEST_TASKS}")

if [ "${SKIP_TRAIN:-0}" != "1" ]; then
  echo "train config_kwargs: $TRAIN_KW" | tee "$OUTDIR/train_cmd.txt"
  T0=$(date +%s)
  python main.py "$EXP" -b "$BASE" -o "$OUTDIR" -s "$SEED" -m 1 \
      --config_kwargs "$TRAIN_KW" > "$OUTDIR/train.log" 2>&1
  T1=$(date +%s)
  echo "train_wall_seconds $((T1-T0))" | tee -a "$OUTDIR/times.txt"
fi

# last checkpoint (largest step count)
CKPT=$(python - "$OUTDIR" <<'EOF'
import glob, os, re, sys
cks = glob.glob(os.path.join(sys.argv[1], "checkpoints", "**", "*.pt"), recursive=True)
assert cks, "no checkpoints found"
print(max(cks, key=lambda p: int(re.search(r"steps_(\d+)", os.path.basename(p)).group(1))))
EOF
)
echo "testing checkpoint: $CKPT" | tee "$OUTDIR/test_cmd.txt"
echo "test config_kwargs: $TEST_KW" | tee -a "$OUTDIR/test_cmd.txt"
T0=$(date +%s)
python main.py "$EXP" -b "$BASE" -o "$OUTDIR" -s "$SEED" -m 1 --eval -c "$CKPT" \
    --config_kwargs "$TEST_KW" > "$OUTDIR/test.log" 2>&1
T1=$(date +%s)
echo "test_wall_seconds $((T1-T0))" | tee -a "$OUTDIR/times.txt"

# summary of the test metrics json
python - "$OUTDIR" <<'EOF' | tee "$OUTDIR/test_summary.txt"
import glob, json, os, sys
fs = sorted(glob.glob(os.path.join(sys.argv[1], "metrics", "**", "metrics__test_*.json"), recursive=True), key=os.path.getmtime)
res = json.load(open(fs[-1]))
for r in res:
    print(json.dumps({k: v for k, v in r.items() if not isinstance(v, (list, dict))}, sort_keys=True))
print("metrics file:", fs[-1])
EOF
