#!/usr/bin/env python
"""Evaluate released-code MiniGrid checkpoints and our own ones with our evaluator, side by side.

    python results/table_a5/released_code/evaluate_in_ours.py --task-from OUR_CKPT \
        [--ours OUR_CKPT ...] [--released RELEASED_CKPT ...] [--episodes 1000]

Run in this project's venv. A released checkpoint (AllenAct's ``.pt``, its ``model_state_dict``)
is moved into our ``MiniGridActorCritic``, parameter by parameter: the three embedding tables
into ours at their channels' offsets, the LSTM and its learned start state as they are, and the
head's rows (actor, then ADVISOR's auxiliary actor if present, then the critic) into our heads.
``tests/test_released_advisor_gradients.py`` shows that with the same parameters the two models
compute the same outputs. All policies are then evaluated on the same validation episodes as the
sweeps (``coopnav_advisor.ppo.ppo.evaluate``), so a difference left between them lies in the
trained weights, not in the two codes' tests. ``--task-from`` names one of our checkpoints whose
task and environment settings are used.
"""

from __future__ import annotations

import argparse

import torch

from coopnav_advisor.grid.crossing import OBS_VOCAB
from coopnav_advisor.ppo.minigrid_model import MiniGridActorCritic
from coopnav_advisor.ppo.ppo import evaluate, load_checkpoint

LSTM = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")


def released_into(model: MiniGridActorCritic, path: str) -> MiniGridActorCritic:
    """``model`` with the parameters of the released checkpoint at ``path``."""
    w = torch.load(path, map_location="cpu", weights_only=True)["model_state_dict"]
    offsets = {"object": 0, "color": OBS_VOCAB[0], "state": OBS_VOCAB[0] + OBS_VOCAB[1]}
    head_w, head_b = w["actor_critic.ac_nonrecurrent_head.linear.weight"], w["actor_critic.ac_nonrecurrent_head.linear.bias"]
    a = model.num_actions
    if len(head_b) == 2 * a + 1:
        heads = (model.actor, model.aux_actor, model.critic)
    elif len(head_b) == a + 1:
        heads = (model.actor, model.critic)
    else:
        raise ValueError(f"{path}: a head of {len(head_b)} rows fits neither {a + 1} (PPO) nor {2 * a + 1} (ADVISOR)")
    with torch.no_grad():
        for name, offset in offsets.items():
            table = w[f"{name}_embedding.weight"]
            model.embed.weight[offset:offset + len(table)] = table
        for k in LSTM:
            getattr(model.lstm, k).copy_(w[f"actor_critic.state_encoder.rnn.{k}"])
        model.start_state.copy_(w["actor_critic.state_encoder.init_hidden_state"].view(-1))
        start = 0
        for head in heads:
            rows = head.weight.shape[0]
            head.weight.copy_(head_w[start:start + rows])
            head.bias.copy_(head_b[start:start + rows])
            start += rows
    model._folded = None  # the acting tables were built from the old parameters
    return model.eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task-from", required=True, help="one of our checkpoints: its task and env settings")
    parser.add_argument("--ours", nargs="*", default=[], help="our checkpoints (final.pt of a run directory)")
    parser.add_argument("--released", nargs="*", default=[], help="released AllenAct checkpoints (.pt)")
    parser.add_argument("--episodes", type=int, default=1000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    _, config = load_checkpoint(args.task_from)
    env_kwargs = config.env_kwargs()
    runs = [("ours", p, load_checkpoint(p)[0]) for p in args.ours]
    runs += [("released", p, released_into(load_checkpoint(args.task_from)[0], p)) for p in args.released]
    for side, path, model in runs:
        result = evaluate(model, config.task, env_kwargs, args.episodes)
        print(f"{side}\t{result['mean_return']:.4f}\t{result['success_rate']:.3f}\t{path}", flush=True)


if __name__ == "__main__":
    main()
