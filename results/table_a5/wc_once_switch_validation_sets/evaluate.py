"""Evaluate the final policies of a task's sweep runs on other validation sets.

    python results/table_a5/wc_once_switch_validation_sets/evaluate.py SWEEP_DIR OUT_CSV ROUTINE [ROUTINE ...] [--task TASK]

SWEEP_DIR is the sweep's output directory (``../runs/sweeps/other_minigrid``). Each run's
``checkpoints/final.pt`` is evaluated on the sweep's own validation set first (it must give the
run's last ``eval.csv`` row back exactly, else the script stops) and then on validation sets 1-5:
200 other layouts from the validation half of the seed range each, with their own action samples.
Rows already in OUT_CSV are kept and their runs not evaluated again, so the script resumes where
it stopped, and a second sweep directory that shares runs with the first adds only its own.
TASK is the sweep task whose runs are evaluated (default ``wc_once_switch``, the task it was
written for).
"""

import argparse
import csv
import json
import sys
from pathlib import Path

import torch

from coopnav_advisor.ppo.ppo import VALIDATION_SEED, evaluate, load_checkpoint, sampling_seed

SETS = [0, 1, 2, 3, 4, 5]  # 0: the sweep's own validation set
FIELDS = ["routine", "draw", "run", "validation_set", "mean_return", "success_rate"]


def finished_runs(sweep_dir: Path, task: str, routine: str) -> list[tuple[int, Path]]:
    """(draw, run directory) of the sweep's finished runs of ``routine`` on ``task``, by draw."""
    records = [json.loads(line) for line in (sweep_dir / "records.jsonl").open()]
    return sorted((r["draw"], sweep_dir / "runs" / f"{task}-{routine}-{r['trial_id']}")
                  for r in records if (r["task"], r["routine"]) == (task, routine))


def main(sweep_dir: str, out_csv: str, routines: list[str], task: str = "wc_once_switch") -> None:
    torch.set_num_threads(1)
    out = Path(out_csv)
    done = set()
    if out.exists():
        done = {(r["run"], int(r["validation_set"])) for r in csv.DictReader(out.open())}
    with out.open("a", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        if not done:
            writer.writeheader()
        for routine in routines:
            for draw, run in finished_runs(Path(sweep_dir), task, routine):
                to_do = [s for s in SETS if (run.name, s) not in done]
                if not to_do:  # e.g. draws another sweep directory's pass has evaluated already
                    continue
                model, cfg = load_checkpoint(run / "checkpoints" / "final.pt")
                for s in to_do:
                    seed = VALIDATION_SEED if s == 0 else s
                    samples = sampling_seed(cfg.eval_sampling, cfg.seed) if s == 0 else s
                    result = evaluate(model, cfg.task, cfg.env_kwargs(validation=True), cfg.eval_episodes,
                                      seed=seed, samples_seed=samples)
                    if s == 0:
                        last = list(csv.DictReader((run / "eval.csv").open()))[-1]
                        if float(last["mean_return"]) != result["mean_return"]:
                            sys.exit(f"{run.name}: the sweep's set gives {result['mean_return']}, eval.csv {last['mean_return']}")
                    writer.writerow({"routine": routine, "draw": draw, "run": run.name, "validation_set": s,
                                     "mean_return": result["mean_return"], "success_rate": result["success_rate"]})
                    f.flush()
                    print(run.name, s, round(result["mean_return"], 4), flush=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir")
    parser.add_argument("out_csv")
    parser.add_argument("routines", nargs="+", metavar="routine")
    parser.add_argument("--task", default="wc_once_switch")
    args = parser.parse_args()
    main(args.sweep_dir, args.out_csv, args.routines, args.task)
