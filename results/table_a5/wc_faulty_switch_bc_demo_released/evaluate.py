"""Evaluate released-code checkpoints and our own on the six validation sets of
``../wc_faulty_switch_validation_sets/`` (set 0: the sweep's own), in our evaluator.

    python results/table_a5/wc_faulty_switch_bc_demo_released/evaluate.py OUT_CSV TASK_FROM \
        [--ours CKPT ...] [--released CKPT ...]

Run in this project's venv. TASK_FROM is one of our checkpoints of the task: its config gives the
validation env, the episode count and the sweep's action-sampling seed. A released checkpoint
(AllenAct's ``.pt``) is moved into our model with ``load_released_weights``, as in
``../released_code/evaluate_in_ours.py``. The sets are those of ``evaluate.py`` there: set 0 the
sweep's layouts and samples, set s > 0 layouts and samples seeded s. Rows already in OUT_CSV are
kept, so the script resumes where it stopped.
"""

import argparse
import csv
import re
from pathlib import Path

import torch

from coopnav_advisor.ppo.minigrid_model import load_released_weights
from coopnav_advisor.ppo.ppo import VALIDATION_SEED, evaluate, load_checkpoint, sampling_seed

SETS = [0, 1, 2, 3, 4, 5]
FIELDS = ["code", "run", "step", "validation_set", "mean_return", "success_rate"]


def released_step(path: str) -> int:
    return int(re.search(r"steps_(\d+)", Path(path).name).group(1))


def run_name(code: str, path: str) -> str:
    """The run directory: ours RUN/checkpoints/final.pt, released RUN/checkpoints/EXPERIMENT/TIME/*.pt."""
    return Path(path).parents[1 if code == "ours" else 3].name


def load_policy(code: str, path: str, task_from: str) -> torch.nn.Module:
    """Our checkpoint as it is, or a released one moved into the model of ``task_from``."""
    if code == "ours":
        return load_checkpoint(path)[0]
    weights = torch.load(path, map_location="cpu", weights_only=True)["model_state_dict"]
    return load_released_weights(load_checkpoint(task_from)[0], weights).eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_csv")
    parser.add_argument("task_from")
    parser.add_argument("--ours", nargs="*", default=[])
    parser.add_argument("--released", nargs="*", default=[])
    args = parser.parse_args()
    torch.set_num_threads(1)
    _, cfg = load_checkpoint(args.task_from)
    out = Path(args.out_csv)
    done = {(r["run"], int(r["step"]), int(r["validation_set"])) for r in csv.DictReader(out.open())} if out.exists() else set()
    policies = [("ours", p, cfg.total_steps) for p in args.ours]
    policies += [("released", p, released_step(p)) for p in args.released]
    with out.open("a", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        if not done:
            writer.writeheader()
        for code, path, step in policies:
            to_do = [s for s in SETS if (run_name(code, path), step, s) not in done]
            if not to_do:
                continue
            model = load_policy(code, path, args.task_from)
            for s in to_do:
                seed = VALIDATION_SEED if s == 0 else s
                samples = sampling_seed(cfg.eval_sampling, cfg.seed) if s == 0 else s
                result = evaluate(model, cfg.task, cfg.env_kwargs(validation=True), cfg.eval_episodes,
                                  seed=seed, samples_seed=samples)
                writer.writerow({"code": code, "run": run_name(code, path), "step": step, "validation_set": s,
                                 "mean_return": result["mean_return"], "success_rate": result["success_rate"]})
                f.flush()
                print(code, run_name(code, path), step, s, round(result["mean_return"], 4), flush=True)


if __name__ == "__main__":
    main()
