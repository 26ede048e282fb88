"""Sweep reports: Table A.5's layout from the estimator, the plots, rliable's aggregates, and the
CoopNav report (from a real tiny CoopNav sweep)."""

import csv
import itertools
import json

import numpy as np
import pytest
import scipy.stats

from coopnav_advisor.experiments import cli
from coopnav_advisor.experiments.paper import TABLE_A5
from coopnav_advisor.experiments.report import load_groups, report
from coopnav_advisor.experiments.spec import Trial
from coopnav_advisor.experiments.stats import bootstrap_expected_max
from coopnav_advisor.experiments.sweep import SweepError, run_sweep
from sweep_helpers import InProcess, read_trials_csv, write_coopnav_spec

PNG = b"\x89PNG\r\n\x1a\n"


def brute_expected_max(values, m):
    return np.mean([max(s) for s in itertools.combinations(values, m)])


def test_report_of_the_tiny_local_sweep(local_sweep, capsys):
    _, out, _ = local_sweep
    assert cli.main(["report", str(out), "--m", "2", "--reps", "50"]) == 0
    assert "wrote" in capsys.readouterr().out
    table = (out / "table.md").read_text()
    rows = read_trials_csv(out)
    for routine, label in (("advisor", "ADV"), ("bc", "BC")):
        finals = [float(r["reward"]) for r in rows if r["routine"] == routine and r["step"] == "4000"]
        assert len(finals) == 2
        line = next(l for l in table.splitlines() if l.startswith(f"| {label} (`{routine}`)"))
        assert f"{max(finals):.2f}" in line and "(n=2)" in line
        assert line.rstrip(" |").endswith(f"{TABLE_A5['poisoned_doors'][routine]:g}")
    for name in ("expected_max_vs_steps.png", "expected_max_vs_budget.png"):
        assert (out / name).read_bytes()[:8] == PNG
    assert "| ADVISOR over | P(improvement) |" in (out / "aggregates.md").read_text()
    # With the paper's m = 10, two draws are too few: the cell says so instead of a number.
    report(out, m=10, reps=20)
    assert "n=2 < 10" in (out / "table.md").read_text()


def test_a_routine_without_finished_draws_in_one_column_is_marked(tmp_path):
    rng = np.random.default_rng(0)
    out = tmp_path / "sweep"
    _synthetic_sweep(out, {("poisoned_doors", "advisor"): rng.uniform(0.5, 1.0, 10).round(3),
                           ("poisoned_doors", "bc"): rng.uniform(-0.7, 0.0, 10).round(3),
                           ("lc", "advisor"): rng.uniform(0.0, 0.3, 10).round(3)})  # lc's bc: not yet run
    report(out, m=10, reps=20)
    bc = next(l for l in (out / "table.md").read_text().splitlines() if l.startswith("| BC (`bc`)"))
    cells = [c.strip() for c in bc.strip("|").split("|")]
    assert cells[3] == "n=0 < 10" and cells[4] == f"{TABLE_A5['lc']['bc']:g}"


def test_the_aggregates_cover_the_columns_where_every_routine_has_m_draws(tmp_path):
    rng = np.random.default_rng(1)
    pd_advisor, pd_bc = rng.uniform(0.5, 1.0, 12).round(3), rng.uniform(-0.7, 0.0, 12).round(3)
    out = tmp_path / "sweep"
    _synthetic_sweep(out, {("poisoned_doors", "advisor"): pd_advisor, ("poisoned_doors", "bc"): pd_bc,
                           ("lc", "advisor"): rng.uniform(0.0, 0.3, 12).round(3),  # lc's bc: 9 draws so far
                           ("lc", "bc"): rng.uniform(0.0, 0.4, 9).round(3),
                           ("wc", "advisor"): rng.uniform(0.0, 0.3, 3).round(3)})  # wc's bc: not yet run
    report(out, m=10, reps=50)
    aggregates = (out / "aggregates.md").read_text()
    assert "Across 1 task column(s) (PD)" in aggregates
    assert "Left out until every routine has 10 finished draws there: LC (1 routine short)." in aggregates
    assert "WC (2 routines short)." in aggregates
    for routine, finals in (("advisor", pd_advisor), ("bc", pd_bc)):  # both routines, on PoisonedDoors alone
        line = next(l for l in aggregates.splitlines() if l.startswith(f"| {'ADV' if routine == 'advisor' else 'BC'} ("))
        assert f"| 12 | {scipy.stats.trim_mean(finals, 0.25):.3f} |" in line
    report(out, m=13, reps=50)  # no column has 13 draws of both routines
    assert (out / "aggregates.md").read_text().startswith(
        "# synthetic: aggregates across tasks\n\nNo task column has 13 finished draws of every routine yet.")


