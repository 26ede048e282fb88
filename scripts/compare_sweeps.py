"""Compare two grid-task sweeps cell by cell: the same trials trained two ways (say, as populations
and as single runs).

    python scripts/compare_sweeps.py SWEEP_A SWEEP_B [--m 10] [--reps 500] [--tolerance 0.02]

For every (task, routine) both sweeps have, prints: the trials each has finished and how many
they share (same trial id: same config), how many shared trials end within ``--tolerance`` of
each other, and each sweep's expected max of m draws with its bootstrap band (25th-75th
percentiles of ``--reps`` resamples, as the reports shade) over the shared trials, and whether
the two bands overlap. Writes nothing.
"""

from __future__ import annotations

import argparse

import numpy as np

from coopnav_advisor.experiments.report import load_groups
from coopnav_advisor.experiments.stats import bootstrap_expected_max, expected_max


def final_rewards(out: str) -> dict[tuple[str, str], dict[str, float]]:
    """(column, routine) -> trial id -> final validation reward."""
    _, groups = load_groups(out)
    return {(g.column, g.routine): {t: c[-1][1] for t, c in g.curves.items()} for g in groups}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("a")
    parser.add_argument("b")
    parser.add_argument("--m", type=int, default=10)
    parser.add_argument("--reps", type=int, default=500)
    parser.add_argument("--tolerance", type=float, default=0.02)
    args = parser.parse_args()
    a, b = final_rewards(args.a), final_rewards(args.b)
    print(f"{'cell':40s} {'n a/b/shared':>13s} {'agree':>6s}  {'E[max of m] a [band]':>24s}  "
          f"{'b [band]':>24s}  overlap")
    for key in [k for k in a if k in b]:
        shared = sorted(set(a[key]) & set(b[key]))
        xa, xb = np.array([a[key][t] for t in shared]), np.array([b[key][t] for t in shared])
        agree = int((np.abs(xa - xb) <= args.tolerance).sum())
        counts = f"{len(a[key])}/{len(b[key])}/{len(shared)}"
        if len(shared) < args.m:
            print(f"{' '.join(key):40s} {counts:>13s} {agree:>6d}  fewer than m = {args.m} shared trials")
            continue
        bands = [bootstrap_expected_max(x, args.m, args.reps) for x in (xa, xb)]
        cells = [f"{expected_max(x, args.m):6.3f} [{band.low:6.3f}, {band.high:6.3f}]" for x, band in zip((xa, xb), bands)]
        overlap = bands[0].low <= bands[1].high and bands[1].low <= bands[0].high
        print(f"{' '.join(key):40s} {counts:>13s} {agree:>6d}  {cells[0]:>24s}  {cells[1]:>24s}  "
              f"{'yes' if overlap else 'NO'}")


if __name__ == "__main__":
    main()
