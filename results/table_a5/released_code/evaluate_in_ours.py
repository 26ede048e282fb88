#!/usr/bin/env python
"""Evaluate released-code MiniGrid checkpoints and our own ones with our evaluator, side by side.

    python results/table_a5/released_code/evaluate_in_ours.py --task-from OUR_CKPT \
        [--ours OUR_CKPT ...] [--released RELEASED_CKPT ...] [--episodes 1000]

Run in this project's venv. A released checkpoint (AllenAct's ``.pt``, its ``model_state_dict``)
is moved into our ``MiniGridActorCritic`` by ``coopnav_advisor.ppo.minigrid_model``'s
``load_released_weights``; with the same parameters the two models compute the same outputs
(``tests/test_released_advisor_gradients.py``). All policies are then evaluated on the same
validation episodes as the sweeps (``coopnav_advisor.ppo.ppo.evaluate``), so a difference left
between them lies in the trained weights, not in the two codes' tests. ``--task-from`` names one
of our checkpoints whose task and environment settings are used.
"""

from __future__ import annotations

import argparse

import torch

from coopnav_advisor.ppo.minigrid_model import load_released_weights
from coopnav_advisor.ppo.ppo import evaluate, load_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task-from", required=True, help="one of our checkpoints: its task and env settings")
    parser.add_argument("--ours", nargs="*", default=[], help="our checkpoints (final.pt of a run directory)")
    parser.add_argument("--released", nargs="*", default=[], help="released AllenAct checkpoints (.pt)")
    parser.add_argument("--episodes", type=int, default=1000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    _, config = load_checkpoint(args.task_from)
    env_kwargs = config.env_kwargs(validation=True)  # the sweeps' evaluation env, not the training one
    runs = [("ours", p, load_checkpoint(p)[0]) for p in args.ours]
    for path in args.released:
        weights = torch.load(path, map_location="cpu", weights_only=True)["model_state_dict"]
        runs.append(("released", path, load_released_weights(load_checkpoint(args.task_from)[0], weights).eval()))
    for side, path, model in runs:
        result = evaluate(model, config.task, env_kwargs, args.episodes)
        print(f"{side}\t{result['mean_return']:.4f}\t{result['success_rate']:.3f}\t{path}", flush=True)


if __name__ == "__main__":
    main()
