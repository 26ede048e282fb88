"""A uniformly random policy in the released code's switch environment, on many random layouts.

    PYTHONPATH=$RELEASED_ROOT/allenact $RELEASED_ROOT/venv/bin/python released_env.py OBSTACLE SIZE CROSSINGS EPISODES

``AskForHelpSimpleCrossing`` (the released env of the four switch tasks) with OBSTACLE ("lava" or
"wall"), the given size and number of crossings, a new random layout seed per episode, and uniform
actions over the released task's four (left, right, forward, toggle: MiniGrid's 0, 1, 2 and 5).
A random policy never sees the lights, so once and faulty switches behave alike here. Prints the
means of episode length, reward, success and the released ``toggle_percent``, with standard errors.
"""

import sys

import numpy as np
from allenact_plugins.minigrid_plugin.minigrid_environments import AskForHelpSimpleCrossing
from gym_minigrid.minigrid import Lava, Wall

MINIGRID_ACTION = [0, 1, 2, 5]


def main(obstacle: str, size: int, crossings: int, episodes: int) -> None:
    rng = np.random.default_rng(7)
    env = AskForHelpSimpleCrossing(size=size, num_crossings=crossings, obstacle_type={"lava": Lava, "wall": Wall}[obstacle])
    stats = {"ep_length": [], "reward": [], "success": [], "toggle_percent": []}
    for _ in range(episodes):
        env.seed(int(rng.integers(2**31)))
        env.reset()
        steps = toggles = 0
        reward, done = 0.0, False
        while not done:
            action = int(rng.integers(4))
            toggles += action == 3
            _, r, done, _ = env.step(MINIGRID_ACTION[action])
            steps += 1
            reward += r
        for key, value in zip(stats, (steps, reward, reward > 0, toggles / steps)):
            stats[key].append(value)
    for key, values in stats.items():
        v = np.asarray(values, float)
        print(f"{obstacle} S{size}N{crossings} {key} {v.mean():.4f} +- {v.std() / np.sqrt(len(v)):.4f} ({episodes} episodes)")


if __name__ == "__main__":
    main(sys.argv[1], *map(int, sys.argv[2:]))
