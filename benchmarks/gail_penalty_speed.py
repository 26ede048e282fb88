"""GAIL's gradient penalty with its norm as the released code writes it, and as this checkout takes it.

    python benchmarks/gail_penalty_speed.py [--task lc_once_switch] [--repeats 30]

The released penalty takes ``grad.norm(2, dim=1)`` of the (T, N, H) gradient of the classifier at
the mixed GRU outputs; ``gail.gradient_penalty`` takes the same norm over the last dim of a
(T, H, N) copy. In one process and one torch thread, on a minibatch of the released settings
(100 steps of 10 envs, expert and agent side by side: 20 sequences into the GRU):

1. checks that both give the same penalty and the same discriminator gradients, to float rounding;
2. times, alternating the two, the penalty alone (forward and backward), and one whole
   discriminator step (``gail.discriminator_loss`` and its backward: input layer, GRU(256),
   classifier, penalty); prints the median and quartiles of this process's CPU time in ms and
   the ratio of the medians.
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

import numpy as np
import torch

from crossing_update_speed import minibatch_views

from coopnav_advisor.ppo import gail
from coopnav_advisor.ppo.demos import DemoBatch


def released_penalty(discriminator, expert_encoded, agent_encoded):
    """The released expression: the norm over the strided middle dim of the (T, N, H) gradient."""
    e, p = expert_encoded.detach(), agent_encoded.detach()
    a = torch.rand(*e.shape[:2], 1).expand_as(e)
    mix = (a * e + (1 - a) * p).requires_grad_(True)
    out = discriminator.classifier(mix)
    (grad,) = torch.autograd.grad(out, mix, torch.ones_like(out), create_graph=True)
    return (grad.norm(2, dim=1) - 1).pow(2).mean()


SIDES = {"released norm": released_penalty, "now": gail.gradient_penalty}


def discriminator_step(task: str):
    """A run() of one discriminator loss and backward on a rollout's minibatch (its own flipped copy
    as the expert batch), and the discriminator."""
    model, obs, starts, actions = minibatch_views(task)
    disc = gail.Discriminator(task, 0, model.num_actions)
    expert = DemoBatch(obs.flip(1), starts.flip(1), actions.flip(1), torch.zeros(obs.shape[1], 0))  # no state0 used

    def run():
        torch.manual_seed(0)  # the penalty's mixing weights
        loss, _ = gail.discriminator_loss(disc, expert, obs, actions, starts)
        loss.backward()
    return run, disc


def penalty_only(disc):
    torch.manual_seed(0)
    e, p = torch.randn(100, 10, 256), torch.randn(100, 10, 256)

    def run():
        torch.manual_seed(0)
        gail.gradient_penalty(disc, e, p).backward()
    return run


def check_same(run, disc) -> None:
    grads = []
    for penalty in SIDES.values():
        with mock.patch.object(gail, "gradient_penalty", penalty):
            disc.zero_grad(set_to_none=True)
            run()
            grads.append([q.grad.clone() for q in disc.parameters() if q.grad is not None])
    disc.zero_grad(set_to_none=True)
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * b.abs().max().item())


def cpu_ms(run, disc, repeats: int) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {side: [] for side in SIDES}
    for repeat in range(-3, repeats):  # three untimed rounds of first-call costs
        for side, penalty in SIDES.items():
            with mock.patch.object(gail, "gradient_penalty", penalty):
                start = time.process_time()
                run()
                if repeat >= 0:
                    times[side].append((time.process_time() - start) * 1e3)
                disc.zero_grad(set_to_none=True)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="lc_once_switch")
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)
    step, disc = discriminator_step(args.task)
    check_same(step, disc)
    print(f"| {args.task}, pass | released norm (CPU ms: median, quartiles) | now | speed-up |")
    print("|---|---|---|---|")
    for name, run in (("gradient penalty forward + backward", penalty_only(disc)),
                      ("discriminator step (loss + backward)", step)):
        times = cpu_ms(run, disc, args.repeats)
        cells = [f"{np.median(t):.1f} ({np.percentile(t, 25):.1f}-{np.percentile(t, 75):.1f})" for t in times.values()]
        ratio = np.median(times["released norm"]) / np.median(times["now"])
        print(f"| {name} | {cells[0]} | {cells[1]} | {ratio:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
