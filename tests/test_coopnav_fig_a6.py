"""Fig. A.6 as a sweep: the shipped spec's 84 trials, the CoopNav report on a synthetic sweep
directory (run directories written as the trainer writes them, numbers checked by hand), and a
CoopNav trial killed mid-run that the sweep resumes."""

import csv
import importlib
import json
from pathlib import Path

import pytest

from coopnav_advisor import plotting
from coopnav_advisor.experiments import cli
from coopnav_advisor.experiments.executors import read_events, run_trial
from coopnav_advisor.experiments.report import report
from coopnav_advisor.experiments.spec import load_spec
from coopnav_advisor.experiments.sweep import load_records, run_sweep
from coopnav_advisor.experiments.tasks import COOPNAV
from coopnav_advisor.maddpg.train import DONE, METRIC_FIELDS, TrainConfig
from killing import kill_at_call
from sweep_helpers import InProcess, read_trials_csv, write_coopnav_spec

train_module = importlib.import_module("coopnav_advisor.maddpg.train")  # (the package exports a train())
SPECS = Path(__file__).resolve().parents[1] / "coopnav_advisor" / "experiments" / "specs"
PNG = b"\x89PNG\r\n\x1a\n"
METHODS = ["advisor", "dagger", "bc_rl_static", "rl"]
VISIBILITIES = [0.8, 1.2, 1.6, 1.8, 2.0]


def test_the_fig_a6_spec_is_every_method_at_every_visibility_plus_advisor_at_alpha_0_01():
    spec = load_spec(SPECS / "coopnav_fig_a6.toml")
    trials = spec.trials()
    assert len(trials) == 84 and len({t.trial_id for t in trials}) == 84
    # seed by seed, so that a partial sweep has every panel at one seed
    expected = [(m, {"steps": 1_500_000, "visibility": v, "seed": s}) for s in range(4) for m in METHODS
                for v in VISIBILITIES]
    expected += [("advisor", {"steps": 1_500_000, "visibility": 1.6, "alpha": 0.01, "seed": s}) for s in range(4)]
    assert [(t.routine, dict(t.params)) for t in trials] == expected
    assert {t.task for t in trials} == {"coopnav"}
    for trial in trials:  # the configs the trials run with: the released defaults, one thread each
        config = COOPNAV.make_config(trial.task, trial.routine, dict(trial.params), Path("runs"), 1)
        assert (config.method, config.visibility, config.seed, config.steps) == (
            trial.routine, trial.params["visibility"], trial.params["seed"], 1_500_000)
        assert config.alpha == trial.params.get("alpha", 0.4) == (0.01 if "alpha" in trial.params else 0.4)
        assert (config.eval_every, config.eval_episodes, config.torch_threads) == (25_000, 200, 1)
        assert (config.imitation_reduction, config.dagger_mix, config.lr_schedule) == ("mean", "blend", "linear")
        assert config.lr == {"rl": 1e-2, "dagger": 1e-2}.get(trial.routine, 5e-3)
        assert config.teacher is None  # the shipped teacher


# ---- the report on a synthetic sweep ---------------------------------------------------------

SYNTHETIC_SPEC = """
name = "fig-a6-synthetic"
task = "coopnav"
[fixed]
steps = 300000
[[grid]]
method = ["advisor", "rl"]
visibility = [0.8, 1.6]
seed = [0, 1, 2]
[[grid]]
method = ["advisor"]
visibility = [1.6]
alpha = [0.01]
seed = [0, 1]
"""
STEPS = [0, 100_000, 200_000, 300_000]
# (method, visibility, alpha) -> seed -> returns at STEPS (a run stopped early has fewer)
RETURNS = {
    ("rl", 0.8, None): {0: [-700, -600, -550, -500], 1: [-700, -610, -560, -510], 2: [-700, -620, -570, -520]},
    ("rl", 1.6, None): {0: [-690, -500, -460, -430], 1: [-690, -510, -470, -440], 2: [-690, -520, -480, -450]},
    ("advisor", 0.8, 0.4): {0: [-700, -470, -460, -455], 1: [-700, -480, -466, -461], 2: [-700, -490]},
    ("advisor", 1.6, 0.4): {0: [-690, -410, -400, -395], 1: [-690, -420, -402, -397], 2: [-690, -415, -404, -399]},
    ("advisor", 1.6, 0.01): {0: [-690, -415, -406, -401]},  # seed 1: not started
}
WEIGHTS = {0.4: [0.5, 0.7, 0.6, 0.9], 0.01: [0.99, 0.99, 0.99, 0.997]}  # ADVISOR's mean weight column


