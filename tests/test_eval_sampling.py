"""The evaluation's action-sampling stream: one for every run ("shared") or one per run
("per_run"), in the single-run trainer, and the Lighthouse report's re-test of final checkpoints."""

import csv
import json

import pytest

import coopnav_advisor.ppo.ppo as ppo_module
from coopnav_advisor.experiments import cli
from coopnav_advisor.experiments.spec import Trial
from coopnav_advisor.experiments.sweep import SweepError, run_sweep
from coopnav_advisor.experiments.report import report
from coopnav_advisor.ppo import TrainConfig, train
from coopnav_advisor.ppo.ppo import VALIDATION_SEED, build_run_model, evaluate, load_checkpoint, sampling_seed
from sweep_helpers import InProcess, write_lighthouse_spec


def test_shared_is_the_validation_seed_and_per_run_is_the_runs_own():
    assert sampling_seed("shared", 0) == sampling_seed("shared", 7) == VALIDATION_SEED
    per_run = [sampling_seed("per_run", s) for s in range(100)]
    assert len(set(per_run)) == 100 and VALIDATION_SEED not in per_run
    assert per_run[3] == sampling_seed("per_run", 3)  # a function of the run's seed alone
    with pytest.raises(ValueError, match="eval_sampling"):
        sampling_seed("own", 0)
    with pytest.raises(ValueError, match="eval_sampling must be one of shared, per_run"):
        TrainConfig(eval_sampling="own").resolved()


def test_the_samples_seed_moves_the_samples_and_nothing_else():
    cfg = TrainConfig(task="poisoned_doors").resolved()
    model = build_run_model(cfg).eval()  # untrained: a stochastic policy over every action
    kwargs = cfg.env_kwargs(validation=True)
    default = evaluate(model, "poisoned_doors", kwargs, 300)
    assert evaluate(model, "poisoned_doors", kwargs, 300, samples_seed=VALIDATION_SEED) == default
    assert evaluate(model, "poisoned_doors", kwargs, 300, samples_seed=sampling_seed("per_run", 0)) != default
    greedy = [evaluate(model, "poisoned_doors", kwargs, 300, deterministic=True, samples_seed=s) for s in (1, 2)]
    assert greedy[0] == greedy[1]  # the episodes are the seed's; only sampled actions read samples_seed


def test_a_per_run_training_run_evaluates_on_its_own_stream(tmp_path):
    cfg = TrainConfig(task="poisoned_doors", method="bc", seed=4, total_steps=4000, eval_every=0, eval_episodes=200,
                      eval_sampling="per_run", out_dir=str(tmp_path), name="run", progress=False)
    train(cfg)
    with open(tmp_path / "run" / "eval.csv", newline="") as f:
        logged = float(list(csv.DictReader(f))[-1]["mean_return"])
    model, loaded = load_checkpoint(tmp_path / "run" / "checkpoints" / "final.pt")
    assert loaded.eval_sampling == "per_run"
    kwargs = loaded.env_kwargs(validation=True)
    own = evaluate(model, "poisoned_doors", kwargs, 200, samples_seed=sampling_seed("per_run", 4))["mean_return"]
    shared = evaluate(model, "poisoned_doors", kwargs, 200)["mean_return"]
    assert logged == pytest.approx(own, abs=1e-9) and own != shared


def _final_lengths(out):
    last = {}
    with open(out / "trials.csv", newline="") as f:
        for row in csv.DictReader(f):
            last[row["trial_id"]] = float(row["mean_episode_length"])  # rows are in step order per trial
    return last


def test_the_lighthouse_report_retests_final_checkpoints(tmp_path, monkeypatch):
    spec = write_lighthouse_spec(tmp_path / "spec.toml", view_radius=(1,), seeds=(0, 1))
    out = tmp_path / "out"
    run_sweep(spec, out, InProcess(), threads=1, echo=lambda s: None)
    own = _final_lengths(out)

    # re-tested the way they were trained ("shared"), the final checkpoints give the runs' own results
    assert cli.main(["report", str(out), "--report-dir", str(tmp_path / "shared"), "--eval-sampling", "shared"]) == 0
    with open(out / "final_tests_shared.csv", newline="") as f:
        assert {r["trial_id"]: float(r["mean_episode_length"]) for r in csv.DictReader(f)} == own

    assert cli.main(["report", str(out), "--report-dir", str(tmp_path / "per_run"), "--eval-sampling", "per_run"]) == 0
    with open(out / "final_tests_per_run.csv", newline="") as f:
        retested = list(csv.DictReader(f))
    assert len(retested) == 4 and {r["trial_id"] for r in retested} == set(own)
    for row in retested:
        run = next((out / "runs").glob(f"*{row['trial_id']}"))
        model, cfg = load_checkpoint(run / "checkpoints" / "final.pt")
        expected = evaluate(model, "lighthouse", cfg.env_kwargs(validation=True), cfg.eval_episodes,
                            lighthouse_goals=cfg.lighthouse_test_goals,
                            samples_seed=sampling_seed("per_run", cfg.seed))["mean_episode_length"]
        assert float(row["mean_episode_length"]) == expected and int(row["seed"]) == cfg.seed
    with open(tmp_path / "per_run" / "table_a1.csv", newline="") as f:
        table = {r["routine"]: float(r["length_mean"]) for r in csv.DictReader(f)}
    for routine in ("advisor", "bc"):
        lengths = [float(r["mean_episode_length"]) for r in retested if f"-{routine}-" in next(
            (out / "runs").glob(f"*{r['trial_id']}")).name]
        assert table[routine] == pytest.approx(sum(lengths) / len(lengths))
    assert "re-tested with evaluation sampling `per_run`" in (tmp_path / "per_run" / "table_a1.md").read_text()

    # a second report reads the tests back; a row sampled otherwise (a changed sampling_seed) is
    # tested again, and so is everything after a kill that left the cache empty
    cache = out / "final_tests_per_run.csv"
    lines = cache.read_text().splitlines()
    header, first = lines[0].split(","), lines[1].split(",")
    first[header.index("samples_seed")] = "12345"
    cache.write_text("\n".join([lines[0], ",".join(first), *lines[2:]]) + "\n")
    tested = []
    real_evaluate = ppo_module.evaluate
    monkeypatch.setattr(ppo_module, "evaluate", lambda *a, **k: tested.append(1) or real_evaluate(*a, **k))
    report(out, report_dir=tmp_path / "again", eval_sampling="per_run")
    assert len(tested) == 1
    assert (tmp_path / "again" / "table_a1.csv").read_text() == (tmp_path / "per_run" / "table_a1.csv").read_text()
    cache.write_text("")
    report(out, report_dir=tmp_path / "again", eval_sampling="per_run")
    assert len(tested) == 5 and cache.read_text().splitlines()[0] == lines[0]
    with pytest.raises(SweepError, match="not a report over several"):
        report([out, out], report_dir=tmp_path / "both", eval_sampling="per_run")


def test_eval_sampling_is_refused_for_a_sweep_other_than_lighthouse(tmp_path):
    out = tmp_path / "sweep"
    out.mkdir()
    trial = Trial("poisoned_doors", "advisor", 0, {"seed": 0}, ())
    (out / "plan.json").write_text(json.dumps({"name": "pd", "trainer": "grid", "trials": [trial.to_json()]}))
    with pytest.raises(SweepError, match="Lighthouse sweeps only"):
        report(out, eval_sampling="per_run")
