#!/usr/bin/env bash
# Moved: issue 6's MiniGrid runs are now the sweep spec
# coopnav_advisor/experiments/specs/minigrid_issue6.toml; this forwards there (a finished trial is
# skipped, a killed one resumes or starts over):
#
#     OUT=runs/minigrid JOBS=2 scripts/reproduce_minigrid.sh
#     python -m coopnav_advisor.experiments.minigrid_report --runs-dir runs/minigrid/runs
set -euo pipefail
OUT=${OUT:-runs/minigrid}
JOBS=${JOBS:-2}
SPEC=$(python -c 'import coopnav_advisor.experiments as e, pathlib; print(pathlib.Path(e.__file__).parent / "specs" / "minigrid_issue6.toml")')
echo "note: scripts/reproduce_minigrid.sh is now: advisor-sweep run $SPEC --out $OUT --jobs $JOBS" >&2
exec advisor-sweep run "$SPEC" --out "$OUT" --jobs "$JOBS"
