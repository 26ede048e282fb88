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
one population of K draws in this process) and the time its matrix products alone need.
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


def write_spec(path: Path, task: str, routine: str, k: int, steps: int) -> Path:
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
    """))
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="poisoned_doors")
    parser.add_argument("--routine", default="advisor")
    parser.add_argument("--k", type=int, nargs="+", default=[10])
    parser.add_argument("--steps", type=int, default=60000, help="budget per draw (env steps)")
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    print(f"{args.task} / {args.routine}, {args.steps} steps per draw, {args.cores} cores")
    print(f"{'K':>4} {'way':<16} {'wall s':>8} {'draws/h':>9} {'vs pool':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for k in args.k:
            spec = write_spec(Path(tmp) / f"k{k}.toml", args.task, args.routine, k, args.steps)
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
