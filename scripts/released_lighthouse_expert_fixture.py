"""Write tests/fixtures/released_lighthouse_expert.json: the released 2D-Lighthouse expert's action
for every observation tuple (FindGoalLightHouseTask.query_expert, a function of the expert's view).

Needs the released code importable (AllenAct at commit 894c2ce1, its lighthouse plugin). Run from
this repository's root:

    PYTHONPATH=<allenact> python scripts/released_lighthouse_expert_fixture.py
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

import allenact_plugins.lighthouse_plugin.lighthouse_tasks as tasks
from allenact_plugins.lighthouse_plugin.lighthouse_environment import LightHouseEnvironment

OUT = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "released_lighthouse_expert.json"


class _Env:  # what query_expert reads of its env besides the view, which is patched in below
    GOAL, WRONG_CORNER, WALL, world_dim = (LightHouseEnvironment.GOAL, LightHouseEnvironment.WRONG_CORNER,
                                           LightHouseEnvironment.WALL, 2)


class _Task:
    env = _Env()


def released_action(view: tuple[int, ...]) -> int:
    """The expert's action for the view (4 corners, edge, last action); -1 where it has none."""
    tasks.get_corner_observation = lambda env, view_radius, view_corner_offsets: np.array(view)
    try:
        policy, _ = tasks.FindGoalLightHouseTask.query_expert(_Task(), expert_view_radius=1, return_policy=True)
    except NotImplementedError:  # views no episode reaches (the released code says so itself)
        return -1
    # on an edge with no last action and all corners alike it "keeps" the missing last action:
    # no action at all, in views no episode reaches either (an edge is reached by moving)
    return int(np.argmax(policy)) if policy.sum() == 1 else -1


def main() -> None:
    views = list(itertools.product(range(4), range(4), range(4), range(4), range(5), range(5)))
    OUT.write_text(json.dumps({
        "description": "released query_expert's action per view tuple (c0, c1, c2, c3, edge, last action), "
                       "in itertools.product order; -1: the released code raises NotImplementedError or "
                       "gives no action",
        "actions": [released_action(v) for v in views]}) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
