#!/usr/bin/env python
"""Policy entropy per window of training steps, for runs of this project and of the released code.

    python entropy_windows.py RUN_DIR [RUN_DIR ...] [--window 200000]

A run directory of ours has ``metrics.csv`` (column ``entropy``, one row per update); a released
run directory has ``scalars.csv``, written by ``../released_code/analyze_tb.py``, whose entropy
tag holds the loss term, minus the entropy. Prints one line per run: the mean over each window.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def entropy_points(run: Path) -> list[tuple[int, float]]:
    """(step, entropy) pairs of one run, ours or the released code's."""
    if (run / "metrics.csv").is_file():
        with open(run / "metrics.csv") as f:
            return [(int(r["step"]), float(r["entropy"])) for r in csv.DictReader(f) if r["entropy"]]
    with open(run / "scalars.csv") as f:
        return [(int(r["step"]), -float(r["value"])) for r in csv.DictReader(f)
                if r["tag"].endswith("/entropy") or r["tag"].endswith("/entropy_loss")]


def window_means(points: list[tuple[int, float]], window: int) -> list[float]:
    sums: dict[int, list[float]] = {}
    for step, value in points:
        sums.setdefault((step - 1) // window, []).append(value)
    return [sum(v) / len(v) for _, v in sorted(sums.items())]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--window", type=int, default=200_000)
    args = parser.parse_args()
    for run in args.runs:
        means = window_means(entropy_points(run), args.window)
        print(f"{run}: " + ", ".join(f"{m:.3f}" for m in means))


if __name__ == "__main__":
    main()
