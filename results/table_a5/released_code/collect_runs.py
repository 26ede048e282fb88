"""Collect the test results of released-code runs into one CSV, beside their published runs.

    python results/table_a5/released_code/collect_runs.py $RELEASED_ROOT/runs \
        --machine "AMD EPYC (AVX2), 2 cores" --exclude smoke \
        > results/table_a5/released_code/runs.csv

Run it from the checkout, with this project installed. A run directory is one made by
``run_released.sh``. Each test of a checkpoint (``metrics/**/metrics__test_*.json``) is one row.
The row gives the run's routine, draw and seed, read from its first training log, and the
published run's reward at the same step (``../released_draws.csv``). The draw is the one whose
hyperparameters equal the run's. ``tested_with`` is the number of checkpoints its tester tested, one
after another (1: this one alone; ``test_all_ckpts.sh``: all of the run's), ``test_position`` this
one's place among them; the tester's action samples go on from one checkpoint to the next.
Directories without a test are left out.
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import math
import os
import re
import sys

from coopnav_advisor.experiments.released import RELEASED_ENVS, RELEASED_EXP_TYPES, load_released_draws

DRAWS_CSV = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "released_draws.csv")
FIELDS = ["run", "task", "routine", "draw", "lr", "alpha", "stage_split", "seed", "training_steps",
          "test_tasks", "tested_with", "test_position", "reward", "success", "ep_length", "published_reward",
          "machine"]
_TASK_OF = {env: task for task, env in RELEASED_ENVS.items()}
_ROUTINE_OF = {exp: routine for routine, exp in RELEASED_EXP_TYPES.items()}


def _launch(run_dir: str) -> tuple[str, int, dict]:
    """(experiment type, seed, config kwargs) from the first line of the run's training log that gives them."""
    with open(os.path.join(run_dir, "train.log"), errors="replace") as log:
        for line in log:
            if "Running with args" in line:
                exp = re.search(r"experiment='([^']+)'", line).group(1)
                seed = int(re.search(r"\bseed=(\d+)", line).group(1))
                kwargs = json.loads(re.search(r"config_kwargs='([^']+)'", line).group(1))
                return exp, seed, kwargs
    raise ValueError(f"{run_dir}/train.log has no 'Running with args' line")


def _same(a: float | None, b: float | None) -> bool:
    return (a is None) == (b is None) and (a is None or math.isclose(a, b, rel_tol=1e-12))


def rows(runs_root: str, machine: str, exclude: tuple[str, ...] = ()) -> list[dict]:
    released = load_released_draws(DRAWS_CSV)
    out = []
    for run_dir in sorted(glob.glob(os.path.join(runs_root, "*", ""))):
        if os.path.basename(os.path.normpath(run_dir)) in exclude or not os.path.exists(os.path.join(run_dir, "train.log")):
            continue
        exp, seed, kw = _launch(run_dir)
        task, routine = _TASK_OF[kw["task_name"]], _ROUTINE_OF[exp]
        lr, alpha, split = kw["LR"], kw.get("FIXED_ALPHA"), kw.get("TF_RATIO")
        draws = [r for r in released.get((task, routine), {}).values()
                 if _same(r.params.get("lr"), lr) and _same(r.params.get("alpha"), alpha)
                 and _same(r.params.get("stage_split"), split)]
        published = dict(zip(draws[0].steps, draws[0].rewards)) if len(draws) == 1 else {}
        tests = glob.glob(os.path.join(run_dir, "metrics", "**", "metrics__test_*.json"), recursive=True)
        for path in tests:
            results = json.load(open(path))
            for position, result in enumerate(results, 1):
                step = int(result["training_steps"])
                out.append({
                    "run": os.path.basename(os.path.normpath(run_dir)), "task": task, "routine": routine,
                    "draw": draws[0].draw if len(draws) == 1 else "", "lr": lr, "alpha": alpha or "",
                    "stage_split": split or "", "seed": seed, "training_steps": step,
                    "test_tasks": len(result["tasks"]), "tested_with": len(results), "test_position": position,
                    "reward": round(result["reward"], 6), "success": round(result["success"], 6),
                    "ep_length": round(result["ep_length"], 2),
                    "published_reward": _published_at(published, step),
                    "machine": machine})
    return sorted(out, key=lambda r: (r["routine"], r["draw"], r["seed"], r["tested_with"], r["training_steps"]))


def _published_at(published: dict[int, float], step: int) -> float | str:
    """The published run's reward at ``step``: at that very step if it was evaluated there, else at
    one within 2000 steps (the published runs were evaluated every 250k steps; a checkpoint a
    rollout past one is that one); "" if none. Some routines have both 1,000,000 and 1,002,000."""
    if step in published:
        return published[step]
    return next((v for s, v in published.items() if abs(s - step) <= 2000), "")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs_root", help="directory holding run_released.sh's run directories")
    parser.add_argument("--machine", required=True, help="what machine ran them, for the machine column")
    parser.add_argument("--exclude", action="append", default=[], metavar="RUN",
                        help="leave out this run directory (a smoke test, say); repeatable")
    args = parser.parse_args(argv)
    writer = csv.DictWriter(sys.stdout, FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows(args.runs_root, args.machine, tuple(args.exclude)))


if __name__ == "__main__":
    main()
