"""The paper's reported numbers, for the reports to print beside ours.

``TABLE_A5``: appendix Table A.5, the expected maximum validation reward of each of the 15 grid
routines when the best of 10 random hyperparameter draws is kept, after about 300k steps
(PoisonedDoors) or 1M steps (the MiniGrid tasks). Recomputed from the released search's own
runs (``released``: the last reward of each of the 50 draws, ``stats.expected_max(finals, 10)``),
every cell comes out the same to the two digits printed.

``TABLE_A1``: appendix Table A.1, 2D-Lighthouse without an imitation gap (j = i): the share of 25
runs per routine and view radius i that ended within 5% of optimal after 300k steps.

``COOPNAV_VIS_1_6``: the paper's evaluation of its CoopNav students at visibility 1.6, the only
CoopNav numbers the paper prints (docs/coopnav_reference.md). Fig. A.6 (the students at
visibilities 0.8, 1.2, 1.8 and 2.0, four seeds) is a figure only: the appendix gives no number for
it, beyond its claim that ADVISOR does most of its learning within 0.2M steps.

``COOPNAV_TEACHER_REFERENCE``: the released full-visibility teacher, evaluated under the paper's
protocol, at full visibility and acting at visibility 1.6 ("about", docs/coopnav_reference.md).
"""

from __future__ import annotations

import math

__all__ = ["TABLE_A1", "TABLE_A5", "TABLE_A5_ORDER", "TASK_TITLES", "ROUTINE_LABELS", "COOPNAV_VIS_1_6",
           "COOPNAV_TEACHER_REFERENCE"]

#: Table A.5's row order (its routine numbering differs from Table A.2's).
TABLE_A5_ORDER = ("ppo", "bc", "dagger", "bc_tf1", "bc_ppo", "bc_then_ppo", "dagger_then_ppo", "bc_tf1_then_ppo",
                  "bc_demo", "bc_demo_ppo", "gail", "advisor", "bc_tf1_then_advisor", "dagger_then_advisor",
                  "advisor_demo_ppo")
_TASKS = ("poisoned_doors", "lc", "lc_corrupt", "lc_faulty_switch", "lc_once_switch",
          "wc", "wc_corrupt", "wc_faulty_switch", "wc_once_switch")
_ROWS = {  # one value per task, in _TASKS's order
    "ppo": (0, 0, 0, 0.01, 0, 0.09, 0.07, 0.12, 0.05),
    "bc": (-0.6, 0.1, 0.02, 0, 0, 0.25, 0.05, 0.01, 0.01),
    "dagger": (-0.59, 0.14, 0.02, 0, 0, 0.31, 0.03, 0.01, 0.01),
    "bc_tf1": (-0.62, 0.88, 0.02, 0.02, 0, 0.96, 0.03, 0.17, 0.11),
    "bc_ppo": (-0.59, 0.12, 0.08, 0, 0, 0.27, 0.09, 0.01, 0),
    "bc_then_ppo": (-0.17, 0.15, 0.32, 0.02, 0, 0.43, 0.18, 0.14, 0.09),
    "dagger_then_ppo": (-0.45, 0.32, 0.61, 0.02, 0, 0.75, 0.15, 0.15, 0.1),
    "bc_tf1_then_ppo": (-0.5, 0.94, 0.74, 0.04, 0, 0.97, 0.09, 0.17, 0.1),
    "bc_demo": (-0.62, 0.88, 0.02, 0.02, 0, 0.96, 0.07, 0.18, 0.11),
    "bc_demo_ppo": (-0.64, 0.96, 0.2, 0.02, 0, 0.97, 0.03, 0.17, 0.11),
    "gail": (-0.09, 0, 0, 0.02, 0, 0.11, 0.06, 0.16, 0.07),
    "advisor": (1, 0.18, 0.8, 0.77, 0.8, 0.41, 0.31, 0.38, 0.45),
    "bc_tf1_then_advisor": (-0.13, 0.55, 0.83, 0.02, 0, 0.88, 0.15, 0.15, 0.09),
    "dagger_then_advisor": (-0.1, 0.47, 0.73, 0.01, 0, 0.79, 0.21, 0.13, 0.07),
    "advisor_demo_ppo": (0, 0.96, 0.94, 0.03, 0, 0.97, 0.11, 0.14, 0.06),
}
#: task -> routine -> the paper's expected max of 10 draws
TABLE_A5: dict[str, dict[str, float]] = {
    task: {routine: float(values[i]) for routine, values in _ROWS.items()} for i, task in enumerate(_TASKS)
}

TASK_TITLES = {"poisoned_doors": "PD", "lighthouse": "2D-LH", "lc": "LC", "lc_corrupt": "LC Corrupt",
               "lc_faulty_switch": "LC Faulty Switch", "lc_once_switch": "LC Once Switch", "wc": "WC",
               "wc_corrupt": "WC Corrupt", "wc_faulty_switch": "WC Faulty Switch", "wc_once_switch": "WC Once Switch"}
ROUTINE_LABELS = {"ppo": "PPO", "bc": "BC", "dagger": "DAgger (†)", "bc_tf1": "BC tf=1", "bc_ppo": "BC+PPO (static)",
                  "bc_then_ppo": "BC → PPO", "dagger_then_ppo": "† → PPO", "bc_tf1_then_ppo": "BC tf=1 → PPO",
                  "bc_demo": "BC demo", "bc_demo_ppo": "BC demo + PPO", "gail": "GAIL", "advisor": "ADV",
                  "bc_tf1_then_advisor": "BC tf=1 → ADV", "dagger_then_advisor": "† → ADV",
                  "advisor_demo_ppo": "ADV demo + PPO"}

#: routine -> view radius i -> the paper's share of runs near optimal (Table A.1, j = i)
TABLE_A1: dict[str, dict[int, float]] = {
    routine: dict(zip(range(1, 16, 2), shares)) for routine, shares in {
        "advisor": (1, 1, 1, 1, 1, 1, 1, 1),
        "bc": (1, 0.72, 0.52, 0.72, 0.68, 0.84, 0.96, 1),
        "dagger": (0.88, 0.56, 0.24, 0.08, 0.52, 0.96, 1, 1),
    }.items()
}

#: The paper's evaluation script at visibility 1.6 (mean episode return over its evaluation).
COOPNAV_VIS_1_6 = {"advisor": -403.5, "dagger": -413.3, "bc_rl_static": -423.4, "rl": -451.1}

#: The released teacher: visibility -> about its mean episode return (math.inf: full visibility).
COOPNAV_TEACHER_REFERENCE = {math.inf: -385.0, 1.6: -425.0}
