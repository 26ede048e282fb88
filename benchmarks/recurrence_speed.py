"""The compiled recurrence loops (``ppo.kernels``) against the Python loops, in one process.

    python benchmarks/recurrence_speed.py [--threads 1] [--repeats 20] [--against COMMIT]

Times forward + backward of ``masked_lstm`` and ``masked_gru`` at the shapes training uses (a PPO
minibatch of 10 envs x 100 steps with the 128-unit LSTM; a population of 10 such LSTMs; GAIL's
discriminator GRU, 256 units on 20 sequences), then one whole PPO update (4 epochs x 2
minibatches) on PoisonedDoors and LC Once Switch and one GAIL discriminator update on
PoisonedDoors and on LC Once Switch (its input layer over a minibatch of views, GRU and
classifier), and the crossing input layer's sum of table rows alone (``rows_sum``), each way,
alternating, and prints milliseconds and the ratio.

With ``--against COMMIT`` the other side is not the Python loops but the compiled loops of
``recurrence_kernels.cpp`` as it was at that commit (built beside this checkout's with its flags,
once per machine: ``kernels.build_source``): both sides run the same Python, only the C++
differs. It first checks that the two builds give the same outputs and gradients to float
rounding, on every case it times, and times with this process's CPU clock (one thread), which
other jobs on the machine move less than the wall clock.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable
from unittest import mock

import numpy as np
import torch

from coopnav_advisor.ppo import kernels
from coopnav_advisor.ppo.recurrence import masked_gru, masked_lstm


def _median_ms(fn, repeats: int) -> tuple[float, float]:
    """Median milliseconds of ``fn`` with the compiled loops and with the Python loops, the two
    interleaved so that a change in the machine's load hits both."""
    fn()
    with kernels.python_loops():
        fn()
    compiled, python = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        compiled.append(time.perf_counter() - t)
        with kernels.python_loops():
            t = time.perf_counter()
            fn()
            python.append(time.perf_counter() - t)
    return statistics.median(compiled) * 1e3, statistics.median(python) * 1e3


def extension_at(commit: str):
    """The recurrence extension built from ``recurrence_kernels.cpp`` as it was at ``commit``."""
    from coopnav_advisor.kernels import EXTENSIONS, build_source

    root = Path(__file__).resolve().parents[1]
    path = EXTENSIONS["recurrence"].source.relative_to(root)
    source = subprocess.run(["git", "-C", str(root), "show", f"{commit}:{path}"],
                            check=True, capture_output=True, text=True).stdout
    return build_source("recurrence", source)


def _using(module):
    """A block in which the recurrences and the crossing model use ``module``'s compiled loops."""
    return mock.patch.object(kernels, "compiled", lambda: module)


def _median_cpu_ms_against(fn, then, repeats: int) -> tuple[float, float]:
    """Median CPU ms of ``fn`` with this checkout's compiled loops and with ``then``'s, alternating
    which goes first."""
    sides = [("now", kernels.build()), ("then", then)]
    times: dict[str, list[float]] = {"now": [], "then": []}
    for repeat in range(-2, repeats):  # two rounds of first-call costs, untimed
        for side, module in sides if repeat % 2 else sides[::-1]:
            with _using(module):
                start = time.process_time()
                fn()
                if repeat >= 0:
                    times[side].append(time.process_time() - start)
    return statistics.median(times["now"]) * 1e3, statistics.median(times["then"]) * 1e3


@dataclass
class Case:
    """A timed pass: ``run()`` returns its scalar loss after the backward pass, which leaves the
    gradients in ``parameters`` (None: a pass that steps an optimiser, whose results are not
    compared)."""
    run: Callable[[], torch.Tensor]
    parameters: list[torch.Tensor] | None


def _loss_case(loss: Callable[[], torch.Tensor], parameters: list[torch.Tensor]) -> Case:
    def run():
        value = loss()
        value.backward()
        return value
    return Case(run, parameters)


def check_same_results(then, cases) -> None:
    """Both builds give every comparable case's loss and gradients to float rounding
    (AssertionError otherwise)."""
    for name, case, _ in cases:
        if case.parameters is None:
            continue
        results = []
        for module in (kernels.build(), then):
            for p in case.parameters:
                p.grad = None
            torch.manual_seed(0)  # GAIL's gradient penalty draws its mixing weights
            with _using(module):
                loss = case.run()
            results.append([loss.detach()] + [p.grad.clone() for p in case.parameters])
        for a, b in zip(*results, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * b.abs().max().item(), msg=name)


