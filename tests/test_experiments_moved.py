"""The old suite commands moved into experiments/: the new modules work, the old paths say where
they went (ppo/ never imports experiments/) or forward there (scripts/), and the shipped specs parse."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from coopnav_advisor.experiments import grid_suite
from coopnav_advisor.experiments.spec import load_spec
from coopnav_advisor.ppo.routines import METHODS

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "coopnav_advisor" / "experiments" / "specs"


def run(*args, **kwargs):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=300, cwd=ROOT, **kwargs)


@pytest.mark.parametrize("old, new", [("coopnav_advisor.ppo.sweep", "coopnav_advisor.experiments.grid_suite"),
                                      ("coopnav_advisor.ppo.minigrid_report",
                                       "coopnav_advisor.experiments.minigrid_report")])
def test_old_ppo_modules_say_where_they_moved(old, new):
    result = run("-m", old, "report", "poisoned_doors")
    assert result.returncode == 2
    assert f"has moved; run: python -m {new} report poisoned_doors" in result.stderr
    module = __import__(old, fromlist=["x"])
    with pytest.raises(AttributeError, match=f"has moved to {new}.report"):
        module.report


def test_grid_suite_runs_and_reports_from_its_new_home(tmp_path):
    grid_suite.run_suite("poisoned_doors", ["bc", "advisor"], [0], out_dir=str(tmp_path / "runs"),
                         results_dir=str(tmp_path / "results"), total_steps=2000,
                         extra={"eval_every": 1000, "eval_episodes": 10})
    table = grid_suite.report("poisoned_doors", str(tmp_path / "results"))
    assert "| bc | 1 |" in table and "| advisor | 1 |" in table
    assert (tmp_path / "results" / "poisoned_doors" / "learning_curves.png").is_file()


def test_coopnav_report_script_forwards_and_reads_the_committed_results():
    for command in (["scripts/coopnav_report.py"], ["-m", "coopnav_advisor.experiments.coopnav_report"]):
        result = run(*command, "results/coopnav_vis1.6")
        assert result.returncode == 0, result.stderr
        assert "| advisor | 1.6 | 0.01 | 4 | -396.3 ± 1.6 |" in result.stdout and "-403.5" in result.stdout
    assert "is now python -m coopnav_advisor.experiments.coopnav_report" in run("scripts/coopnav_report.py",
                                                                               "results/coopnav_vis1.6").stderr


def test_reproduce_coopnav_script_forwards(tmp_path):
    result = run("scripts/reproduce_coopnav.py", "--runs", str(tmp_path / "runs"), "--collect", str(tmp_path / "c"))
    assert result.returncode == 0 and f"collected into {tmp_path / 'c'}" in result.stdout
    assert "is now python -m coopnav_advisor.experiments.coopnav_suite" in result.stderr


def test_reproduce_minigrid_script_forwards_to_its_spec(tmp_path):
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "advisor-sweep").write_text("#!/bin/sh\necho \"advisor-sweep $*\"\n")
    (fake / "advisor-sweep").chmod(0o755)
    env = {**os.environ, "PATH": f"{fake}:{Path(sys.executable).parent}:{os.environ['PATH']}", "OUT": "o", "JOBS": "3"}
    result = subprocess.run(["bash", "scripts/reproduce_minigrid.sh"], capture_output=True, text=True, cwd=ROOT, env=env)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"advisor-sweep run {SPECS / 'minigrid_issue6.toml'} --out o --jobs 3"


def test_table_a5_minigrid_script_runs_the_sweeps_in_order_past_a_failure(tmp_path):
    fake = tmp_path / "bin"
    fake.mkdir()
    log = tmp_path / "calls"
    runs = tmp_path / "r"
    # the fake sweep fails the first time, as a sweep with failed trials does
    (fake / "advisor-sweep").write_text(f'#!/bin/sh\necho "$*" >> {log}\n[ "$(wc -l < {log})" -gt 1 ]\n')
    (fake / "advisor-sweep").chmod(0o755)
    env = {**os.environ, "PATH": f"{fake}:{os.environ['PATH']}", "RUNS": str(runs), "JOBS": "2"}
    result = subprocess.run(["bash", "scripts/table_a5_minigrid.sh"], capture_output=True, text=True, cwd=ROOT, env=env)
    assert result.returncode == 0 and "wc_corrupt_table_a5 ended with status 1" in result.stderr
    specs = "coopnav_advisor/experiments/specs"
    sweeps = (("wc_corrupt_table_a5", "wc_corrupt"), ("wc_corrupt_advisor_reseeded", "wc_corrupt_advisor_reseeded"),
              ("wc_corrupt_ppo_reseeded", "wc_corrupt_ppo_reseeded"),
              ("lc_once_switch_table_a5", "lc_once_switch"), ("table_a5_other_minigrid", "other_minigrid"))
    assert log.read_text().splitlines() == [
        f"run {specs}/{spec}.toml --out {runs}/{out} --jobs 2 --threads 1" for spec, out in sweeps]
    for spec, out in sweeps:
        assert (ROOT / specs / f"{spec}.toml").is_file()
        # A new machine starts each sweep from its committed snapshot, where there is one.
        snapshot = ROOT / "results" / "table_a5" / out
        if (snapshot / "records.jsonl").is_file():
            assert (runs / out / "records.jsonl").read_bytes() == (snapshot / "records.jsonl").read_bytes()
            assert f"{out} starts from the snapshot" in result.stderr
        else:
            assert not (runs / out).exists()
    # A runs directory of its own is never overwritten by the snapshot.
    (runs / "wc_corrupt" / "records.jsonl").write_text("")
    subprocess.run(["bash", "scripts/table_a5_minigrid.sh"], capture_output=True, text=True, cwd=ROOT, env=env)
    assert (runs / "wc_corrupt" / "records.jsonl").read_text() == ""


def assert_same_draws_new_seeds(reseeded, original_params_by_draw):
    """Each reseeded trial has its original draw's hyperparameters and another environment seed."""
    for t in reseeded:
        original = original_params_by_draw[t.draw]
        assert {k: v for k, v in t.params.items() if k != "seed"} == {k: v for k, v in original.items() if k != "seed"}
        assert t.params["seed"] != original["seed"]


