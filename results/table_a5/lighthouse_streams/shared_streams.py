"""How far one shared sampling stream moves a Table A.1 cell.

The released tester samples every run from one stream, so a cell of the paper's Table A.1 (the
share of its 25 runs near optimal) is one draw of that stream's luck: near-deterministic
students get stuck, or not, on the same test episodes together. This tests the final checkpoint
of every run of a Lighthouse sweep on ``--streams`` streams, stream k shared by every run, on the
released test set's 200 goal corners, and prints each cell's share on every stream beside the
paper's value. The tests go to ``--out`` as they finish (a rerun skips what is there).

    python results/table_a5/lighthouse_streams/shared_streams.py ../runs/sweeps/lighthouse_streams \\
        --out results/table_a5/lighthouse_streams/tests.csv

The sweep: ``coopnav_advisor/experiments/specs/lighthouse_a1_shared_streams.toml``.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from coopnav_advisor.experiments.lighthouse_report import NEAR_OPTIMAL
from coopnav_advisor.experiments.paper import TABLE_A1
from coopnav_advisor.experiments.sweep import load_plan
from coopnav_advisor.grid.lighthouse import optimal_mean_episode_length
from coopnav_advisor.ppo.ppo import VALIDATION_SEED, evaluate, load_checkpoint

FIELDS = ["trial_id", "routine", "world_radius", "view_radius", "seed", "stream", "samples_seed",
          "mean_episode_length"]


def stream_seed(k: int) -> int:
    """Stream k's sampling seed: one for every run (k = 0 is the evaluation's own shared stream)."""
    return VALIDATION_SEED if k == 0 else int(np.random.SeedSequence([VALIDATION_SEED, 10**6 + k]).generate_state(1)[0])


def run_tests(sweep: Path, out: Path, streams: int) -> list[dict]:
    plan = load_plan(sweep)
    done = list(csv.DictReader(open(out))) if out.is_file() and out.stat().st_size else []
    have = {(r["trial_id"], int(r["stream"])) for r in done}
    todo = [(t, k) for t in plan["trials"] for k in range(streams) if (t.trial_id, k) not in have
            and (sweep / plan.get("runs", "runs") / t.dir_name / "checkpoints" / "final.pt").is_file()]
    new_file = not done
    with open(out, "a", newline="") as f:
        writer = csv.DictWriter(f, FIELDS, lineterminator="\n")
        if new_file:
            writer.writeheader()
        loaded_id = None
        for t, k in tqdm(sorted(todo, key=lambda tk: tk[0].trial_id), desc="tests"):
            if t.trial_id != loaded_id:  # sorted by trial: each checkpoint is loaded once
                model, cfg = load_checkpoint(sweep / plan.get("runs", "runs") / t.dir_name / "checkpoints" / "final.pt")
                loaded_id = t.trial_id
            result = evaluate(model, cfg.task, cfg.env_kwargs(validation=True), cfg.eval_episodes,
                              lighthouse_goals=cfg.lighthouse_test_goals, samples_seed=stream_seed(k))
            row = {"trial_id": t.trial_id, "routine": cfg.method, "world_radius": cfg.world_radius,
                   "view_radius": cfg.view_radius, "seed": cfg.seed,
                   "stream": k, "samples_seed": stream_seed(k), "mean_episode_length": result["mean_episode_length"]}
            writer.writerow(row)
            f.flush()  # a killed run keeps what it finished
            done.append(row)
    return done


def summary(rows: list[dict]) -> str:
    """Per cell: the share near optimal on each stream, its range, and the paper's share."""
    passed: dict[tuple[str, int], dict[int, list[bool]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        i = int(r["view_radius"])
        optimum = optimal_mean_episode_length(int(r["world_radius"]), i)
        near = float(r["mean_episode_length"]) < NEAR_OPTIMAL * optimum
        passed[(r["routine"], i)][int(r["stream"])].append(near)
    lines = ["| routine, i | runs | share near optimal on each stream | mean | min - max | paper | streams at or beyond the paper |",
             "|---|---|---|---|---|---|---|"]
    for (routine, i), by_stream in sorted(passed.items()):
        runs = {len(v) for v in by_stream.values()}
        shares = np.array([np.mean(by_stream[k]) for k in sorted(by_stream)])
        paper = TABLE_A1.get(routine, {}).get(i)
        # how often one stream lands where the paper's cell is, or farther from our mean
        beyond = "" if paper is None else (
            f"{int(np.sum(shares == paper))} of {len(shares)} at the paper's" if paper == shares.mean()
            else f"{int(np.sum(shares <= paper))} of {len(shares)} at or below" if paper < shares.mean()
            else f"{int(np.sum(shares >= paper))} of {len(shares)} at or above")
        lines.append(f"| {routine}, {i} | {'/'.join(map(str, sorted(runs)))} | {' '.join(f'{s:.2f}' for s in shares)} | "
                     f"{shares.mean():.3f} | {shares.min():.2f} - {shares.max():.2f} | {'' if paper is None else paper} | {beyond} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="the Lighthouse sweep's output directory (final checkpoints kept)")
    parser.add_argument("--out", type=Path, required=True, help="CSV of the tests (appended to, resumable)")
    parser.add_argument("--streams", type=int, default=20)
    args = parser.parse_args()
    if args.streams < 1:
        parser.error(f"--streams must be at least 1, got {args.streams}")
    print(summary(run_tests(args.sweep, args.out, args.streams)))


if __name__ == "__main__":
    main()
