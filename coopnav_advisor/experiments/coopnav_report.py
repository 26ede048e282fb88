"""Markdown table of a CoopNav reproduction: per (method, visibility, alpha), the mean and spread
over seeds of the last evaluation and of the evaluation at 0.2M steps, next to the paper's numbers.
The spread is the sample standard deviation over seeds (ddof = 1; blank for a single seed).

    python -m coopnav_advisor.experiments.coopnav_report results/coopnav_vis1.6 [results/coopnav_beyond]
"""

from __future__ import annotations

import csv
import json
import statistics
import sys
from pathlib import Path

from coopnav_advisor.experiments.paper import COOPNAV_VIS_1_6 as PAPER_VIS_1_6


def main(argv: list[str] | None = None) -> None:
    groups: dict[tuple, list[dict]] = {}
    for root in sys.argv[1:] if argv is None else argv:
        for run in sorted(Path(root).glob("*/metrics.csv")):
            config = json.loads((run.parent / "config.json").read_text())
            rows = list(csv.DictReader(open(run)))
            early = [float(r["return_mean"]) for r in rows if int(r["step"]) <= 200_000][-1]
            key = (config["method"], float(config["visibility"]), config["alpha"] if config["method"] == "advisor" else None)
            groups.setdefault(key, []).append({
                "seed": config["seed"], "final": float(rows[-1]["return_mean"]), "early": early,
                "step": int(rows[-1]["step"]), "wall": float(rows[-1]["wall_time"])})
    print("| method | visibility | alpha | seeds | final return (mean ± sample sd) | at 0.2M steps | 0.2M / final | paper (vis 1.6) | per seed (final) | last step |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (method, vis, alpha), runs in groups.items():
        finals = [r["final"] for r in runs]
        early = statistics.mean(r["early"] for r in runs)
        mean = statistics.mean(finals)
        sd = statistics.stdev(finals) if len(finals) > 1 else None
        paper = PAPER_VIS_1_6.get(method) if vis == 1.6 and alpha in (None, 0.01) else None
        print(f"| {method} | {vis:g} | {'' if alpha is None else f'{alpha:g}'} | {len(runs)} | {mean:.1f}{'' if sd is None else f' ± {sd:.1f}'} | "
              f"{early:.1f} | {early / mean:.3f} | {'' if paper is None else paper} | "
              f"{', '.join(f'{f:.1f}' for f in finals)} | {', '.join(str(r['step']) for r in runs)} |")


if __name__ == "__main__":
    main()