def test_shipped_specs_parse_and_the_poisoned_doors_one_is_the_papers():
    counts = {}
    for path in sorted(SPECS.glob("*.toml")):
        counts[path.stem] = len(load_spec(path).trials())
    assert counts["minigrid_issue6"] == 2 * 5 * 3 and counts["coopnav_vis1.6"] == 4 * 4
    spec = load_spec(SPECS / "poisoned_doors_table_a5.toml")
    assert spec.routines == METHODS and spec.draws == 50 and spec.fixed["total_steps"] == 300_000
    advisor = [t for t in spec.trials() if t.routine == "advisor"]
    assert advisor[0].params["lr"] == pytest.approx(0.003487802515319415) and advisor[0].params["alpha"] == 16.0
    assert counts["table_a5_minigrid"] == 8 * len(METHODS) * 50
    # the one-machine Table A.5 columns: every routine, the same released draws (the first 25 or 10)
    assert counts["wc_corrupt_table_a5"] == counts["lc_once_switch_table_a5"] == len(METHODS) * 25
    assert counts["table_a5_other_minigrid"] == 6 * len(METHODS) * 10
    first = {(t.routine, t.draw): t.params for t in load_spec(SPECS / "wc_corrupt_table_a5.toml").trials()}
    for name in ("lc_once_switch_table_a5", "table_a5_other_minigrid"):
        for t in load_spec(SPECS / f"{name}.toml").trials():
            drawn = {k: v for k, v in t.params.items() if k != "seed"}
            assert drawn == {k: v for k, v in first[(t.routine, t.draw)].items() if k != "seed"}, name
    # ADVISOR and PPO again at the same draws, every environment seed a new one
    for routine in ("advisor", "ppo"):
        reseeded = load_spec(SPECS / f"wc_corrupt_{routine}_reseeded.toml").trials()
        assert len(reseeded) == 25 and {t.routine for t in reseeded} == {routine}
        assert_same_draws_new_seeds(reseeded, {t.draw: first[(routine, t.draw)] for t in reseeded})
    # ADVISOR on both WC switch tasks at 25 draws: the first 10 are the other_minigrid sweep's own trials
    other_minigrid = load_spec(SPECS / "table_a5_other_minigrid.toml").trials()
    for task in ("wc_once_switch", "wc_faulty_switch"):
        more = load_spec(SPECS / f"{task}_advisor_25_draws.toml").trials()
        sweep = {t.trial_id for t in other_minigrid if (t.task, t.routine) == (task, "advisor")}
        assert len(more) == 25 and {t.task for t in more} == {task}
        assert {t.trial_id for t in more if t.draw < 10} == sweep
    more = load_spec(SPECS / "wc_once_switch_advisor_25_draws.toml").trials()
    reseeded = load_spec(SPECS / "wc_once_switch_advisor_reseeded.toml").trials()
    assert sorted(t.draw for t in reseeded) == list(range(25))
    assert_same_draws_new_seeds(reseeded, {t.draw: t.params for t in more})
    sweep_params = {t.draw: t.params for t in other_minigrid if (t.task, t.routine) == ("wc_faulty_switch", "advisor")}
    reseeded = load_spec(SPECS / "wc_faulty_switch_advisor_reseeded.toml").trials()
    assert sorted(t.draw for t in reseeded) == list(range(10))
    assert_same_draws_new_seeds(reseeded, sweep_params)
