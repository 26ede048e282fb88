"""PPO updates with and without flushing subnormal floats to zero, in one process.

    python benchmarks/denormal_speed.py [--threads 1] [--repeats 5] [--scale 40]

Some WC Corrupt sweep draws trained 4x slower than the others from their first updates: their
LSTM saturates, and its backward pass fills with subnormal floats, which the CPU handles many
times slower. This times one PPO update (4 epochs x 2 minibatches, ADVISOR on WC Corrupt, one
rollout of the released settings) of a fresh model and of one whose LSTM weights are scaled by
``--scale`` (saturated), each with ``torch.set_flush_denormal`` off and on, alternating, and
prints the median milliseconds.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch
from recurrence_speed import ppo_update_parts


def median_ms(model, update, lr: float, flush: bool, repeats: int) -> float:
    torch.set_flush_denormal(flush)
    model = copy.deepcopy(model)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr, fused=True)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        update(model, optimizer)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scale", type=float, default=40.0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    fresh, update, c = ppo_update_parts("wc_corrupt")
    saturated = copy.deepcopy(fresh)
    with torch.no_grad():
        for weight in (saturated.lstm.weight_ih_l0, saturated.lstm.weight_hh_l0):
            weight.mul_(args.scale)
    print(f"torch {torch.__version__}, {args.threads} thread(s), median of {args.repeats}\n")
    print("| one PPO update, WC Corrupt ADVISOR | subnormals kept (ms) | flushed (ms) | speed-up |")
    print("|---|---|---|---|")
    for name, model in (("fresh model", fresh), (f"LSTM weights x {args.scale:g} (saturated)", saturated)):
        kept, flushed = [], []
        for _ in range(2):  # alternating, so that a change in the machine's load hits both
            kept.append(median_ms(model, update, c.lr, False, args.repeats))
            flushed.append(median_ms(model, update, c.lr, True, args.repeats))
        k, f = statistics.median(kept), statistics.median(flushed)
        print(f"| {name} | {k:.0f} | {f:.0f} | {k / f:.2f}x |")
    torch.set_flush_denormal(False)


if __name__ == "__main__":
    main()
