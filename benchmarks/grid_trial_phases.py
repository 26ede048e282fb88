"""Where a grid trial's CPU time goes: collecting rollouts, learning from them, evaluating.

Trains one run with ``coopnav_advisor.ppo.train`` and times its three phases with the process's
CPU clock (which moves less with other jobs on the machine than the wall clock):

    python benchmarks/grid_trial_phases.py --task wc_corrupt --method advisor --steps 100000

The run evaluates once, at its end, on ``--eval-episodes`` validation episodes. The rest of the
total is building the model and envs (and a demo dataset, for the routines that read one) and
writing the run directory. A compiled extension loads in the phase that first uses it; its
compiler, on a first run, is a child process, which the CPU clock of this one does not count.
"""

from __future__ import annotations

import argparse
import collections
import tempfile
import time

import coopnav_advisor.ppo.ppo as ppo
from coopnav_advisor.ppo import TrainConfig
from coopnav_advisor.ppo.rollout import RolloutCollector


def timed_phases() -> collections.Counter:
    """Wraps the three phases' functions so that each adds its CPU seconds to the returned counter."""
    seconds: collections.Counter = collections.Counter()

    def timed(name, f):
        def wrapper(*args, **kwargs):
            start = time.process_time()
            try:
                return f(*args, **kwargs)
            finally:
                seconds[name] += time.process_time() - start
        return wrapper

    RolloutCollector.collect = timed("collect", RolloutCollector.collect)
    ppo._learn = timed("learn", ppo._learn)
    ppo.evaluate = timed("evaluate", ppo.evaluate)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="wc_corrupt")
    parser.add_argument("--method", default="advisor")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--eval-episodes", type=int, default=200)
    args = parser.parse_args()
    seconds = timed_phases()
    with tempfile.TemporaryDirectory() as out:
        config = TrainConfig(task=args.task, method=args.method, total_steps=args.steps, eval_every=args.steps,
                             eval_episodes=args.eval_episodes, out_dir=out, name="phases", progress=False,
                             torch_threads=1)
        start = time.process_time()
        ppo.train(config)
        total = time.process_time() - start
    parts = ", ".join(f"{name} {seconds[name]:.1f}" for name in ("collect", "learn", "evaluate"))
    print(f"{args.method} on {args.task}, {args.steps} steps: {total:.1f} CPU s in train ({parts})")


if __name__ == "__main__":
    main()