def _synthetic_sweep(out, values):
    """A finished grid-task sweep written straight to plan.json and trials.csv."""
    out.mkdir()
    trials, rows = [], []
    for (task, routine), finals in values.items():
        for draw, final in enumerate(finals):
            trial = Trial(task, routine, draw, {"lr": 0.001 * (draw + 1), "seed": draw}, ("lr", "seed"))
            trials.append(trial.to_json())
            for step, reward in ((1000, final - 0.5), (2000, final - 0.2), (3000, final)):
                rows.append({"task": task, "routine": routine, "trial_id": trial.trial_id, "draw": draw, "seed": draw,
                             "lr": trial.params["lr"], "step": step, "reward": reward})
    (out / "plan.json").write_text(json.dumps({"name": "synthetic", "trainer": "grid", "grid": [], "trials": trials}))
    with open(out / "trials.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def test_table_plots_and_aggregates_of_a_synthetic_sweep(tmp_path):
    rng = np.random.default_rng(0)
    values = {("poisoned_doors", "advisor"): rng.uniform(0.5, 1.0, 12).round(3),
              ("poisoned_doors", "bc"): rng.uniform(-0.7, 0.0, 12).round(3),
              ("poisoned_doors", "ppo"): np.zeros(12),
              ("lc", "advisor"): rng.uniform(0.0, 0.3, 12).round(3),
              ("lc", "bc"): rng.uniform(0.0, 0.4, 12).round(3),
              ("lc", "ppo"): np.r_[np.zeros(11), 0.05]}
    out = tmp_path / "sweep"
    _synthetic_sweep(out, values)
    paths = report(out, m=10, reps=200, seed=1)
    assert [p.name for p in paths] == ["table.md", "table.csv", "expected_max_vs_steps.png",
                                       "expected_max_vs_budget.png", "aggregates.md"]
    table = (out / "table.md").read_text().splitlines()
    assert table[2] == "| routine | PD (ours) | paper | LC (ours) | paper |"
    cells = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[1:] for line in table[4:7]}
    for (task, routine), finals in values.items():
        label = {"advisor": "ADV (`advisor`)", "bc": "BC (`bc`)", "ppo": "PPO (`ppo`)"}[routine]
        column = 0 if task == "poisoned_doors" else 2
        assert cells[label][column].strip("* ").startswith(f"{brute_expected_max(finals, 10):.2f}")
        assert cells[label][column + 1].strip(" |") == f"{TABLE_A5[task][routine]:g}"
    best_lc = max(("advisor", "bc", "ppo"), key=lambda r: brute_expected_max(values[("lc", r)], 10))
    assert [c[2].startswith("**") for c in cells.values()] == [r == best_lc for r in ("ppo", "bc", "advisor")]
    assert cells["ADV (`advisor`)"][0].startswith("**")
    with open(out / "table.csv", newline="") as f:  # the same cells, with the bands the table prints
        csv_rows = {(r["column"], r["routine"]): r for r in csv.DictReader(f)}
    for (task, routine), finals in values.items():
        row = csv_rows[(task, routine)]
        band = bootstrap_expected_max(finals, 10, 200, 1)
        assert float(row["expected_max"]) == pytest.approx(brute_expected_max(finals, 10))
        assert (float(row["band_low"]), float(row["band_high"])) == pytest.approx(band)
        assert row["paper_in_band"] == str(band.low - 0.005 <= TABLE_A5[task][routine] <= band.high + 0.005)
        column = 0 if task == "poisoned_doors" else 2
        label = {"advisor": "ADV (`advisor`)", "bc": "BC (`bc`)", "ppo": "PPO (`ppo`)"}[routine]
        assert f"[{band.low:.2f}, {band.high:.2f}] (n=12)" in cells[label][column]

    _, groups = load_groups(out)
    steps, table_at = groups[0].rewards_at_steps()
    assert steps.tolist() == [1000, 2000, 3000] and table_at.shape == (12, 3)

    aggregates = (out / "aggregates.md").read_text()
    for routine in ("advisor", "bc", "ppo"):  # IQM: the mean of the middle half of all runs x tasks
        scores = np.concatenate([values[("poisoned_doors", routine)], values[("lc", routine)]])
        iqm = scipy.stats.trim_mean(scores, 0.25)
        assert f"| 12 | {iqm:.3f} |" in next(l for l in aggregates.splitlines() if f"(`{routine}`) | 12" in l)
    for other in ("bc", "ppo"):  # P(improvement): the share of (advisor draw, other draw) pairs won, ties half
        per_task = [np.mean([(a > b) + 0.5 * (a == b) for a in values[(t, "advisor")] for b in values[(t, other)]])
                    for t in ("poisoned_doors", "lc")]
        poi = aggregates.split("| ADVISOR over |")[1]
        line = next(l for l in poi.splitlines() if f"(`{other}`)" in l)
        assert f"| {np.mean(per_task):.3f} |" in line
    for name in ("expected_max_vs_steps.png", "expected_max_vs_budget.png"):
        assert (out / name).read_bytes()[:8] == PNG
    # rliable resamples from NumPy's global generator: the report seeds it, so the same seed
    # gives the same intervals, and leaves the caller's global stream where it was
    np.random.seed(7)
    expected_next = np.random.rand()
    np.random.seed(7)
    report(out, m=10, reps=200, seed=1)
    assert (out / "aggregates.md").read_text() == aggregates and np.random.rand() == expected_next


