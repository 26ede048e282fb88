"""PPO and the paper's imitation / ADVISOR routines for the grid tasks, on the shared loss core.

``train(TrainConfig(task="poisoned_doors", method="advisor"))`` trains one run and writes its run
directory; ``advisor-grid-train`` is the same from the command line.
"""

from coopnav_advisor.ppo.config import TASK_DEFAULTS, TrainConfig
from coopnav_advisor.ppo.ppo import evaluate, load_checkpoint, resume, train
from coopnav_advisor.ppo.routines import METHODS, compose_policy_loss, stage_at

__all__ = ["TrainConfig", "TASK_DEFAULTS", "train", "resume", "evaluate", "load_checkpoint", "METHODS",
           "compose_policy_loss", "stage_at"]
