"""How far the sampling stream alone moves a settled PoisonedDoors imitation policy's value.

Trains BC on PoisonedDoors for 76k steps (the first evaluation of the sweeps, where BC has
settled), then evaluates its final policy on the same 1000 validation episodes with ``--streams``
different action-sampling seeds, and prints the spread of the mean return. REPORT.md's
PoisonedDoors section sets it beside the released runs' checkpoint means.

    python results/table_a5/poisoned_doors_sampling/sampling_streams.py [--streams 20] [--lr 1e-3]
"""

import argparse
import tempfile

import numpy as np
import torch

from coopnav_advisor.ppo import TrainConfig, load_checkpoint, train
from coopnav_advisor.ppo.ppo import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--streams", type=int, default=20)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--episodes", type=int, default=1000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(task="poisoned_doors", method="bc", total_steps=76_000, eval_every=0,
                          eval_episodes=args.episodes, out_dir=tmp, progress=False, name="bc", lr=args.lr)
        summary = train(cfg)
        model, cfg = load_checkpoint(f"{tmp}/bc/checkpoints/final.pt")
    values = [evaluate(model, "poisoned_doors", cfg.env_kwargs(validation=True), args.episodes,
                       samples_seed=seed)["mean_return"] for seed in range(args.streams)]
    print(f"BC, lr {args.lr:g}, 76k steps: {summary['mean_return']:.3f} on the sweeps' shared stream")
    print(f"over {args.streams} sampling streams, {args.episodes} episodes each: mean {np.mean(values):.3f}, "
          f"sd {np.std(values):.3f}, from {min(values):.3f} to {max(values):.3f}")


if __name__ == "__main__":
    main()
