"""Compiled loops for the recurrences of ``coopnav_advisor.ppo.recurrence``, built on first use.

``masked_lstm`` and ``masked_gru`` run a Python loop of a dozen small tensor operations per time
step; on a PPO minibatch (10-40 rows) each operation costs more in dispatch and allocation than
in arithmetic. ``recurrence_kernels.cpp`` runs the same equations with one matrix product and one
or two fused, vectorised passes per step: 1.3-2.2x faster per recurrence, forward and backward,
and 1.4-1.6x per PPO update on this project's 2-core machines (``benchmarks/recurrence_speed.py``).
The Python loops stay as the reference and the fallback. The same extension holds the crossing
model's acting step (``lstm_act``: ``MiniGridActorCritic.step`` without gradient in one call) and
the sum of a view's input rows in an update (``rows_sum`` and its backward:
``minigrid_model.sum_selected_rows``).

How the extension is built, and how to turn it off (``COOPNAV_ADVISOR_KERNELS=0``,
``python_loops()``): ``coopnav_advisor.kernels``, of which this module is the recurrences' part.
"""

from __future__ import annotations

from types import ModuleType

from coopnav_advisor import kernels as _kernels
from coopnav_advisor.kernels import python_loops, python_loops_active

__all__ = ["compiled", "python_loops", "python_loops_active", "build"]


def build() -> ModuleType:
    """The compiled recurrence loops (built first where needed); raises where they cannot be."""
    return _kernels.build("recurrence")


def compiled() -> ModuleType | None:
    """The compiled recurrence loops, or None where the Python loops must run."""
    return _kernels.compiled("recurrence")
