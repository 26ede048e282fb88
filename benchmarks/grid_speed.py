"""Speed of the grid tasks: batched numpy core vs the Gymnasium view, and end-to-end training.

    python benchmarks/grid_speed.py [--train-steps 20000]

Prints environment steps per second for random actions (batched core with 20 envs, and the
one-episode Gymnasium view as the anchor), and the training throughput of ``advisor`` on each task
(one torch thread). Numbers depend on the machine's load; run it on an idle machine to compare.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from coopnav_advisor.grid import make_batched
from coopnav_advisor.grid.lighthouse import LighthouseEnv
from coopnav_advisor.grid.poisoned_doors import PoisonedDoorsEnv


def batched_speed(task: str, num_envs: int = 20, steps: int = 5000) -> float:
    env = make_batched(task, num_envs, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    actions = rng.integers(0, env.num_actions, (steps, num_envs))
    start = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        env.reset_done(term | trunc)
        env.expert_actions()
    return steps * num_envs / (time.perf_counter() - start)


def gym_speed(env, steps: int = 20000) -> float:
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for a in rng.integers(0, env.action_space.n, steps):
        _, _, term, trunc, _ = env.step(int(a))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--train-steps", type=int, default=20000)
    args = parser.parse_args()
    from coopnav_advisor.ppo import TrainConfig, train

    print(f"{'task':16s} {'gym view (1 env)':>18s} {'batched core (20 envs)':>24s} {'advisor training':>18s}")
    for task, view in (("poisoned_doors", PoisonedDoorsEnv()), ("lighthouse", LighthouseEnv())):
        with tempfile.TemporaryDirectory() as tmp:
            summary = train(TrainConfig(task=task, method="advisor", total_steps=args.train_steps, out_dir=tmp,
                                        eval_every=0, eval_episodes=20, progress=False))
        print(f"{task:16s} {gym_speed(view):15.0f} /s {batched_speed(task):21.0f} /s "
              f"{summary['steps_per_second']:15.0f} /s")


if __name__ == "__main__":
    main()
