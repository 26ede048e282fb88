"""``advisor-sweep``: run a sweep spec, watch it, report it.

    advisor-sweep run SPEC --out DIR [--jobs N] [--threads T] [--population K] [--ray [ADDRESS]]
    advisor-sweep status DIR [--watch SECONDS]
    advisor-sweep report DIR [DIR ...] [--report-dir OUT] [--eval-sampling per_run] [--released CSV]

Every flag is a field of the dataclasses below (``coopnav_advisor.config_cli``).
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, field
from typing import Optional, Sequence

from coopnav_advisor import config_cli

__all__ = ["RunOptions", "StatusOptions", "ReportOptions", "build_parser", "main"]


@dataclass
class RunOptions:
    """Run every trial of a sweep spec that has not finished yet (rerun the same command after a crash)."""

    spec: str = field(metadata={"positional": True, "help": "the sweep's TOML spec"})
    out: str = field(metadata={"help": "the sweep's output directory (trials.csv, records, runs/)"})
    jobs: Optional[int] = None  # trials at once (default: one per core; with --ray: the local instance's CPUs / threads)
    threads: Optional[int] = None  # torch threads per trial (default: the cores divided among the jobs)
    ray: Optional[str] = field(default=None, metadata={
        "cli": {"nargs": "?", "const": "local", "metavar": "ADDRESS"},
        "help": "run the trials on Ray: alone, a local instance on 127.0.0.1; with ADDRESS (host:port or auto), "
                "join that cluster (RAY_ADDRESS works too)"})
    population: int = 1  # train up to this many draws of one grid routine side by side in one job (ppo.population)
    dry_run: bool = False  # only check the spec and say how many trials it has


@dataclass
class StatusOptions:
    """Say which trials are done, running, failed or still to do, with a progress bar and an
    estimate of the trial time still to go."""

    out: str = field(metadata={"positional": True, "help": "the sweep's output directory"})
    watch: Optional[float] = None  # refresh every this many seconds while a driver runs


@dataclass
class ReportOptions:
    """Write the sweep's reports: table.md, expected_max_vs_steps.png, expected_max_vs_budget.png and
    aggregates.md from trials.csv; for a CoopNav sweep, Fig. A.6's panels, fig_a6.png, table.md and table.csv."""

    out: list[str] = field(metadata={"positional": True, "help": "the sweep's output directory; several grid-task "
                                     "sweeps (with --report-dir) make one report over all their tasks"})
    report_dir: Optional[str] = None  # write the reports here (default: the sweep's directory)
    m: int = 10  # hyperparameter draws a user can afford: the table's and curves' expected max of m
    reps: int = 500  # bootstrap resamples for the bands
    seed: int = 0  # seed of the bootstrap
    teacher_episodes: int = 1000  # CoopNav: episodes of the teacher acting at each visibility
    eval_sampling: Optional[str] = field(default=None, metadata={
        "cli": {"choices": ("shared", "per_run")},
        "help": "Lighthouse: re-test every run's final checkpoint with this evaluation sampling "
                "(per_run: a stream of each run's own, so that runs pass or fail independently) and count those"})
    released: Optional[str] = None  # grid sweeps: set each draw beside the released search's run of it (released_draws.csv)


COMMANDS = {"run": RunOptions, "status": StatusOptions, "report": ReportOptions}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="advisor-sweep", description=__doc__.split("\n\n")[0].replace("``", ""))
    sub = parser.add_subparsers(dest="command", required=True)
    for name, cls in COMMANDS.items():
        config_cli.add_dataclass_arguments(sub.add_parser(name, help=cls.__doc__, description=cls.__doc__), cls)
    return parser


def _run(options: RunOptions) -> int:
    from coopnav_advisor.experiments.executors import LocalExecutor, RayExecutor, default_jobs_and_threads
    from coopnav_advisor.experiments.sweep import check_spec, run_sweep

    if options.dry_run:
        print(check_spec(options.spec))
        return 0
    if options.ray is None:
        executor = LocalExecutor(options.jobs)
        threads = default_jobs_and_threads(executor.jobs, options.threads)[1]
    else:
        threads = options.threads or 1
        num_cpus = options.jobs * threads if options.jobs else None
        executor = RayExecutor(None if options.ray == "local" else options.ray, num_cpus=num_cpus)
    result = run_sweep(options.spec, options.out, executor, threads=threads, population=options.population)
    return 0 if result.complete else 1


def _status(options: StatusOptions) -> int:
    from coopnav_advisor.experiments.sweep import format_status, watch_status

    if options.watch:
        watch_status(options.out, options.watch)
    else:
        print(format_status(options.out))
    return 0


def _report(options: ReportOptions) -> int:
    from coopnav_advisor.experiments.report import report

    for path in report(options.out, m=options.m, reps=options.reps, seed=options.seed, report_dir=options.report_dir,
                       teacher_episodes=options.teacher_episodes, eval_sampling=options.eval_sampling,
                       released=options.released):
        print(f"wrote {path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    options = config_cli.from_args(COMMANDS[args.command], args)
    from coopnav_advisor.experiments.spec import SpecError
    from coopnav_advisor.experiments.sweep import SweepError

    try:
        return {"run": _run, "status": _status, "report": _report}[args.command](options)
    except BrokenPipeError:  # the reader left early (`advisor-sweep status | head`): not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nor is the exit's flush
        return 0
    except (SpecError, SweepError, ValueError, ImportError, OSError) as err:
        parser.exit(2, f"advisor-sweep {args.command}: error: {err}\n")
    return 2  # unreachable


if __name__ == "__main__":
    sys.exit(main())
