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
``recurrence_kernels.cpp`` as it was at that commit (built beside this checkout's, once per
machine): both sides run the same Python, only the C++ differs. It first checks that the two
builds give the same outputs and gradients to float rounding, and times with this process's CPU
clock (one thread), which other jobs on the machine move less than the wall clock.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
import time
from pathlib import Path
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
    from torch.utils import cpp_extension

    from coopnav_advisor.kernels import EXTENSIONS

    ext = EXTENSIONS["recurrence"]
    root = Path(__file__).resolve().parents[1]
    source = subprocess.run(["git", "-C", str(root), "show", f"{commit}:{ext.source.relative_to(root)}"],
                            check=True, capture_output=True, text=True).stdout
    sha = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", commit],
                         check=True, capture_output=True, text=True).stdout.strip()
    file = Path(tempfile.mkdtemp()) / "recurrence_kernels.cpp"
    file.write_text(source)
    return cpp_extension.load(name=f"coopnav_recurrence_at_{sha}", sources=[str(file)], extra_cflags=list(ext.flags))


def _median_cpu_ms_against(fn, then, repeats: int) -> tuple[float, float]:
    """Median CPU ms of ``fn`` with this checkout's compiled loops and with ``then``'s, alternating."""
    now = kernels.build()
    times: dict[str, list[float]] = {"now": [], "then": []}
    for repeat in range(-2, repeats):  # two rounds of first-call costs, untimed
        for side, module in (("now", now), ("then", then)):
            with mock.patch.object(kernels, "compiled", lambda module=module: module):
                start = time.process_time()
                fn()
                if repeat >= 0:
                    times[side].append(time.process_time() - start)
    return statistics.median(times["now"]) * 1e3, statistics.median(times["then"]) * 1e3


def check_same_results(then) -> None:
    """The LSTM and GRU of both builds agree to float rounding (AssertionError otherwise)."""
    for make, shape in ((_lstm_inputs, (100, (10,), 128)), (_gru_inputs, (100, 20, 256))):
        results = []
        for module in (kernels.build(), then):
            inputs, run = make(*shape)
            with mock.patch.object(kernels, "compiled", lambda module=module: module):
                out = run()
                out.mul(torch.linspace(-1, 1, out.numel()).view_as(out)).sum().backward()
            results.append([out.detach()] + [x.grad for x in inputs if x.grad is not None])
        for a, b in zip(*results):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * b.abs().max().item())


def _lstm_inputs(T: int, lead: tuple[int, ...], H: int):
    g = torch.Generator().manual_seed(0)
    xw = torch.randn(T, *lead, 4 * H, generator=g).requires_grad_()
    h0, c0 = torch.zeros(*lead, H), torch.zeros(*lead, H)
    keep = (torch.rand(T, *lead, 1, generator=g) > 0.05).float()
    weight = (0.1 * torch.randn(*lead[:-1], 4 * H, H, generator=g)).requires_grad_()
    start = (0.1 * torch.randn(*lead[:-1], H, generator=g)).requires_grad_()
    return (xw, weight, start), lambda: masked_lstm(xw, h0, c0, keep, weight, start=start)


def _gru_inputs(T: int, B: int, H: int):
    g = torch.Generator().manual_seed(0)
    gi = torch.randn(T, B, 3 * H, generator=g).requires_grad_()
    h0, keep = torch.zeros(B, H), (torch.rand(T, B, 1, generator=g) > 0.05).float()
    weight = (0.1 * torch.randn(3 * H, H, generator=g)).requires_grad_()
    bias = torch.zeros(3 * H, requires_grad=True)
    return (gi, weight, bias), lambda: masked_gru(gi, h0, keep, weight, bias)


def lstm_case(T: int, lead: tuple[int, ...], H: int):
    run = _lstm_inputs(T, lead, H)[1]
    return lambda: run().sum().backward()


def gru_case(T: int, B: int, H: int):
    run = _gru_inputs(T, B, H)[1]
    return lambda: run().sum().backward()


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


def ppo_update_case(task: str, method: str = "advisor"):
    model, update, c = ppo_update_parts(task, method)
    optimizer = torch.optim.Adam(model.parameters(), lr=c.lr)
    return lambda: update(model, optimizer)


def gail_discriminator_case():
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
    return lambda: discriminator_loss(disc, expert, obs, actions, starts)[0].backward()


def crossing_rows_sum_case(task: str):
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
    return lambda: minigrid_model.sum_selected_rows(rows, table).sum().backward()


def crossing_discriminator_case(task: str):
    """GAIL's discriminator over an expert and an agent minibatch of a crossing's views, side by side."""
    from crossing_update_speed import discriminator_pass, minibatch_views

    model, obs, starts, actions = minibatch_views(task)
    return discriminator_pass(task, model, obs, starts, actions)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--against", metavar="COMMIT", help="time against this commit's compiled loops")
    args = parser.parse_args()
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
        if args.threads != 1:
            parser.error("--against times CPU time and needs --threads 1")
        then = extension_at(args.against)
        check_same_results(then)
        print(f"torch {torch.__version__}, 1 thread; median CPU ms, this checkout's compiled loops and "
              f"{args.against}'s interleaved (the same results to float rounding)")
        print(f"{'case':50s} {'now':>9s} {args.against:>9s} {'speed-up':>9s}")
        for name, fn, repeats in cases:
            now, then_ms = _median_cpu_ms_against(fn, then, repeats)
            print(f"{name:50s} {now:9.2f} {then_ms:9.2f} {then_ms / now:8.2f}x", flush=True)
        return
    print(f"torch {torch.__version__}, {args.threads} thread(s); median ms, compiled and Python loops interleaved")
    print(f"{'case':50s} {'compiled':>9s} {'python':>9s} {'speed-up':>9s}")
    for name, fn, repeats in cases:
        compiled, python = _median_ms(fn, repeats)
        print(f"{name:50s} {compiled:9.2f} {python:9.2f} {python / compiled:8.2f}x")


if __name__ == "__main__":
    main()
