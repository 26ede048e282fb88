"""CoopNav environment speed, side by side with mpe2's simple_spread, in one process.

Random actions (drawn up front, the same way for every row, so the rows time the environments
and not the random generator); episodes of 25 steps, reset included in the timing. Prints
environment-steps per second, median over ``--repeats`` runs, for:

- mpe2 ``simple_spread_v4.parallel_env(continuous_actions=True)`` (the anchor; v3 with an older
  mpe2),
- ``coopnav_v0.parallel_env(visibility=1.6)`` (the PettingZoo view),
- ``BatchedCoopNav(num_envs=B, visibility=1.6)`` for B = 1, 64, 1024, where one batch step
  is B environment-steps.

    python benchmarks/env_throughput.py [--repeats 5] [--seconds 0.5]

The table is Markdown, ready for the README. Targets (issue 2): the PettingZoo view at least 5x
mpe2; the batched core at B=1024 at least 1,000,000 environment-steps per second.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from typing import Callable

import numpy as np

N = 3
VISIBILITY = 1.6
POOL = 4096  # pre-drawn random actions, cycled through


def parallel_rate(make_env: Callable, seconds: float) -> float:
    """Environment-steps per second of a PettingZoo parallel env, stepped for ``seconds``."""
    env = make_env()
    env.reset(seed=0)
    agents = env.possible_agents
    pool = np.random.default_rng(0).uniform(0, 1, (POOL, len(agents), 5)).astype(np.float32)
    steps = 0
    start = time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for _ in range(25):
            if not env.agents:
                env.reset()
            row = pool[steps % POOL]
            env.step({agent: row[i] for i, agent in enumerate(agents)})
            steps += 1
    return steps / elapsed


def batched_rate(num_envs: int, seconds: float) -> float:
    """Environment-steps per second of ``BatchedCoopNav(num_envs)``: num_envs * batch steps/s."""
    from coopnav_advisor.envs import BatchedCoopNav

    env = BatchedCoopNav(num_envs=num_envs, N=N, visibility=VISIBILITY, seed=0)
    env.reset()
    pool_size = max(1, min(64, POOL // num_envs))
    pool = np.random.default_rng(0).uniform(0, 1, (pool_size, num_envs, N, 5))
    batch_steps = 0
    start = time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        _, _, _, done, _ = env.step(pool[batch_steps % pool_size])
        batch_steps += 1
        if done[0]:
            env.reset()
    return num_envs * batch_steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per row; the median is printed")
    parser.add_argument("--seconds", type=float, default=0.5, help="approximate length of one run")
    args = parser.parse_args()

    from _mpe2_anchor import simple_spread

    from coopnav_advisor.envs import coopnav_v0

    spread_name, spread = simple_spread()
    seconds = args.seconds
    rows: list[tuple[str, Callable[[], float]]] = [
        (f"mpe2 {spread_name}.parallel_env", lambda: parallel_rate(
            lambda: spread.parallel_env(N=N, continuous_actions=True), seconds)),
        ("coopnav_v0.parallel_env", lambda: parallel_rate(
            lambda: coopnav_v0.parallel_env(N=N, visibility=VISIBILITY), seconds)),
    ]
    for num_envs in (1, 64, 1024):
        rows.append((f"BatchedCoopNav B={num_envs}", lambda b=num_envs: batched_rate(b, seconds)))
    # Interleave the repeats (row 1, row 2, ..., row 1, ...) so that a change in machine load
    # affects every row alike.
    results: dict[str, list[float]] = {name: [] for name, _ in rows}
    load_before = os.getloadavg()[0]
    for _ in range(args.repeats):
        for name, run in rows:
            results[name].append(run())
    load_after = os.getloadavg()[0]

    anchor = statistics.median(results[rows[0][0]])
    print(f"CoopNav env throughput, N={N}, visibility={VISIBILITY} (mpe2: full), random actions; "
          f"median of {args.repeats} runs of ~{args.seconds:g} s")
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {load_before:.2f} -> {load_after:.2f}; python {platform.python_version()}, "
          f"numpy {np.__version__}")
    print()
    print("| environment | env-steps per second | vs mpe2 |")
    print("|---|---:|---:|")
    for name, _ in rows:
        rate = statistics.median(results[name])
        print(f"| {name} | {rate:,.0f} | {rate / anchor:,.1f}x |")


if __name__ == "__main__":
    main()
