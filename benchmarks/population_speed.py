"""Draws per hour: K hyperparameter draws trained as populations vs one trial per job, at equal cores.

    python benchmarks/population_speed.py --task poisoned_doors --k 10 50 --steps 60000
    python benchmarks/population_speed.py --task lc_once_switch --k 10 --steps 100000

For each K, one sweep spec of K random draws (the paper's search space) of one routine runs three
ways in this process, one after another, on the same cores (``--cores``, default 2):

- ``pool``: the local pool, one single-threaded trial per job (``advisor-sweep run`` today);
- ``population x1``: one population of all K draws in one job with ``--cores`` threads;
- ``population xJ``: ``--cores`` jobs, each a population of K / cores draws on one thread.

It prints the wall time and draws per hour of each, and their ratio to the pool's. The budget
per draw is ``--steps`` (evaluations on the task's 1000 validation episodes at a quarter, half,
three quarters and the end, as in a full run), so the numbers are those of shortened runs; the
ratio is what carries over. ``--profile`` also prints where a population's time goes (cProfile,
one population of K draws in this process).

``--parts`` instead times the two halves of an iteration in this process on one thread, single
run against population on the same fixed rollouts: one PPO update (4 epochs x 2 minibatches) and
one rollout of 100 steps, per draw, beside the time the update's LSTM matrix products alone take
(the floor no batching removes: each draw has its own weights).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
import textwrap
import time
from pathlib import Path

import torch

from coopnav_advisor.experiments.executors import LocalExecutor
from coopnav_advisor.experiments.sweep import run_sweep


def write_spec(path: Path, task: str, routine: str, k: int, steps: int, eval_episodes: int | None) -> Path:
    path.write_text(textwrap.dedent(f"""
        name = "population-speed"
        task = "{task}"
        routines = ["{routine}"]
        draws = {k}
        seed = 0
        sampler = "released"
        [fixed]
        total_steps = {steps}
        eval_every = {steps // 4}
    """) + (f"eval_episodes = {eval_episodes}\n" if eval_episodes else ""))
    return path


def timed_sweep(spec: Path, out: Path, jobs: int, threads: int, population: int) -> float:
    start = time.perf_counter()
    result = run_sweep(spec, out, LocalExecutor(jobs), threads=threads, population=population, echo=lambda _: None)
    if not result.complete:
        raise RuntimeError(f"the sweep in {out} did not finish: {result.failed}")
    return time.perf_counter() - start


def matmul_seconds(rows: int, hidden: int = 128, repeats: int = 2000) -> float:
    """Seconds of one (rows x H) @ (H x 4H) product on one thread: the LSTM's per-step product."""
    h, w = torch.randn(rows, hidden), torch.randn(hidden, 4 * hidden)
    for _ in range(50):
        h @ w
    start = time.perf_counter()
    for _ in range(repeats):
        h @ w
    return (time.perf_counter() - start) / repeats


def profile_population(task: str, routine: str, k: int, steps: int, top: int = 14) -> str:
    from coopnav_advisor.ppo import TrainConfig
    from coopnav_advisor.ppo.population import train_population

    with tempfile.TemporaryDirectory() as d:
        cfgs = [TrainConfig(task=task, method=routine, seed=i, lr=1e-3 * (1 + i % 5), total_steps=steps,
                            eval_every=steps // 4, out_dir=d, name=f"d{i}", progress=False) for i in range(k)]
        profiler = cProfile.Profile()
        profiler.enable()
        train_population(cfgs)
        profiler.disable()
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(top)
    return text.getvalue()


def _per_call(fn, repeats: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def time_parts(task: str, routine: str, k: int, repeats: int = 3) -> None:
    """Single-run vs population update and rollout on fixed rollouts, per draw (see the docstring)."""
    import numpy as np

    from coopnav_advisor.grid import make_batched
    from coopnav_advisor.ppo import TrainConfig
    from coopnav_advisor.ppo.population import _Collector, _Draws, population_update
    from coopnav_advisor.ppo.ppo import build_run_model
    from coopnav_advisor.ppo.rollout import Rollout, RolloutCollector, gae
    from coopnav_advisor.ppo.routines import plan
    from coopnav_advisor.ppo.stacked import StackedAdam, StackedModel
    from coopnav_advisor.ppo.update import UpdateSettings, ppo_update

    torch.set_num_threads(1)
    cfgs = [TrainConfig(task=task, method=routine, seed=s).resolved() for s in range(k)]
    models, parts = [], []
    for c in cfgs:
        torch.manual_seed(c.seed)
        models.append(build_run_model(c))
        env = make_batched(task, c.num_envs, seed=c.seed, **c.env_kwargs())
        parts.append(RolloutCollector(env, models[-1], np.random.default_rng(c.seed)).collect(c.rollout_steps,
                                                                                             [0.0] * c.rollout_steps))
    fields = ["obs", "starts", "actions", "teacher", "log_probs", "values", "rewards", "dones"]
    rollout = Rollout(**{f: torch.stack([getattr(r, f) for r in parts], 1) for f in fields},
                      state0=torch.stack([r.state0 for r in parts]), next_value=torch.stack([r.next_value for r in parts]))
    advantages = gae(rollout.rewards, rollout.values, rollout.dones, rollout.next_value, 0.99, 1.0)
    stage = plan(routine, 1_000_000)[-1].at(0)
    c = cfgs[0]
    single_opt = torch.optim.Adam(models[0].parameters(), lr=c.lr)
    settings = UpdateSettings(c.epochs, c.num_minibatches, c.clip, c.ent_coef, c.vf_coef, c.max_grad_norm, c.alpha,
                              None, True, True, "rollout")
    single_update = _per_call(lambda: ppo_update(models[0], single_opt, parts[0], advantages[:, 0], stage, settings),
                              repeats)
    stacked = StackedModel(models)
    optimizer = StackedAdam(stacked.named_stacked(), torch.full((k,), c.lr))
    generators = [torch.Generator().manual_seed(i) for i in range(k)]
    pop_update = _per_call(lambda: population_update(
        stacked, optimizer, rollout, advantages, [stage] * k, generators, epochs=c.epochs,
        num_minibatches=c.num_minibatches, clip=torch.full((k,), c.clip), alpha=torch.full((k,), c.alpha), cfg=c),
        repeats) / k
    T = c.rollout_steps
    collector = RolloutCollector(make_batched(task, c.num_envs, seed=0, **c.env_kwargs()), models[0],
                                 np.random.default_rng(0))
    single_rollout = _per_call(lambda: collector.collect(T, [0.0] * T), repeats)
    draws = _Draws(cfgs, generators, [np.random.default_rng(i) for i in range(k)], list(range(k)))
    pop_collector = _Collector(draws, stacked)
    pop_rollout = _per_call(lambda: pop_collector.collect(T, np.zeros((T, k))), repeats) / k
    # the update's LSTM products: forward and backward per step, each minibatch (rows = envs / minibatches)
    rows = c.num_envs // c.num_minibatches
    products = c.epochs * c.num_minibatches * T * 2
    floor = products * matmul_seconds(rows) + c.epochs * c.num_minibatches * matmul_seconds(T * rows, repeats=50)
    print(f"{task} / {routine}, K = {k}, one thread, ms per draw:")
    print(f"  update   single {single_update * 1e3:7.1f}   population {pop_update * 1e3:7.1f}   "
          f"ratio {single_update / pop_update:.2f}x   LSTM products alone {floor * 1e3:.1f}")
    print(f"  rollout  single {single_rollout * 1e3:7.1f}   population {pop_rollout * 1e3:7.1f}   "
          f"ratio {single_rollout / pop_rollout:.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="poisoned_doors")
    parser.add_argument("--routine", default="advisor")
    parser.add_argument("--k", type=int, nargs="+", default=[10])
    parser.add_argument("--steps", type=int, default=60000, help="budget per draw (env steps)")
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--eval-episodes", type=int, default=None,
                        help="validation episodes per evaluation (default: the task's 1000; fewer keeps a shortened "
                             "run's four evaluations from outweighing its training)")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--parts", action="store_true", help="time one update and one rollout, single vs population")
    args = parser.parse_args()
    if args.parts:
        for k in args.k:
            time_parts(args.task, args.routine, k)
        return
    print(f"{args.task} / {args.routine}, {args.steps} steps per draw, {args.cores} cores, "
          f"{args.eval_episodes or 'the task default of'} validation episodes per evaluation")
    print(f"{'K':>4} {'way':<16} {'wall s':>8} {'draws/h':>9} {'vs pool':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for k in args.k:
            spec = write_spec(Path(tmp) / f"k{k}.toml", args.task, args.routine, k, args.steps, args.eval_episodes)
            ways = [("pool", args.cores, 1, 1), ("population x1", 1, args.cores, k),
                    (f"population x{args.cores}", args.cores, 1, -(-k // args.cores))]
            pool_wall = None
            for label, jobs, threads, population in ways:
                wall = timed_sweep(spec, Path(tmp) / f"k{k}-{label.replace(' ', '')}", jobs, threads, population)
                pool_wall = pool_wall or wall
                print(f"{k:>4} {label:<16} {wall:>8.1f} {k / wall * 3600:>9.0f} {pool_wall / wall:>7.2f}x", flush=True)
    if args.profile:
        torch.set_num_threads(1)
        step = matmul_seconds(10)
        print(f"\none (10 x 128) @ (128 x 512) product: {step * 1e6:.1f} us on one thread; an update of one draw runs "
              "about 2400 of them (4 epochs x 2 minibatches x 100 steps, forward and backward) plus 100 of 20 rows "
              "in its rollout and its weight gradients (8 products of 1000 rows)")
        print(profile_population(args.task, args.routine, args.k[0], args.steps))


if __name__ == "__main__":
    main()
