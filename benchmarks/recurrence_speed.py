"""The compiled recurrence loops (``ppo.kernels``) against the Python loops, in one process.

    python benchmarks/recurrence_speed.py [--threads 1] [--repeats 20]

Times forward + backward of ``masked_lstm`` and ``masked_gru`` at the shapes training uses (a PPO
minibatch of 10 envs x 100 steps with the 128-unit LSTM; a population of 10 such LSTMs; GAIL's
discriminator GRU, 256 units on 20 sequences), then one whole PPO update (4 epochs x 2
minibatches) on PoisonedDoors and LC Once Switch and one GAIL discriminator update on
PoisonedDoors, each way, alternating, and prints milliseconds and the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time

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


def lstm_case(T: int, lead: tuple[int, ...], H: int):
    xw = torch.randn(T, *lead, 4 * H, requires_grad=True)
    h0, c0 = torch.zeros(*lead, H), torch.zeros(*lead, H)
    keep = (torch.rand(T, *lead, 1) > 0.05).float()
    weight = (0.1 * torch.randn(*lead[:-1], 4 * H, H)).requires_grad_()
    start = (0.1 * torch.randn(*lead[:-1], H)).requires_grad_()
    return lambda: masked_lstm(xw, h0, c0, keep, weight, start=start).sum().backward()


def gru_case(T: int, B: int, H: int):
    gi = torch.randn(T, B, 3 * H, requires_grad=True)
    h0, keep = torch.zeros(B, H), (torch.rand(T, B, 1) > 0.05).float()
    weight, bias = (0.1 * torch.randn(3 * H, H)).requires_grad_(), torch.zeros(3 * H, requires_grad=True)
    return lambda: masked_gru(gi, h0, keep, weight, bias).sum().backward()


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=20)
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
    ]
    print(f"torch {torch.__version__}, {args.threads} thread(s); median ms, compiled and Python loops interleaved")
    print(f"{'case':50s} {'compiled':>9s} {'python':>9s} {'speed-up':>9s}")
    for name, fn, repeats in cases:
        compiled, python = _median_ms(fn, repeats)
        print(f"{name:50s} {compiled:9.2f} {python:9.2f} {python / compiled:8.2f}x")


if __name__ == "__main__":
    main()
