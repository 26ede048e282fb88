"""Sweep specs: parsing, the paper's search space per routine (Table A.2), draws, trial identity,
and a one-line error naming the key for every kind of bad spec."""

import math
import textwrap

import numpy as np
import pytest

from coopnav_advisor.experiments.space import PAPER_SPACE, TABLE_A2, Choice, LogUniform
from coopnav_advisor.experiments.spec import SpecError, Trial, load_spec, parse_spec
from coopnav_advisor.maddpg import METHODS as COOPNAV_METHODS
from coopnav_advisor.ppo.routines import METHODS

ISSUE_EXAMPLE = """
name = "pd-table-a5"
task = "poisoned_doors"
routines = ["advisor", "bc", "bc_then_ppo"]
draws = 50
seed = 0
[fixed]
total_steps = 300000
[space]
lr = { log_uniform = [1e-4, 0.5] }
"""


def spec(**data):
    return parse_spec({"name": "t", "task": "poisoned_doors", **data})


def test_the_issue_example_parses(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(ISSUE_EXAMPLE)
    s = load_spec(path)
    trials = s.trials()
    assert len(trials) == 3 * 50 and s.space["lr"] == LogUniform(1e-4, 0.5)
    assert all(t.params["total_steps"] == 300_000 for t in trials)
    assert len({t.trial_id for t in trials}) == len(trials)


def test_table_a2_covers_every_routine_the_trainer_has():
    assert len(TABLE_A2) == 15
    assert set(METHODS) <= set(TABLE_A2)  # the trainer's routines grow into the table's 15


@pytest.mark.parametrize("routine", sorted(TABLE_A2))
def test_each_routine_draws_what_table_a2_lists(routine):
    s = parse_spec({"name": "t", "task": "poisoned_doors", "routines": [routine], "draws": 3}) \
        if routine in METHODS else None
    expected = set(TABLE_A2[routine])
    assert "lr" in expected
    assert ("alpha" in expected) == ("advisor" in routine)  # the four ADVISOR routines, and only they
    two_stage = "_then_" in routine or routine == "dagger"
    assert ("stage_split" in expected) == two_stage
    if s is not None:
        for trial in s.trials():
            assert set(trial.params) == expected | {"seed"}
            assert set(trial.varied) == expected | {"seed"}


def test_draws_follow_the_paper_distributions():
    trials = spec(routines=["dagger_then_advisor"], draws=2000).trials()
    lr = np.array([t.params["lr"] for t in trials])
    split = np.array([t.params["stage_split"] for t in trials])
    alpha = [t.params["alpha"] for t in trials]
    assert lr.min() >= 1e-4 and lr.max() < 0.5
    # log-uniform: the log's mean is the middle of [log 1e-4, log 0.5) (sd of the mean ~0.055)
    assert abs(np.log(lr).mean() - (math.log(1e-4) + math.log(0.5)) / 2) < 0.25
    assert split.min() >= 0.1 and split.max() < 0.9 and abs(split.mean() - 0.5) < 0.03
    assert set(alpha) == {4.0, 8.0, 16.0, 32.0} and all(isinstance(a, float) for a in alpha)
    seeds = [t.params["seed"] for t in trials]
    assert len(set(seeds)) == len(seeds) and all(0 <= x < 2**31 for x in seeds)


def test_common_random_numbers_and_stable_prefixes():
    small = parse_spec({"name": "t", "tasks": ["poisoned_doors", "lighthouse"], "routines": ["advisor", "bc"],
                        "draws": 10})
    by = {(t.task, t.routine, t.draw): t for t in small.trials()}
    for k in range(10):  # draw k shares its lr over routines and tasks; its env seed is its own
        lrs = {by[(task, r, k)].params["lr"] for task in ("poisoned_doors", "lighthouse") for r in ("advisor", "bc")}
        assert len(lrs) == 1
        assert by[("poisoned_doors", "advisor", k)].params["seed"] != by[("poisoned_doors", "bc", k)].params["seed"]
    large = parse_spec({"name": "t", "tasks": ["poisoned_doors", "lighthouse"], "routines": ["advisor", "bc"],
                        "draws": 50})
    assert {t.trial_id for t in small.trials()} <= {t.trial_id for t in large.trials()}
    other_seed = parse_spec({"name": "t", "task": "poisoned_doors", "routines": ["bc"], "draws": 10, "seed": 1})
    assert not {t.trial_id for t in other_seed.trials()} & {t.trial_id for t in small.trials()}


def test_released_sampler_reproduces_the_released_scripts_draws():
    trials = spec(routines=["dagger_then_advisor"], draws=3, sampler="released").trials()
    # The released search's first three draws, as its own results table records them.
    assert [t.params["lr"] for t in trials] == pytest.approx([0.003487802515319415, 0.04618050679297643,
                                                              0.00010009746270561354], rel=1e-12)
    assert [t.params["stage_split"] for t in trials] == pytest.approx([0.44879592171360305, 0.12074098546231307,
                                                                       0.5397299823029673], rel=1e-12)
    assert [t.params["alpha"] for t in trials] == [16.0, 4.0, 8.0]


def test_trial_identity_is_a_hash_of_the_canonical_config():
    a = Trial("poisoned_doors", "advisor", 0, {"lr": 0.01, "alpha": 4.0, "seed": 3})
    b = Trial("poisoned_doors", "advisor", 7, {"seed": 3, "alpha": 4.0, "lr": 0.01})  # order, draw: same trial
    c = Trial("poisoned_doors", "advisor", 0, {"lr": 0.01, "alpha": 8.0, "seed": 3})
    assert a.trial_id == b.trial_id != c.trial_id and len(a.trial_id) == 12
    assert a.dir_name == f"poisoned_doors-advisor-{a.trial_id}"
    assert Trial.from_json(a.to_json()) == a
    # TOML integers for float fields are made floats first, so alpha = 4 and alpha = 4.0 agree.
    assert spec(routines=["advisor"], fixed={"alpha": 4, "lr": 0.01, "seed": 3}).trials()[0].trial_id == \
        Trial("poisoned_doors", "advisor", None, {"alpha": 4.0, "lr": 0.01, "seed": 3}).trial_id


def test_fixed_space_and_grid_combine():
    s = spec(routines=["advisor", "ppo"], draws=4, fixed={"lr": 0.01, "total_steps": 4000},
             space={"alpha": {"choice": [1, 2]}, "ent_coef": {"uniform": [0.0, 0.1]}})
    for t in s.trials():
        assert t.params["lr"] == 0.01 and t.params["total_steps"] == 4000
        assert ("alpha" in t.params) == (t.routine == "advisor")  # alpha: only where Table A.2 searches it
        if t.routine == "advisor":
            assert t.params["alpha"] in (1.0, 2.0)
        assert 0.0 <= t.params["ent_coef"] < 0.1  # a field Table A.2 does not search: every routine
    g = parse_spec({"name": "g", "task": "lighthouse", "routines": ["bc"], "draws": 2,
                    "grid": {"view_radius": [1, 5], "world_radius": [5, 15]}})
    trials = g.trials()
    assert len(trials) == 2 * 2 * 2
    assert {(t.params["view_radius"], t.params["world_radius"]) for t in trials} == {(1, 5), (1, 15), (5, 5), (5, 15)}
    assert set(trials[0].varied) == {"lr", "seed", "view_radius", "world_radius"}
    only_grid = spec(routines=["bc"], grid={"seed": [0, 1, 2]})
    assert [t.params for t in only_grid.trials()] == [{"seed": 0}, {"seed": 1}, {"seed": 2}]
    assert [t.draw for t in only_grid.trials()] == [None] * 3
    assert spec(routines="all").routines == METHODS


def test_coopnav_grid_with_method_axis():
    s = parse_spec({"name": "c", "task": "coopnav", "fixed": {"steps": 2000},
                    "grid": {"method": ["advisor", "rl"], "visibility": [0.8, math.inf], "seed": [0, 1]}})
    trials = s.trials()
    assert s.routines == ("advisor", "rl") and len(trials) == 8
    assert {t.params["visibility"] for t in trials} == {0.8, math.inf}
    assert set(trials[0].varied) == {"seed", "visibility"}
    assert set(COOPNAV_METHODS) == set(parse_spec({"name": "c", "task": "coopnav", "routines": "all"}).routines)


def test_several_grids_run_the_trials_of_each():
    s = parse_spec({"name": "c", "task": "coopnav", "fixed": {"steps": 2000}, "grid": [
        {"method": ["advisor", "rl"], "visibility": [0.8, 1.6], "seed": [0, 1]},
        {"method": ["advisor"], "visibility": [1.6], "alpha": [0.01], "seed": [0, 1]}]})
    trials = s.trials()
    assert len(trials) == 2 * 2 * 2 + 2 and s.routines == ("advisor", "rl")
    assert [t.params for t in trials[8:]] == [{"steps": 2000, "visibility": 1.6, "alpha": 0.01, "seed": k}
                                            for k in (0, 1)]
    assert all("alpha" not in t.params for t in trials[:8])  # the first grid keeps the default alpha
    assert set(trials[8].varied) == {"alpha", "seed", "visibility"} and set(trials[0].varied) == {"seed", "visibility"}
    assert s.grid == {"method": ("advisor", "rl"), "visibility": (0.8, 1.6), "seed": (0, 1), "alpha": (0.01,)}
    # The first grid's trials are those of the same spec with that grid alone: a sweep can be extended.
    alone = parse_spec({"name": "c", "task": "coopnav", "fixed": {"steps": 2000},
                        "grid": {"method": ["advisor", "rl"], "visibility": [0.8, 1.6], "seed": [0, 1]}})
    assert [t.trial_id for t in alone.trials()] == [t.trial_id for t in trials[:8]]
    # routines = [...] serves every grid that has no method list.
    both = parse_spec({"name": "c", "task": "coopnav", "routines": ["dagger"],
                       "grid": [{"seed": [0, 1]}, {"seed": [2], "visibility": [0.8]}]})
    assert [(t.routine, t.params) for t in both.trials()] == [
        ("dagger", {"seed": 0}), ("dagger", {"seed": 1}), ("dagger", {"seed": 2, "visibility": 0.8})]


def test_a_grid_fixing_a_hyperparameter_leaves_the_others_drawing_it():
    s = spec(routines=["advisor"], draws=3, fixed={"total_steps": 2000},
             grid=[{"seed": [1, 2]}, {"alpha": [0.5], "seed": [7]}])
    trials = s.trials()
    drawn, fixed = trials[:6], trials[6:]
    assert all("alpha" in t.params and "alpha" in t.varied for t in drawn)  # the first grid still searches alpha
    assert len({t.params["alpha"] for t in drawn}) > 1
    assert len(fixed) == 3 and all(t.params["alpha"] == 0.5 and "lr" in t.params for t in fixed)
    alone = spec(routines=["advisor"], draws=3, fixed={"total_steps": 2000}, grid={"seed": [1, 2]})
    assert [t.params for t in alone.trials()] == [t.params for t in drawn]  # the same draws as that grid alone


def test_several_grids_in_toml(tmp_path):
    path = tmp_path / "grids.toml"
    path.write_text(textwrap.dedent("""
        name = "two-grids"
        task = "coopnav"
        [fixed]
        steps = 2000
        [[grid]]
        method = ["rl"]
        seed = [0, 1]
        [[grid]]
        method = ["advisor"]
        alpha = [0.01, 1]
        seed = [0]
    """))
    trials = load_spec(path).trials()
    assert [(t.routine, t.params.get("alpha")) for t in trials] == [("rl", None), ("rl", None),
                                                                     ("advisor", 0.01), ("advisor", 1.0)]
    from coopnav_advisor.experiments.sweep import check_spec

    assert check_spec(path) == ("two-grids: 4 trials (1 task(s) x 1 routine(s) x 2 grid points + "
                                "1 task(s) x 1 routine(s) x 2 grid points)")


GRIDS_BAD = [
    ({"grid": []}, "grid: an empty list of grids"),
    ({"grid": [{"method": ["rl"], "seed": [0]}, 3]}, "grid[2]: expected a table"),
    ({"grid": [{"method": ["rl"], "seed": [0]}, {"seed": [1]}]}, "grid[2].method: required in every grid"),
    ({"grid": [{"method": ["rl"], "seed": [0]}, {"method": ["advisr"]}]}, "grid[2].method: unknown routine 'advisr'"),
    ({"grid": [{"method": ["rl"]}, {"method": ["rl", "rl"]}]}, "grid[2].method: a value is listed twice"),
    ({"grid": [{"method": ["rl"], "seed": [0]}, {"method": ["rl"], "sed": [1]}]}, "grid[2].sed: unknown field"),
    ({"grid": [{"method": ["rl"], "seed": [0]}, {"method": ["rl"], "seed": [1, 1]}]}, "grid[2].seed: a value is listed twice"),
    ({"routines": ["rl"], "grid": [{"seed": [0]}, {"method": ["rl"]}]}, "routines: give the routines either"),
    ({"grid": [{"method": ["rl"], "seed": [0, 1]}, {"method": ["rl"], "seed": [1]}]},
     "trials: coopnav/rl at {\"seed\":1} repeats another trial's config (two grids give the same trial)"),
    ({"fixed": {"alpha": 1.0}, "grid": [{"method": ["rl"]}, {"method": ["advisor"], "alpha": [0.01]}]},
     "fixed.alpha: also in [grid]"),
]


@pytest.mark.parametrize("data, message", GRIDS_BAD, ids=[m.split(":")[0] for _, m in GRIDS_BAD])
def test_bad_grids_get_one_line_naming_the_grid(data, message):
    with pytest.raises(SpecError) as err:
        parse_spec({"name": "t", "task": "coopnav", **data}, source="bad.toml")
    assert "\n" not in str(err.value) and message in str(err.value)


BAD = [
    ({"routines": ["advisr"]}, "routines: unknown routine 'advisr'; allowed: ppo, bc,"),
    ({"routines": ["bc"], "fixed": {"totl_steps": 5}}, "fixed.totl_steps: unknown field"),
    ({"routines": ["bc"], "grid": {"sed": [1]}}, "grid.sed: unknown field"),
    ({"routines": ["bc"], "draws": 2, "space": {"lrr": {"uniform": [0, 1]}}}, "space.lrr: unknown field"),
    ({"routines": ["bc"], "draws": 2, "space": {}}, "space: is empty"),
    ({"routines": ["bc"], "draws": 2, "space": {"lr": {"choice": []}}}, "space.lr.choice: the list of values is empty"),
    ({"routines": ["bc"], "draws": 2, "space": {"lr": {"uniform": [0.1, 0.1]}}},
     "space.lr.uniform: the interval [0.1, 0.1) is empty"),
    ({"routines": ["bc"], "draws": 2, "space": {"lr": {"log_uniform": [0, 0.1]}}}, "space.lr.log_uniform: bounds must be > 0"),
    ({"routines": ["bc"], "draws": 2, "space": {"lr": {"normal": [0, 1]}}}, "space.lr: expected one of"),
    ({"routines": ["bc"], "draws": 2, "space": {"num_envs": {"uniform": [1, 4]}}}, "space.num_envs: a Uniform draws numbers"),
    ({"routines": ["bc"], "draws": 0}, "draws: must be an integer >= 1, got 0"),
    ({"routines": ["bc"], "draws": -3}, "draws: must be an integer >= 1, got -3"),
    ({"routines": ["bc"], "draws": "5"}, "draws: must be an integer >= 1, got '5'"),
    ({"routines": ["bc"], "draws": 2.5}, "draws: must be an integer >= 1, got 2.5"),
    ({"routines": ["bc"], "space": {"lr": {"uniform": [0.1, 0.2]}}}, "space: a search space needs draws"),
    ({"routines": ["bc"], "fixed": {"method": "ppo"}}, "fixed.method: set by the sweep itself"),
    ({"routines": ["bc"], "fixed": {"out_dir": "x"}}, "fixed.out_dir: set by the sweep itself"),
    ({"routines": ["bc"], "fixed": {"total_steps": "many"}}, "fixed.total_steps: expected int, got 'many'"),
    ({"routines": ["bc"], "fixed": {"total_steps": -5}}, "total_steps must be a positive integer"),
    ({"routines": ["bc"], "fixed": {"seed": 1}, "grid": {"seed": [1, 2]}}, "fixed.seed: also in [grid]"),
    ({"routines": ["bc"], "grid": {"seed": []}}, "grid.seed: expected a non-empty list"),
    ({"routines": ["bc"], "grid": {"seed": [1, 1]}}, "grid.seed: a value is listed twice"),
    ({"routines": ["bc"], "draws": 2, "fixed": {"lr": 0.1}, "space": {"lr": {"uniform": [0.1, 0.2]}}},
     "space.lr: also in [fixed]"),
    ({"routines": ["advisor"], "draws": 2, "sampler": "released", "space": {"lr": {"uniform": [0.1, 0.2]}}},
     "space.lr: sampler = \"released\" draws the paper's own lr values"),
    ({"routines": ["bc"], "sampler": "mine"}, "sampler: unknown sampler 'mine'; allowed: sweep, released"),
    ({"routines": []}, "routines: expected a non-empty list"),
    ({"routines": ["bc", "bc"]}, "routines: bc listed twice"),
    ({"routines": ["bc"], "grid": {"method": ["ppo"]}}, "routines: give the routines either"),
    ({}, "routines: required"),
    ({"routines": ["bc"], "drawz": 3}, "drawz: unknown key; allowed: name, description, task, tasks"),
    ({"routines": ["bc"], "tasks": ["lighthouse"]}, "task: give exactly one of"),
    ({"routines": ["bc"], "task": "poisoned_door"}, "task: unknown task 'poisoned_door'; allowed: poisoned_doors"),
    ({"routines": ["bc"], "task": None, "tasks": ["poisoned_doors", "coopnav"]}, "tasks: coopnav and the grid tasks"),
    ({"routines": ["bc"], "fixed": [1, 2]}, "fixed: expected a table"),
    ({"routines": ["bc"], "name": ""}, "name: required"),
]


@pytest.mark.parametrize("data, message", BAD, ids=[m.split(":")[0] for _, m in BAD])
def test_bad_specs_get_one_line_naming_the_key(data, message):
    data = {"name": "t", "task": "poisoned_doors", **data}
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(SpecError) as err:
        parse_spec(data, source="bad.toml")
    text = str(err.value)
    assert "\n" not in text and text.startswith("bad.toml: ")
    assert message in text


def test_spec_files(tmp_path):
    with pytest.raises(SpecError, match="no such spec file"):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\ntask = \n")
    with pytest.raises(SpecError, match="not valid TOML"):
        load_spec(bad)
    good = tmp_path / "good.toml"
    good.write_text(textwrap.dedent("""
        name = "coopnav-vis"
        task = "coopnav"
        [fixed]
        steps = 2000
        [grid]
        method = ["advisor", "dagger"]
        visibility = [1.6, inf]
        seed = [0, 1]
    """))
    assert len(load_spec(good).trials()) == 8
    assert isinstance(PAPER_SPACE["alpha"], Choice)


def test_the_vis16_spec_trains_on_the_project_v1_settings(tmp_path):
    from pathlib import Path

    from coopnav_advisor.experiments.tasks import COOPNAV
    from coopnav_advisor.maddpg.train import PROJECT_V1_CONFIG

    path = Path(__file__).parent.parent / "coopnav_advisor/experiments/specs/coopnav_vis1.6.toml"
    trials = load_spec(path).trials()
    assert len(trials) == 16
    for trial in trials:
        config = COOPNAV.make_config(trial.task, trial.routine, dict(trial.params), tmp_path / "run", 1)
        assert {k: getattr(config, k) for k in PROJECT_V1_CONFIG} == PROJECT_V1_CONFIG
        assert config.visibility == 1.6