def test_report_errors(tmp_path):
    from coopnav_advisor.experiments.sweep import SweepError

    with pytest.raises(SweepError, match="holds no sweep"):
        report(tmp_path)
    (tmp_path / "plan.json").write_text(json.dumps({"name": "x", "trainer": "grid", "trials": []}))
    with pytest.raises(SweepError, match="has no trials.csv"):
        report(tmp_path)


def test_a_tiny_coopnav_grid_sweep_and_its_report(tmp_path):
    spec = write_coopnav_spec(tmp_path / "coopnav.toml", name="coopnav-tiny", steps=1000, grid="""
        method = ["rl", "advisor"]
        visibility = [0.8, 1.6]
        seed = [0, 1]
    """)
    out = tmp_path / "out"
    result = run_sweep(spec, out, InProcess(), threads=1, echo=lambda s: None)
    assert result.complete and result.ran == 8
    rows = read_trials_csv(out)
    assert list(rows[0])[:8] == ["task", "routine", "trial_id", "draw", "seed", "visibility", "step", "reward"]
    assert {(r["routine"], r["visibility"], r["seed"]) for r in rows} == {
        (m, v, s) for m in ("rl", "advisor") for v in ("0.8", "1.6") for s in ("0", "1")}
    assert sorted({int(r["step"]) for r in rows}) == [0, 500, 1000]
    run_dir = next((out / "runs").glob("coopnav-advisor-*"))
    assert (run_dir / "done.json").is_file()
    paths = report(out, teacher_episodes=20)  # Fig. A.6's report (tests/test_coopnav_fig_a6.py checks it by hand)
    assert [p.name for p in paths] == ["table.md", "table.csv", "panel_vis0.8.png", "panel_vis1.6.png", "fig_a6.png"]
    table = (out / "table.md").read_text()
    finals = [float(r["reward"]) for r in rows if r["routine"] == "advisor" and r["visibility"] == "1.6"
              and r["step"] == "1000"]
    line = next(l for l in table.splitlines() if l.startswith("| 1.6 | ADVISOR (alpha 0.4) |"))
    assert f"| 2 / 2 | {np.mean(finals):.1f} ± {np.std(finals, ddof=1):.1f} (n=2) | n/a |" in line
    assert line.endswith("| -403.5 | - | - |")
    assert (out / "fig_a6.png").read_bytes()[:8] == PNG


def test_several_sweeps_make_one_table(tmp_path, capsys):
    rng = np.random.default_rng(2)
    pd = {("poisoned_doors", r): rng.uniform(-0.7, 1.0, 10).round(3) for r in ("advisor", "bc")}
    lc = {("lc", r): rng.uniform(0.0, 0.4, 10).round(3) for r in ("advisor", "bc")}
    _synthetic_sweep(tmp_path / "pd", pd)
    _synthetic_sweep(tmp_path / "lc", lc)
    dest = tmp_path / "table_a5"
    assert cli.main(["report", str(tmp_path / "pd"), str(tmp_path / "lc"), "--report-dir", str(dest),
                     "--reps", "20"]) == 0
    table = (dest / "table.md").read_text().splitlines()
    assert table[0] == "# synthetic + synthetic"
    assert table[2] == "| routine | PD (ours) | paper | LC (ours) | paper |"
    adv = next(l for l in table if l.startswith("| ADV (`advisor`)")).split(" | ")
    assert adv[1].strip("* ").startswith(f"{brute_expected_max(pd['poisoned_doors', 'advisor'], 10):.2f}")
    assert adv[3].strip("* ").startswith(f"{brute_expected_max(lc['lc', 'advisor'], 10):.2f}")
    assert (dest / "expected_max_vs_steps.png").read_bytes()[:8] == PNG
    # the same routine on the same task in two sweeps is ambiguous; several sweeps need a destination
    _synthetic_sweep(tmp_path / "pd2", pd)
    with pytest.raises(SweepError, match="on poisoned_doors is in both"):
        report([tmp_path / "pd", tmp_path / "pd2"], report_dir=dest)
    with pytest.raises(SweepError, match="needs --report-dir"):
        report([tmp_path / "pd", tmp_path / "lc"])
    with pytest.raises(SystemExit):
        cli.main(["report", str(tmp_path / "pd"), str(tmp_path / "lc")])
    assert "needs --report-dir" in capsys.readouterr().err
