"""The crossing model's input layer in an update, this checkout against an earlier commit's, in one process.

    python benchmarks/crossing_update_speed.py [--against 3a923c5] [--repeats 40]

Loads ``coopnav_advisor/ppo/minigrid_model.py`` as it was at ``--against`` (``git show``; the
default is the last commit whose update summed a view's input rows by a one-hot matrix product)
beside the current module. Per task, on the views of a rollout of an untrained policy (100 steps
of 10 envs: one minibatch of the released settings, 20 envs x 100 steps in 2 minibatches):

1. checks that both versions' ``cell_gate_inputs`` give the same gate inputs and the same
   gradients of the embeddings, the input weight and the bias, to float rounding (1e-5 of each
   tensor's largest entry: a gradient entry sums some 50k terms);
2. times, alternating the two versions, a forward and backward of ``MiniGridActorCritic.unroll``
   (the input layer, the LSTM and the heads) and of GAIL's discriminator over an expert and an
   agent minibatch side by side (its input layer, GRU(256) and classifier); prints the median
   and quartiles of this process's CPU time in ms, and the ratio of the medians.

Only the input layer differs between the two sides; the rest of each pass is the same code.
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

import numpy as np
import torch

from crossing_env_speed import module_at

from coopnav_advisor.ppo import gail, minigrid_model


def minibatch_views(task: str, steps: int = 100, envs: int = 10, seed: int = 0):
    """A fresh model, the views (T, B, 7, 7, 3), episode starts and actions of a rollout of its policy."""
    from coopnav_advisor.grid import make_batched
    from coopnav_advisor.ppo import TrainConfig
    from coopnav_advisor.ppo.ppo import build_run_model
    from coopnav_advisor.ppo.rollout import RolloutCollector

    cfg = TrainConfig(task=task, method="advisor").resolved()
    torch.manual_seed(seed)
    model = build_run_model(cfg)
    collector = RolloutCollector(make_batched(task, envs, seed=seed, **cfg.env_kwargs()), model,
                                 np.random.default_rng(seed))
    rollout = collector.collect(steps, [0.0] * steps)
    return model, rollout.obs, rollout.starts, rollout.actions


def check_equal(then, model, obs) -> None:
    """Both versions' gate inputs and gradients agree to float rounding (AssertionError otherwise)."""
    lstm, flat = model.lstm, obs.reshape(-1, *obs.shape[2:])
    weights = torch.randn(flat.shape[0], lstm.weight_ih_l0.shape[0], generator=torch.Generator().manual_seed(0))
    results = []
    for module in (then, minigrid_model):
        model.zero_grad(set_to_none=True)
        out = module.cell_gate_inputs(flat, model.embed, model.offsets, lstm.weight_ih_l0,
                                      lstm.bias_ih_l0 + lstm.bias_hh_l0)
        (out * weights).sum().backward()
        results.append([out.detach(), model.embed.weight.grad, lstm.weight_ih_l0.grad, lstm.bias_ih_l0.grad])
    model.zero_grad(set_to_none=True)
    for a, b in zip(*results):  # sums of ~50k terms: rounding on the scale of the largest entry
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5 * b.abs().max().item())


def model_pass(model, obs, starts):
    def run():
        logits, aux, value = model.unroll(obs, starts, model.initial_state(obs.shape[1]))
        (logits.logsumexp(-1).sum() + aux.logsumexp(-1).sum() + value.pow(2).sum()).backward()
        model.zero_grad(set_to_none=True)
    return run


def discriminator_pass(task: str, model, obs, starts, actions):
    disc = gail.Discriminator(task, 0, model.num_actions)
    both = [torch.cat([x, x.flip(1)], dim=1) for x in (obs, actions, starts)]  # expert and agent side by side

    def run():
        disc(*both).sum().backward()
        disc.zero_grad(set_to_none=True)
    return run


def cpu_ms(run, then, repeats: int) -> dict[str, list[float]]:
    """CPU ms of ``run`` with the input layer of ``then`` and of this checkout, alternating."""
    sides = {"then": then.cell_gate_inputs, "now": minigrid_model.cell_gate_inputs}
    times: dict[str, list[float]] = {side: [] for side in sides}
    for repeat in range(-3, repeats):  # three rounds of first-call costs, untimed
        for side, layer in sides.items():
            with mock.patch.object(minigrid_model, "cell_gate_inputs", layer), \
                    mock.patch.object(gail, "cell_gate_inputs", layer):
                start = time.process_time()
                run()
                if repeat >= 0:
                    times[side].append((time.process_time() - start) * 1e3)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", default="3a923c5")
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--tasks", nargs="+", default=["wc_corrupt", "lc_once_switch"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    then = module_at(args.against, "coopnav_advisor/ppo/minigrid_model.py")
    print(f"| task, pass | {args.against} (CPU ms: median, quartiles) | now | speed-up |")
    print("|---|---|---|---|")
    for task in args.tasks:
        model, obs, starts, actions = minibatch_views(task)
        check_equal(then, model, obs)
        for name, run in (("model forward + backward", model_pass(model, obs, starts)),
                          ("GAIL discriminator forward + backward",
                           discriminator_pass(task, model, obs, starts, actions))):
            times = cpu_ms(run, then, args.repeats)
            cells = [f"{np.median(t):.1f} ({np.percentile(t, 25):.1f}-{np.percentile(t, 75):.1f})"
                     for t in times.values()]
            ratio = np.median(times["then"]) / np.median(times["now"])
            print(f"| {task}, {name} | {cells[0]} | {cells[1]} | {ratio:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
