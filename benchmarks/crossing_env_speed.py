"""``BatchedCrossing`` of this checkout against the same class at an earlier commit, in one process.

    python benchmarks/crossing_env_speed.py [--against 75c4eeb] [--steps 300] [--repeats 5]

Loads ``coopnav_advisor/grid/crossing.py`` as it was at ``--against`` (``git show``; the default
is the last commit that stepped every env through MiniGrid's own ``step``) beside the current
module, then per task and batch size:

1. steps both with the same actions for 3000 steps (60% the expert's, the rest random) and
   checks that observations, rewards, episode ends, the expert's actions (the corrupt expert's
   random draws included) and the new episodes are identical;
2. times a batched step (with ``reset_done``) of each, alternating, with random actions, the
   switch included (early in training: long episodes, or many lava deaths) and following the
   expert (late in training: short episodes, a new layout every few dozen steps; the expert never
   uses the switch, so the switch tasks stay dark); prints the median microseconds.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from coopnav_advisor.grid import crossing

ROOT = Path(__file__).resolve().parents[1]


def module_at(commit: str, path: str = "coopnav_advisor/grid/crossing.py"):
    """The module at ``path`` of this checkout as it was at ``commit``, loaded beside the current one."""
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{path}"],
                            check=True, capture_output=True, text=True).stdout
    name = Path(path).stem + "_then"
    file = Path(tempfile.mkdtemp()) / f"{name}.py"
    file.write_text(source)
    spec = importlib.util.spec_from_file_location(name, file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_identical(then, task: str, n: int = 20, steps: int = 3000) -> int:
    """Episode ends seen while both versions behaved identically (raises AssertionError otherwise)."""
    a, b = then.BatchedCrossing.from_task(task, n, seed=3), crossing.BatchedCrossing.from_task(task, n, seed=3)
    assert (a.reset() == b.reset()).all()
    rng, ends = np.random.default_rng(0), 0
    for t in range(steps):
        expert = a.expert_actions()
        assert (expert == b.expert_actions()).all(), (task, t, "expert")
        actions = np.where(rng.random(n) < 0.6, expert, rng.integers(0, a.num_actions, n))
        out_a, out_b = a.step(actions), b.step(actions)
        for x, y in zip(out_a[:4], out_b[:4]):
            assert x.dtype == y.dtype and (x == y).all(), (task, t, "step")
        done = out_a[2] | out_a[3]
        ends += int(done.sum())
        assert (a.reset_done(done) == b.reset_done(done)).all(), (task, t, "reset_done")
    return ends


def step_us(module, task: str, n: int, steps: int, follow: bool) -> float:
    env = module.BatchedCrossing.from_task(task, n, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(steps):
        actions = env.expert_actions() if follow else rng.integers(0, env.num_actions, n)  # the switch too
        _, _, term, trunc, _ = env.step(actions)
        env.reset_done(term | trunc)
    return (time.perf_counter() - start) / steps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", default="75c4eeb")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    then = module_at(args.against)
    print(f"| task, envs, actions | {args.against} (us per step) | now | speed-up |")
    print("|---|---|---|---|")
    for task in ("wc_corrupt", "lc_once_switch", "lc_corrupt"):
        ends = check_identical(then, task)
        for n, follow in ((20, False), (20, True), (200, False)):
            pairs = [(step_us(then, task, n, args.steps, follow), step_us(crossing, task, n, args.steps, follow))
                     for _ in range(args.repeats)]
            old, new = (statistics.median(p[k] for p in pairs) for k in (0, 1))
            print(f"| {task}, {n}, {'the expert' if follow else 'random'} | {old:.0f} | {new:.0f} | {old / new:.2f}x |")
        print(f"|   {task}: identical over 3000 steps of 20 envs ({ends} episode ends) | | | |")


if __name__ == "__main__":
    main()
