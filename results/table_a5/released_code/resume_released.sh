#!/usr/bin/env bash
# Resume a released-code training run from its latest checkpoint, then test its last checkpoint.
# Usage: resume_released.sh EXP ENV LR ALPHA TF SEED STEPS OUTDIR, with the arguments the run was started
# with: training resumes with the config kwargs run_released.sh wrote to OUTDIR/train_cmd.txt (so a
# larger STEPS does not train longer); the other arguments go to run_released.sh's test.
set -euo pipefail
EXP=$1; ENVNAME=$2; LR=$3; ALPHA=$4; TF=$5; SEED=$6; STEPS=$7; OUTDIR=$(cd "$8" && pwd)
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=${RELEASED_ROOT:-/work/released}
source "$ROOT/venv/bin/activate"
export PYTHONPATH="$ROOT/allenact:$ROOT/allenact/projects/advisor:${PYTHONPATH:-}"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 CUDA_VISIBLE_DEVICES=""
cd "$ROOT/allenact"
BASE=projects/advisor/minigrid_and_pd_experiments
TRAIN_KW=$(head -1 "$OUTDIR/train_cmd.txt" | sed 's/^train config_kwargs: //')
latest() { python - "$OUTDIR" <<'PY'
import glob, os, re, sys
cks = glob.glob(os.path.join(sys.argv[1], "checkpoints", "**", "*.pt"), recursive=True)
print(max(cks, key=lambda p: int(re.search(r"steps_(\d+)", os.path.basename(p)).group(1))))
PY
}
CKPT=$(latest)
echo "resuming from $CKPT with $TRAIN_KW" | tee -a "$OUTDIR/resume_cmd.txt"
T0=$(date +%s)
python main.py "$EXP" -b "$BASE" -o "$OUTDIR" -s "$SEED" -m 1 -c "$CKPT" --config_kwargs "$TRAIN_KW" > "$OUTDIR/train_resume.log" 2>&1
echo "resume_train_wall_seconds $(( $(date +%s) - T0 ))" | tee -a "$OUTDIR/times.txt"
SKIP_TRAIN=1 "$HERE/run_released.sh" "$EXP" "$ENVNAME" "$LR" "$ALPHA" "$TF" "$SEED" "$STEPS" "$OUTDIR"
