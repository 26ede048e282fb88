"""The shipped full-visibility teacher: it loads, and it is as good as its card says."""

import json
import math

import pytest
import torch

from coopnav_advisor.evaluation import evaluate
from coopnav_advisor.teachers import load_teacher, shipped_teacher_path


def test_shipped_teacher_loads_as_an_eval_mode_actor_with_a_card():
    teacher = load_teacher()
    assert not teacher.training and teacher.obs_dim == 14
    card = json.loads(shipped_teacher_path().with_suffix(".json").read_text())
    assert card["command"].startswith("coopnav-train") and "--visibility inf" in card["command"]
    assert card["steps"] > 0 and "return_mean" in card["evaluation"]
    assert shipped_teacher_path().stat().st_size < 5_000_000


def test_shipped_teacher_meets_the_paper_expert_level():
    # The paper's own expert scores about -387 under this protocol; the target is -385.
    result = evaluate(load_teacher(), math.inf, episodes=1000, seed=7, stochastic=True)
    assert result["return_mean"] >= -385.0


def test_limited_visibility_hurts_the_teacher():
    # The imitation gap exists: the same teacher acting on 1.6-visibility observations does worse.
    teacher = load_teacher()
    full = evaluate(teacher, math.inf, episodes=1000, seed=7)
    limited = evaluate(teacher, 1.6, episodes=1000, seed=7)
    assert limited["return_mean"] < full["return_mean"] - 10


def test_evaluation_is_repeatable_for_a_seed_and_differs_across_seeds():
    teacher = load_teacher()
    a = evaluate(teacher, 1.6, episodes=50, seed=3)
    assert evaluate(teacher, 1.6, episodes=50, seed=3) == a
    assert evaluate(teacher, 1.6, episodes=50, seed=4)["return_mean"] != a["return_mean"]
    deterministic = evaluate(teacher, 1.6, episodes=50, seed=3, stochastic=False)
    assert deterministic["return_mean"] != a["return_mean"]
