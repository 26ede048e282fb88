"""Per-trial overhead of the sweep executors against the same trials in a plain loop, in one run.

    python benchmarks/sweep_overhead.py [--trials 6] [--steps 4000]

The anchor is a plain loop in this process: ``coopnav_advisor.ppo.train`` on each trial's
config, one after another, one torch thread. Then the same trials (fresh output directories)
through ``run_sweep`` with: the local pool with one job (worker start-up, pickling, locks,
records, trials.csv), the local pool with two jobs, and a local Ray instance with one CPU and
with two. Overhead per trial = (executor wall time - loop wall time) / trials, for the
one-job runs; the two-job runs show the speed-up on a 2-core machine. Each sweep's time includes
starting its pool or Ray instance. Numbers depend on the machine's load: run it on an idle machine.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import textwrap
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # a local Ray instance stays on 127.0.0.1


def write_spec(path: Path, trials: int, steps: int) -> Path:
    path.write_text(textwrap.dedent(f"""
        name = "overhead"
        task = "poisoned_doors"
        routines = ["bc", "advisor"]
        draws = {max(1, trials // 2)}
        [fixed]
        total_steps = {steps}
        eval_every = {steps // 2}
        eval_episodes = 20
    """))
    return path


def plain_loop(spec_path: Path, root: Path) -> float:
    from coopnav_advisor.experiments.spec import load_spec
    from coopnav_advisor.experiments.tasks import GRID
    from coopnav_advisor.ppo import train

    trials = load_spec(spec_path).trials()
    start = time.perf_counter()
    for trial in trials:
        train(GRID.make_config(trial.task, trial.routine, dict(trial.params), root / trial.dir_name, 1))
    return time.perf_counter() - start


def through_sweep(spec_path: Path, out: Path, executor) -> float:
    from coopnav_advisor.experiments.sweep import run_sweep

    start = time.perf_counter()
    result = run_sweep(spec_path, out, executor, threads=1, echo=lambda s: None)
    wall = time.perf_counter() - start
    assert result.complete, result.failed
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=6, help="trials (half bc, half advisor)")
    parser.add_argument("--steps", type=int, default=4000, help="PoisonedDoors steps per trial")
    parser.add_argument("--no-ray", action="store_true", help="skip the Ray executor")
    args = parser.parse_args()
    from coopnav_advisor.experiments.executors import LocalExecutor, RayExecutor

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spec = write_spec(tmp / "spec.toml", args.trials, args.steps)
        n = 2 * max(1, args.trials // 2)
        plain_loop(spec, tmp / "warm-up")  # imports and first-call costs out of the anchor's time
        loop = plain_loop(spec, tmp / "loop")
        rows = [("plain loop (anchor)", loop, 1)]
        rows.append(("local pool, 1 job", through_sweep(spec, tmp / "pool1", LocalExecutor(1)), 1))
        rows.append(("local pool, 2 jobs", through_sweep(spec, tmp / "pool2", LocalExecutor(2)), 2))
        if not args.no_ray:
            rows.append(("Ray local, 1 CPU", through_sweep(spec, tmp / "ray1", RayExecutor(num_cpus=1)), 1))
            rows.append(("Ray local, 2 CPUs", through_sweep(spec, tmp / "ray2", RayExecutor(num_cpus=2)), 2))
    print(f"{n} PoisonedDoors trials of {args.steps} steps; {os.cpu_count()} cores")
    print(f"{'executor':22s} {'wall (s)':>9s} {'per trial (s)':>14s} {'overhead per trial (s)':>23s} {'vs loop':>8s}")
    for name, wall, jobs in rows:
        overhead = f"{(wall - loop) / n:23.2f}" if jobs == 1 and name != rows[0][0] else " " * 23
        print(f"{name:22s} {wall:9.1f} {wall / n:14.2f} {overhead} {wall / loop:7.2f}x")


if __name__ == "__main__":
    main()
