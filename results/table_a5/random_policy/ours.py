"""A uniformly random policy on this project's MiniGrid tasks, as the released code measures one.

    python results/table_a5/random_policy/ours.py OUT_CSV [EPISODES_PER_SET] [SETS]

For each task, SETS (default 5) sets of EPISODES_PER_SET (default 1000, the size of the released
test set) episodes on validation layouts, one episode per layout, each set with its own layouts and
action samples. Per set: mean episode length, reward and success, and, on the switch tasks, the
released code's ``toggle_percent`` (the share of an episode's actions that are the switch, averaged
over episodes). The rows are written to OUT_CSV.
"""

import csv
import sys

import numpy as np

from coopnav_advisor.grid import make_batched
from coopnav_advisor.grid.crossing import CROSSING_TASKS, SWITCH

FIELDS = ["task", "set", "episodes", "ep_length", "reward", "success", "toggle_percent"]


def random_episodes(task: str, episodes: int, set_index: int) -> dict:
    """One episode per env of a fresh batch: ``episodes`` validation layouts, uniform actions."""
    env = make_batched(task, episodes, seed=10_000 + set_index, repeat_failed_for=0,
                       seed_split="validation", expert=None)
    rng = np.random.default_rng(set_index)
    env.reset()
    alive = np.ones(episodes, bool)
    length, reward, switches = np.zeros(episodes), np.zeros(episodes), np.zeros(episodes)
    success = np.zeros(episodes, bool)
    while alive.any():
        action = rng.integers(env.num_actions, size=episodes)
        _, r, terminated, truncated, _ = env.step(action)
        length += alive
        reward += np.where(alive, r, 0.0)
        switches += alive & (action == SWITCH)
        success |= alive & terminated & (r > 0)
        alive &= ~(terminated | truncated)
    row = {"task": task, "set": set_index, "episodes": episodes, "ep_length": length.mean(),
           "reward": reward.mean(), "success": success.mean(), "toggle_percent": ""}
    if CROSSING_TASKS[task]["switch"] is not None:
        row["toggle_percent"] = (switches / length).mean()
    return row


def main(out_csv: str, episodes: int = 1000, sets: int = 5) -> None:
    with open(out_csv, "w", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        writer.writeheader()
        for task in CROSSING_TASKS:
            for set_index in range(sets):
                row = random_episodes(task, episodes, set_index)
                writer.writerow(row)
                print({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}, flush=True)


if __name__ == "__main__":
    main(sys.argv[1], *map(int, sys.argv[2:]))
