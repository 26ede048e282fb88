"""Sweeps that train their grid trials as populations (``advisor-sweep run SPEC --population K``)."""

import json

import pytest

from coopnav_advisor.experiments.cli import main
from coopnav_advisor.experiments.executors import population_units
from coopnav_advisor.experiments.spec import load_spec
from coopnav_advisor.experiments.sweep import load_records, run_sweep
from sweep_helpers import InProcess, events_by_kind, read_trials_csv, write_spec


def test_units_group_draws_of_one_routine_and_leave_the_rest_alone(tmp_path):
    spec = load_spec(write_spec(tmp_path / "s.toml", routines=("advisor", "gail", "bc"), draws=5))
    trials = spec.trials()
    units = population_units(trials, 2)
    assert sorted(len(u) for u in units if u[0].routine == "advisor") == [1, 2, 2]
    assert sorted(len(u) for u in units if u[0].routine == "bc") == [1, 2, 2]
    assert [len(u) for u in units if u[0].routine == "gail"] == [1] * 5  # GAIL trains alone
    assert sorted(t.trial_id for u in units for t in u) == sorted(t.trial_id for t in trials)
    assert all(len({t.routine for t in u}) == 1 for u in units)
    assert [len(u) for u in population_units(trials, 1)] == [1] * 15
    with pytest.raises(ValueError, match="population must be a positive integer"):
        population_units(trials, 0)


def test_a_population_sweep_records_what_single_runs_record(tmp_path, capsys):
    """The same spec through populations (the CLI, a real pool) and one trial per job: the same
    trials, each recorded once, with the same validation curves up to float rounding."""
    # no clip decay: at a stage's last update the clip is 0, where rounding picks each sample's
    # branch of the surrogate and the two ways part (test_population.NO_CLIP_KINK)
    spec = write_spec(tmp_path / "s.toml", routines=("advisor", "dagger"), draws=3, total_steps=4000,
                      extra="clip_decay = false\n")
    run_sweep(spec, tmp_path / "single", InProcess(), threads=1, echo=lambda _: None)
    assert main(["run", str(spec), "--out", str(tmp_path / "pop"), "--jobs", "1", "--population", "3"]) == 0
    single, pop = load_records(tmp_path / "single"), load_records(tmp_path / "pop")
    assert single.keys() == pop.keys() and len(pop) == 6
    assert {r["population"] for r in pop.values()} == {3}
    assert all(count == 1 for count in events_by_kind(tmp_path / "pop", "finish").values())
    for trial_id, record in single.items():
        ours = pop[trial_id]["curve"]
        assert [p["step"] for p in ours] == [p["step"] for p in record["curve"]]
        for a, b in zip(ours, record["curve"]):
            assert a["reward"] == pytest.approx(b["reward"], abs=0.05)
    rows = read_trials_csv(tmp_path / "pop")
    assert len(rows) == 6 * 2  # two evaluations per trial
    config = json.loads(next((tmp_path / "pop" / "runs").glob("*advisor*/config.json")).read_text())
    assert config["start_state"] == "learned"


def test_a_population_sweep_reruns_nothing(tmp_path):
    spec = write_spec(tmp_path / "s.toml", routines=("bc",), draws=2, total_steps=2000, eval_every=1000)
    first = run_sweep(spec, tmp_path / "out", InProcess(), threads=1, echo=lambda _: None, population=2)
    again = run_sweep(spec, tmp_path / "out", InProcess(), threads=1, echo=lambda _: None, population=2)
    assert first.ran == 2 and again.ran == 0 and again.complete


def test_trials_that_cannot_train_together_run_one_by_one(tmp_path):
    spec = write_spec(tmp_path / "s.toml", routines=("bc",), draws=2, total_steps=2000, eval_every=1000,
                      extra="early_stop = true\n")  # populations refuse early stops
    result = run_sweep(spec, tmp_path / "out", InProcess(), threads=1, echo=lambda _: None, population=2)
    assert result.complete and result.ran == 2
    assert {r["population"] for r in load_records(tmp_path / "out").values()} == {1}


def test_population_must_be_a_positive_integer(tmp_path):
    spec = write_spec(tmp_path / "s.toml", routines=("bc",), draws=1)
    with pytest.raises(ValueError, match="population must be a positive integer"):
        run_sweep(spec, tmp_path / "out", InProcess(), threads=1, echo=lambda _: None, population=0)
