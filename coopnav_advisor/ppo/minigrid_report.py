"""Moved to ``coopnav_advisor.experiments.minigrid_report`` (the same command and functions):

    python -m coopnav_advisor.experiments.minigrid_report [--runs-dir runs/minigrid] [--results-dir results/minigrid]

This module only says so: ``ppo/`` does not import ``experiments/``, which sits on top of it.
"""

import sys

MOVED_TO = "coopnav_advisor.experiments.minigrid_report"


def __getattr__(name: str):
    raise AttributeError(f"coopnav_advisor.ppo.minigrid_report.{name} has moved to {MOVED_TO}.{name}")


def main(argv=None) -> int:
    args = " ".join(sys.argv[1:] if argv is None else argv)
    print(f"python -m coopnav_advisor.ppo.minigrid_report has moved; run: python -m {MOVED_TO} {args}".rstrip(),
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