def lstm_case(T: int, lead: tuple[int, ...], H: int) -> Case:
    g = torch.Generator().manual_seed(0)
    xw = torch.randn(T, *lead, 4 * H, generator=g).requires_grad_()
    h0, c0 = torch.zeros(*lead, H), torch.zeros(*lead, H)
    keep = (torch.rand(T, *lead, 1, generator=g) > 0.05).float()
    weight = (0.1 * torch.randn(*lead[:-1], 4 * H, H, generator=g)).requires_grad_()
    start = (0.1 * torch.randn(*lead[:-1], H, generator=g)).requires_grad_()
    return _loss_case(lambda: masked_lstm(xw, h0, c0, keep, weight, start=start).sum(), [xw, weight, start])


def gru_case(T: int, B: int, H: int) -> Case:
    g = torch.Generator().manual_seed(0)
    gi = torch.randn(T, B, 3 * H, generator=g).requires_grad_()
    h0, keep = torch.zeros(B, H), (torch.rand(T, B, 1, generator=g) > 0.05).float()
    weight = (0.1 * torch.randn(3 * H, H, generator=g)).requires_grad_()
    bias = torch.zeros(3 * H, requires_grad=True)
    return _loss_case(lambda: masked_gru(gi, h0, keep, weight, bias).sum(), [gi, weight, bias])


def ppo_update_parts(task: str, method: str = "advisor"):
    """(model, update, config) for one rollout of ``task`` under the released settings:
    ``update(model, optimizer)`` runs one PPO update (4 epochs x 2 minibatches) on it."""
    from coopnav_advisor.grid import make_batched
    from coopnav_advisor.ppo import TrainConfig
    from coopnav_advisor.ppo.ppo import build_run_model
    from coopnav_advisor.ppo.rollout import RolloutCollector, gae
    from coopnav_advisor.ppo.routines import plan
    from coopnav_advisor.ppo.update import UpdateSettings, ppo_update

    c = TrainConfig(task=task, method=method).resolved()
    torch.manual_seed(0)
    model = build_run_model(c)
    env = make_batched(task, c.num_envs, seed=0, **c.env_kwargs())
    rollout = RolloutCollector(env, model, np.random.default_rng(0)).collect(c.rollout_steps, [0.0] * c.rollout_steps)
    advantages = gae(rollout.rewards, rollout.values, rollout.dones, rollout.next_value, c.gamma, c.gae_lambda)
    stage = plan(method, c.total_steps)[-1].at(0)
    settings = UpdateSettings(c.epochs, c.num_minibatches, c.clip, c.ent_coef, c.vf_coef, c.max_grad_norm, c.alpha,
                              None, c.clip_value_loss, c.norm_adv, c.adv_norm_scope)
    return model, (lambda m, optimizer: ppo_update(m, optimizer, rollout, advantages, stage, settings)), c


def ppo_update_case(task: str, method: str = "advisor") -> Case:
    model, update, c = ppo_update_parts(task, method)
    optimizer = torch.optim.Adam(model.parameters(), lr=c.lr)
    return Case(lambda: update(model, optimizer), None)


def gail_discriminator_case() -> Case:
    from coopnav_advisor.grid import make_batched
    from coopnav_advisor.ppo.gail import Discriminator, discriminator_loss

    probe = make_batched("poisoned_doors", 1)
    disc = Discriminator("poisoned_doors", probe.observation_size, probe.num_actions)
    T, B = 100, 10
    obs = torch.randint(0, probe.observation_size, (T, B))
    actions = torch.randint(0, probe.num_actions, (T, B))
    starts = torch.rand(T, B) < 0.5

    class Batch:  # an expert batch of the same shape
        pass

    expert = Batch()
    expert.obs, expert.actions, expert.starts = obs.flip(1), actions.flip(1), starts.flip(1)
    return _loss_case(lambda: discriminator_loss(disc, expert, obs, actions, starts)[0], list(disc.parameters()))