def _write_run(run_dir: Path, config: TrainConfig, returns: list[float]) -> None:
    """A run directory as ``coopnav-train`` leaves it: config.json, metrics.csv, a checkpoint, done.json
    when finished."""
    run_dir.mkdir(parents=True)
    resumed = {"resumed_at": [{"git_commit": None}]} if config.method == "rl" and config.seed == 2 else {}
    (run_dir / "config.json").write_text(json.dumps({**config.to_json(), "git_commit": None, **resumed}))
    with open(run_dir / "metrics.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, METRIC_FIELDS)
        writer.writeheader()
        for i, value in enumerate(returns):
            weight = WEIGHTS[config.alpha][i] if config.method == "advisor" and i else ""
            writer.writerow({"step": STEPS[i], "episodes": STEPS[i] // 25, "updates": max(0, (STEPS[i] - 1024) // 100),
                             "wall_time": 10.0 * i, "return_mean": value, "return_std": 50.0, "mpe2_return": value / 50,
                             "collisions": 0.5, "covered": 1.5, "critic_loss": "" if i == 0 else 1.0,
                             "actor_loss": "" if i == 0 else 2.0, "imitation": "", "advisor_weight": weight,
                             "q": "" if i == 0 else -15.0, "beta": 0.0, "lr": config.lr})
    (run_dir / "checkpoint.pt").write_bytes(b"not for git")
    if len(returns) == len(STEPS):
        (run_dir / DONE).write_text(json.dumps({"step": STEPS[-1], "wall_time": 30.0}))


class ReadFinishedRuns(InProcess):
    """Hands back the trials whose run directory is finished (the worker only reads them)."""

    def run(self, todo, runs_root, threads):
        for trial in todo:
            if (Path(runs_root) / trial.dir_name / DONE).is_file():
                yield trial, run_trial(trial, runs_root, threads)


@pytest.fixture
def synthetic_sweep(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SYNTHETIC_SPEC)
    out = tmp_path / "sweep"
    for trial in load_spec(spec).trials():
        config = COOPNAV.make_config(trial.task, trial.routine, dict(trial.params), out / "runs" / trial.dir_name, 1)
        alpha = config.alpha if config.method == "advisor" else None
        returns = RETURNS[(config.method, config.visibility, alpha)].get(config.seed)
        if returns is not None:
            _write_run(out / "runs" / trial.dir_name, config, returns)
    result = run_sweep(spec, out, ReadFinishedRuns(), threads=1, echo=lambda s: None)
    assert (result.done, result.total) == (12, 14)  # advisor 0.8 seed 2 stopped, alpha 0.01 seed 1 not started
    return out


def test_trials_csv_of_two_grids_gives_every_trial_its_alpha(synthetic_sweep):
    rows = read_trials_csv(synthetic_sweep)
    alphas = {(r["routine"], r["visibility"], r["alpha"]) for r in rows}
    assert {a for a in alphas if a[0] == "advisor"} == {("advisor", "0.8", "0.4"), ("advisor", "1.6", "0.4"),
                                                       ("advisor", "1.6", "0.01")}
    final = [r for r in rows if r["routine"] == "advisor" and r["alpha"] == "0.01" and r["step"] == "300000"]
    assert [float(r["advisor_weight"]) for r in final] == [0.997]


def _csv_rows(path: Path) -> dict:
    with open(path, newline="") as f:
        return {(r["visibility"], r["method"], r["alpha"]): r for r in csv.DictReader(f)}


def test_report_of_a_synthetic_sweep(synthetic_sweep, tmp_path, capsys):
    dest = tmp_path / "report"
    assert cli.main(["report", str(synthetic_sweep), "--report-dir", str(dest), "--teacher-episodes", "50"]) == 0
    written = {Path(line.split("wrote ")[1]).name for line in capsys.readouterr().out.splitlines()}
    assert written == {"table.md", "table.csv", "panel_vis0.8.png", "panel_vis1.6.png", "alpha_vis1.6.png",
                       "fig_a6.png", "runs"}
    for name in written - {"table.md", "table.csv", "runs"}:
        assert (dest / name).read_bytes()[:8] == PNG
    # The runs' small files are copied beside the report (not the checkpoints), which reads them again.
    stopped = next(p for p in (synthetic_sweep / "runs").iterdir() if (p / "metrics.csv").is_file()
                   and not (p / DONE).is_file())
    assert sorted(p.name for p in (dest / "runs" / stopped.name).iterdir()) == ["config.json", "metrics.csv"]
    assert len(list((dest / "runs").glob("*/metrics.csv"))) == 13 and not list(dest.rglob("checkpoint*"))
    report(dest, report_dir=tmp_path / "again", teacher_episodes=50)
    assert (tmp_path / "again" / "table.csv").read_text() == (dest / "table.csv").read_text()

    table = _csv_rows(dest / "table.csv")
    rl = table[("0.8", "rl", "")]  # finals -500, -510, -520; at 0.2M -550, -560, -570; all from -700
    assert (float(rl["final_mean"]), float(rl["final_sd"]), rl["final_n"]) == (-510.0, 10.0, "3")
    assert (float(rl["early_mean"]), float(rl["early_sd"]), rl["early_n"]) == (-560.0, 10.0, "3")
    assert float(rl["learned_by_early"]) == pytest.approx(140 / 190)
    assert (rl["seeds_planned"], rl["unfinished"], rl["paper_final"], rl["resumed"]) == ("3", "", "", "2")
    adv = table[("0.8", "advisor", "0.4")]  # seed 2 stopped at 0.1M: in no cell
    assert (float(adv["final_mean"]), float(adv["final_sd"]), adv["final_n"]) == (-458.0, pytest.approx(18 ** 0.5), "2")
    assert (float(adv["early_mean"]), adv["early_n"], adv["seeds_planned"]) == (-463.0, "2", "3")
    assert float(adv["learned_by_early"]) == pytest.approx((700 - 463) / (700 - 458))
    assert adv["unfinished"] == "seed 2 at step 100,000"
    assert float(adv["advisor_weight"]) == 0.9
    assert float(table[("1.6", "rl", "")]["paper_final"]) == -451.1
    assert float(table[("1.6", "advisor", "0.4")]["paper_final"]) == -403.5
    low = table[("1.6", "advisor", "0.01")]  # one seed: no sd
    assert (float(low["final_mean"]), low["final_sd"], low["final_n"], low["paper_final"]) == (-401.0, "", "1", "")
    assert (low["seeds_planned"], low["unfinished"], float(low["advisor_weight"])) == ("2", "seed 1 not started", 0.997)
    teacher_at = plotting.teacher_return_at(1.6, episodes=50)  # the shipped teacher, as the report evaluates it
    assert float(table[("1.6", "teacher", "")]["final_mean"]) == pytest.approx(teacher_at)
    assert float(table[("inf", "teacher", "")]["final_mean"]) == pytest.approx(plotting.teacher_level())

    md = (dest / "table.md").read_text()
    assert ("| 0.8 | RL (MADDPG+PIC) | 3 / 3 | -510.0 ± 10.0 (n=3) | -560.0 ± 10.0 (n=3) | 74% |  | - | "
            "seed 2 |") in md
    assert ("| 0.8 | ADVISOR (alpha 0.4) | 2 / 3 | -458.0 ± 4.2 (n=2) | -463.0 ± 4.2 (n=2) | 98% |  | "
            "seed 2 at step 100,000 | - |") in md
    assert "| 1.6 | ADVISOR (alpha 0.01) | 1 / 2 | -401.0 (n=1) | -406.0 (n=1) | " in md
    assert f"| 1.6 | teacher acting at 1.6 | | {teacher_at:.1f} (50 episodes) | | | about -425 | | |" in md
    alpha = md.split("## ADVISOR's alpha at visibility 1.6")[1]
    assert "| 0.01 | 1 / 2 | -401.0 (n=1) | -406.0 (n=1) | 0.9970 |" in alpha
    assert "| 0.4 | 3 / 3 | -397.0 ± 2.0 (n=3) | -402.0 ± 2.0 (n=3) | 0.9000 |" in alpha
    assert "Highest final return: alpha 0.4 (+4.0 over alpha 0.01)." in alpha


def test_report_of_a_sweep_with_nothing_evaluated(tmp_path):
    from coopnav_advisor.experiments.sweep import SweepError

    spec = tmp_path / "spec.toml"
    spec.write_text(SYNTHETIC_SPEC)
    run_sweep(spec, tmp_path / "sweep", ReadFinishedRuns(), threads=1, echo=lambda s: None)
    with pytest.raises(SweepError, match="no trial of the sweep has evaluated yet"):
        report(tmp_path / "sweep")


# ---- a killed CoopNav trial resumes ----------------------------------------------------------

def test_a_coopnav_trial_killed_mid_run_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    spec = write_coopnav_spec(tmp_path / "spec.toml", name="coopnav-resume", steps=1500, grid="""
        method = ["advisor"]
        seed = [0]
    """)
    out = tmp_path / "out"
    real = kill_at_call(monkeypatch, train_module, "evaluate", 3)  # dies at the evaluation of step 1000
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, InProcess(), threads=1, echo=lambda s: None)
    assert load_records(out) == {}
    monkeypatch.setattr(train_module, "evaluate", real)
    result = run_sweep(spec, out, InProcess(), threads=1, echo=lambda s: None)
    assert result.complete and result.ran == 1
    (record,) = load_records(out).values()
    assert record["resumed"] and [p["step"] for p in record["curve"]] == [0, 500, 1000, 1500]
    assert [e.get("resume") for e in read_events(out / "runs") if e["event"] == "start"] == [False, True]
    assert len(record["config"]["resumed_at"]) == 1
