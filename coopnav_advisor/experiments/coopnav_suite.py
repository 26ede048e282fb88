"""Run the CoopNav reproduction grid (methods x seeds at one visibility), a few jobs at a time.

    python -m coopnav_advisor.experiments.coopnav_suite --visibility 1.6 --seeds 0 1 2 3 --jobs 2 --runs runs/coopnav_vis1.6
    python -m coopnav_advisor.experiments.coopnav_suite ... --collect results/coopnav_vis1.6   # copy config + metrics

Finished runs (done.json) are skipped and killed ones resumed, so the script can be restarted
after a crash. Each job runs `coopnav-train` with one torch thread. (Formerly
`scripts/reproduce_coopnav.py`, which still forwards here.) The same grid as a sweep spec:
`advisor-sweep run coopnav_advisor/experiments/specs/coopnav_vis1.6.toml --out DIR`.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

METHODS = ["advisor", "dagger", "bc_rl_static", "rl"]


def command(run_dir: Path, method: str, seed: int, visibility: str, extra: list[str]) -> list[str]:
    if (run_dir / "checkpoint.pt").exists():
        return ["coopnav-train", "--resume", str(run_dir), "--no-progress"]
    return ["coopnav-train", "--method", method, "--visibility", visibility, "--seed", str(seed),
            "--torch-threads", "1", "--out", str(run_dir), "--no-progress", *extra]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m coopnav_advisor.experiments.coopnav_suite",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--visibility", default="1.6")
    parser.add_argument("--methods", nargs="+", default=METHODS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--runs", type=Path, default=Path("runs/coopnav_vis1.6"))
    parser.add_argument("--collect", type=Path, default=None,
                        help="copy each run's config.json and metrics.csv here instead of training")
    parser.add_argument("extra", nargs="*", help="extra coopnav-train flags (after --)")
    args = parser.parse_args(argv)

    jobs = [(m, s, args.runs / f"{m}_seed{s}") for s in args.seeds for m in args.methods]
    if args.collect is not None:
        for _, _, run_dir in jobs:
            if (run_dir / "metrics.csv").exists():
                target = args.collect / run_dir.name
                target.mkdir(parents=True, exist_ok=True)
                for name in ("config.json", "metrics.csv"):
                    shutil.copy(run_dir / name, target / name)
        print(f"collected into {args.collect}")
        return 0

    pending = [j for j in jobs if not (j[2] / "done.json").exists()]
    running: list[tuple[subprocess.Popen, Path, object]] = []
    args.runs.mkdir(parents=True, exist_ok=True)
    while pending or running:
        while pending and len(running) < args.jobs:
            method, seed, run_dir = pending.pop(0)
            log = open(args.runs / f"{run_dir.name}.log", "a")
            cmd = command(run_dir, method, seed, args.visibility, args.extra)
            print(" ".join(cmd), flush=True)
            running.append((subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), run_dir, log))
        time.sleep(5)
        for proc, run_dir, log in list(running):
            if proc.poll() is not None:
                log.close()
                running.remove((proc, run_dir, log))
                status = "done" if proc.returncode == 0 else f"FAILED ({proc.returncode})"
                print(f"{run_dir.name}: {status}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