def crossing_rows_sum_case(task: str) -> Case:
    """The input layer's sum of table rows (``sum_selected_rows``), forward and backward, on the
    rows and per-(cell, content) table a crossing minibatch's views select."""
    from crossing_update_speed import minibatch_views

    from coopnav_advisor.ppo import minigrid_model

    model, obs, _, _ = minibatch_views(task)
    seen = {}

    def record(rows, table):
        seen["rows"], seen["table"] = rows, table.detach().clone().requires_grad_()
        return table.new_zeros(rows.shape[0], table.shape[1])

    with mock.patch.object(minigrid_model, "sum_selected_rows", record):
        minigrid_model.cell_gate_inputs(obs.flatten(0, 1), model.embed, model.offsets, model.lstm.weight_ih_l0, None)
    rows, table = seen["rows"], seen["table"]
    at_dominant = (rows == rows.mode(dim=0).values).float().mean().item()
    print(f"{task}: {at_dominant:.0%} of a minibatch's cells select their cell's most frequent row")
    weights = torch.randn(rows.shape[0], table.shape[1], generator=torch.Generator().manual_seed(0))
    return _loss_case(lambda: (minigrid_model.sum_selected_rows(rows, table) * weights).sum(), [table])


def crossing_discriminator_case(task: str) -> Case:
    """GAIL's discriminator over an expert and an agent minibatch of a crossing's views, side by side."""
    from crossing_update_speed import minibatch_views

    from coopnav_advisor.ppo import gail

    model, obs, starts, actions = minibatch_views(task)
    disc = gail.Discriminator(task, 0, model.num_actions)
    both = [torch.cat([x, x.flip(1)], dim=1) for x in (obs, actions, starts)]  # expert and agent
    return _loss_case(lambda: disc(*both).sum(), list(disc.parameters()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--against", metavar="COMMIT", help="time against this commit's compiled loops")
    args = parser.parse_args()
    if args.against and args.threads != 1:
        parser.error("--against times CPU time and needs --threads 1")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    kernels.build()
    cases = [
        ("LSTM fwd+bwd, 100 steps x 10 rows x 128", lstm_case(100, (10,), 128), args.repeats),
        ("LSTM population, 10 draws x 10 rows x 128", lstm_case(100, (10, 10), 128), args.repeats),
        ("GRU fwd+bwd, 100 steps x 20 rows x 256", gru_case(100, 20, 256), args.repeats),
        ("PPO update, PoisonedDoors advisor", ppo_update_case("poisoned_doors"), max(3, args.repeats // 4)),
        ("PPO update, LC Once Switch advisor", ppo_update_case("lc_once_switch"), max(3, args.repeats // 4)),
        ("GAIL discriminator loss fwd+bwd, PoisonedDoors", gail_discriminator_case(), args.repeats),
        ("input rows sum fwd+bwd, LC Once Switch minibatch", crossing_rows_sum_case("lc_once_switch"),
         args.repeats),
        ("GAIL discriminator fwd+bwd, LC Once Switch", crossing_discriminator_case("lc_once_switch"),
         max(3, args.repeats // 4)),
    ]
    if args.against:
        then = extension_at(args.against)
        check_same_results(then, cases)
        print(f"torch {torch.__version__}, 1 thread; median CPU ms, this checkout's compiled loops and "
              f"{args.against}'s interleaved (every case but the PPO updates checked first: the same "
              "results to float rounding)")
        print(f"{'case':50s} {'now':>9s} {args.against:>9s} {'speed-up':>9s}")
        for name, case, repeats in cases:
            now, then_ms = _median_cpu_ms_against(case.run, then, repeats)
            print(f"{name:50s} {now:9.2f} {then_ms:9.2f} {then_ms / now:8.2f}x", flush=True)
        return
    print(f"torch {torch.__version__}, {args.threads} thread(s); median ms, compiled and Python loops interleaved")
    print(f"{'case':50s} {'compiled':>9s} {'python':>9s} {'speed-up':>9s}")
    for name, case, repeats in cases:
        compiled, python = _median_ms(case.run, repeats)
        print(f"{name:50s} {compiled:9.2f} {python:9.2f} {python / compiled:8.2f}x")


if __name__ == "__main__":
    main()
