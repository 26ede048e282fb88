"""The released code's random-policy measurement, rerun: its 1000 test tasks, uniform actions.

    cd $RELEASED_ROOT/allenact && PYTHONPATH=.:projects/advisor $RELEASED_ROOT/venv/bin/python \
        /path/to/released_test_set.py TASK [TASK ...]

TASK is a released task name (``AskForHelpLavaCrossingSmall``, ...). Like the released
``compute_random_performance_for_task.py``, it builds the BC experiment config of the task, its
test task sampler (seeds [0]) and steps every test task with ``task.action_space.sample()`` until
it is done, averaging ``task.metrics()``; that script's action samples are not seeded, so two runs
give two draws of the same measurement. The released script runs its whole task list; this one
runs the tasks named, and gives the config path relative to the AllenAct root (the form AllenAct's
``load_config`` imports).
"""

import json
import sys
from collections import defaultdict

from allenact.main import get_argument_parser, load_config

CONFIG = "projects/advisor/minigrid_and_pd_experiments/bc.py"


def random_performance(task_name: str) -> dict:
    kwargs = json.dumps({"task_name": task_name, "GPU_ID": None})
    args = get_argument_parser().parse_args([CONFIG, "--config_kwargs", kwargs])
    config = load_config(args)[0]
    sampler = config.make_sampler_fn(**config.test_task_sampler_args(process_ind=0, total_processes=1, seeds=[0]))
    sums, count = defaultdict(float), 0
    while (task := sampler.next_task()) is not None:
        while not task.is_done():
            task.step(action=task.action_space.sample())
        for key, value in task.metrics().items():
            if isinstance(value, (int, float)):
                sums[key] += value
        count += 1
    return {"task": task_name, "episodes": count, **{k: v / count for k, v in sums.items()}}


if __name__ == "__main__":
    for name in sys.argv[1:]:
        print(json.dumps(random_performance(name)), flush=True)
