"""The grid trainer's optimiser: torch's fused CPU Adam against its single-tensor Adam, in one process.

    python benchmarks/grid_adam_speed.py [--threads 1] [--repeats 20]

For WC Corrupt, LC Once Switch and PoisonedDoors (ADVISOR's model and one rollout of the
released settings), times one optimiser step alone and one whole PPO update (4 epochs x 2
minibatches, 8 optimiser steps), each with the two optimisers on two copies of the same model,
alternating, so that a change in the machine's load hits both. Prints the median milliseconds and
the ratio, and the largest parameter difference after the timed updates (float rounding: the
two compute the same formula).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch
from recurrence_speed import ppo_update_parts


def _median_pair(first, second, repeats: int) -> tuple[float, float]:
    first(), second()
    a, b = [], []
    for _ in range(repeats):
        for fn, out in ((first, a), (second, b)):
            t = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t)
    return statistics.median(a) * 1e3, statistics.median(b) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), median of {args.repeats}, alternating\n")
    print("| median ms | fused Adam | single-tensor Adam | speed-up |")
    print("|---|---|---|---|")
    for task in ("wc_corrupt", "lc_once_switch", "poisoned_doors"):
        model, update, c = ppo_update_parts(task)
        fused_model, single_model = model, copy.deepcopy(model)
        fused = torch.optim.Adam(fused_model.parameters(), lr=c.lr, eps=c.adam_eps, fused=True)
        single = torch.optim.Adam(single_model.parameters(), lr=c.lr, eps=c.adam_eps, foreach=False)
        for m in (fused_model, single_model):  # gradients to step on
            sum(p.sum() for p in m.parameters()).backward()
        f_ms, s_ms = _median_pair(fused.step, single.step, args.repeats)
        print(f"| {task}: one optimiser step ({sum(p.numel() for p in model.parameters()):,} parameters) "
              f"| {f_ms:.2f} | {s_ms:.2f} | {s_ms / f_ms:.2f}x |")
        f_ms, s_ms = _median_pair(lambda: update(fused_model, fused), lambda: update(single_model, single), args.repeats)
        print(f"| {task}: one PPO update (8 optimiser steps) | {f_ms:.1f} | {s_ms:.1f} | {s_ms / f_ms:.2f}x |")
        drift = max((a - b).abs().max().item() for a, b in zip(fused_model.parameters(), single_model.parameters()))
        print(f"| {task}: largest parameter difference after {args.repeats + 1} steps and {args.repeats + 1} updates "
              f"| {drift:.1e} | | |")


if __name__ == "__main__":
    main()
