"""The released search's runs, draw by draw: reading its TSV, the committed table, and the
comparison a report writes beside a sweep run at the same draws."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from coopnav_advisor.experiments import cli
from coopnav_advisor.experiments.paper import TABLE_A5
from coopnav_advisor.experiments.released import (RELEASED_DRAWS_CSV, RELEASED_ENVS, RELEASED_EXP_TYPES,
                                                   load_released_draws, read_released_tsv, write_released_draws)
from coopnav_advisor.experiments.space import released_stream
from coopnav_advisor.experiments.spec import Trial
from coopnav_advisor.experiments.stats import bootstrap_expected_max_difference, expected_max

COMMITTED = Path(__file__).resolve().parents[1] / "results" / "table_a5" / RELEASED_DRAWS_CSV
LR, ALPHA, SPLIT = (released_stream(name, 50) for name in ("lr", "alpha", "stage_split"))


def _tsv_row(exp_type, config, rewards, env="WallCrossingCorruptExpertS25N10"):
    steps = [250000 * (k + 1) for k in range(len(rewards))]
    return {"env": env, "exp_type": exp_type, "config_kwargs_str": json.dumps(config), "train_steps": str(steps),
            "reward": str(rewards), "seed": "3"}


def _write_tsv(path, rows):
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]), delimiter="\t")
        writer.writeheader()
        writer.writerows(rows)
    return path


def test_a_released_run_is_matched_to_its_draw_and_checked(tmp_path):
    rows = [_tsv_row("bc_teacher_forcing_then_advisor", {"FIXED_ALPHA": ALPHA[7], "LR": LR[7], "TF_RATIO": SPLIT[7]},
                     [0.01, 0.2]),
            _tsv_row("ppo", {"LR": LR[3]}, [0.0, 0.05, 0.1])]
    runs = read_released_tsv(_write_tsv(tmp_path / "ok.tsv", rows))
    assert [(r.task, r.routine, r.draw) for r in runs] == [("wc_corrupt", "bc_tf1_then_advisor", 7),
                                                           ("wc_corrupt", "ppo", 3)]
    assert runs[0].params == {"alpha": ALPHA[7], "lr": LR[7], "stage_split": SPLIT[7]} and runs[1].final == 0.1
    assert runs[1].steps == (250000, 500000, 750000)
    wrong = [_tsv_row("advisor", {"FIXED_ALPHA": 3.0, "LR": LR[2]}, [0.1])]
    with pytest.raises(ValueError, match="draw 2\\) has alpha 3.0"):
        read_released_tsv(_write_tsv(tmp_path / "wrong.tsv", wrong))
    with pytest.raises(ValueError, match="not in the released lr stream"):
        read_released_tsv(_write_tsv(tmp_path / "lr.tsv", [_tsv_row("ppo", {"LR": 0.123}, [0.1])]))
    table = load_released_draws(write_released_draws(runs, tmp_path / RELEASED_DRAWS_CSV))
    assert table[("wc_corrupt", "ppo")][3] == runs[1] and table[("wc_corrupt", "bc_tf1_then_advisor")][7] == runs[0]


def test_the_committed_released_draws_give_the_papers_table_a5():
    """Every cell of the paper's Table A.5, to its two printed decimals, is the expected max of 10 of
    the 50 released runs' last rewards: the committed table holds the runs behind the paper."""
    table = load_released_draws(COMMITTED)
    assert set(table) == {(task, routine) for task in RELEASED_ENVS for routine in RELEASED_EXP_TYPES}
    for (task, routine), runs in table.items():
        assert sorted(runs) == list(range(50))
        assert expected_max([run.final for run in runs.values()], 10) == pytest.approx(TABLE_A5[task][routine],
                                                                                      abs=0.005 + 1e-9)


def test_paired_difference_interval():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, 25)
    assert bootstrap_expected_max_difference(a, a, 10, 200) == (0.0, 0.0)
    low, high = bootstrap_expected_max_difference(a + 0.3, a, 10, 200)  # a shift moves every maximum by it
    assert low == pytest.approx(0.3) and high == pytest.approx(0.3)
    low, high = bootstrap_expected_max_difference(a, rng.permutation(a), 10, 500)  # same values, other pairing
    assert low < 0 < high
    with pytest.raises(ValueError, match="must pair up, got 25 and 24"):
        bootstrap_expected_max_difference(a, a[:-1], 10)


def test_report_sets_each_draw_beside_the_released_run(tmp_path, capsys):
    ours = np.round(np.linspace(0.0, 0.5, 12), 3)
    theirs = ours[::-1].copy()
    theirs[0] += 0.3
    runs_tsv = _write_tsv(tmp_path / "released.tsv", [_tsv_row("advisor", {"FIXED_ALPHA": ALPHA[k], "LR": LR[k]},
                                                               [0.0, float(theirs[k])]) for k in range(12)])
    released_csv = write_released_draws(read_released_tsv(runs_tsv), tmp_path / RELEASED_DRAWS_CSV)
    out = tmp_path / "sweep"
    out.mkdir()
    trials, rows = [], []
    for draw in range(11):  # one released draw (11) not run here
        trial = Trial("wc_corrupt", "advisor", draw, {"lr": LR[draw], "alpha": ALPHA[draw], "seed": draw}, ("lr",))
        trials.append(trial.to_json())
        rows.append({"task": "wc_corrupt", "routine": "advisor", "trial_id": trial.trial_id, "draw": draw,
                     "seed": draw, "lr": LR[draw], "step": 1000, "reward": ours[draw]})
    (out / "plan.json").write_text(json.dumps({"name": "synthetic", "trainer": "grid", "grid": [], "trials": trials}))
    with open(out / "trials.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)

    assert cli.main(["report", str(out), "--m", "10", "--reps", "50", "--released", str(released_csv)]) == 0
    assert "released_scatter.png" in capsys.readouterr().out
    with open(out / "released_pairs.csv", newline="") as f:
        pairs = list(csv.DictReader(f))
    assert [int(p["draw"]) for p in pairs] == list(range(11))
    assert [float(p["released"]) for p in pairs] == pytest.approx(theirs[:11])
    with open(out / "released_comparison.csv", newline="") as f:
        (row,) = csv.DictReader(f)
    assert int(row["n"]) == 11
    assert float(row["ours"]) == pytest.approx(expected_max(ours[:11], 10))
    assert float(row["released"]) == pytest.approx(expected_max(theirs[:11], 10))
    assert float(row["released_all"]) == pytest.approx(expected_max(theirs, 10))
    assert int(row["ours_higher"]) == np.sum(ours[:11] > theirs[:11] + 0.05)
    assert int(row["released_higher"]) == np.sum(theirs[:11] > ours[:11] + 0.05)
    assert float(row["ci_low"]) <= float(row["difference"]) <= float(row["ci_high"])
    assert "| ADV (`advisor`) | 11 |" in (out / "released_comparison.md").read_text()
    for name in ("released_scatter.png", "released_curves_wc_corrupt.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_mean_gaps_pair_each_evaluation_with_the_released_one_nearest_it():
    from coopnav_advisor.experiments.released import ReleasedRun, mean_gaps
    from coopnav_advisor.experiments.report import Group

    n = 12
    # trial ids that sort unlike their draws, inserted out of draw order: the pairing must go by draw
    order = np.random.default_rng(0).permutation(n)
    ours = {f"t{n - k:02d}": [(150_000, 0.1 * k), (300_000, 0.1 * k + 0.2)] for k in order}
    group = Group("wc_corrupt", "wc_corrupt", "advisor", ours, {f"t{n - k:02d}": int(k) for k in order})
    # the released runs evaluate a rollout later (152k, 302k), as on PoisonedDoors, and end level
    runs = {k: ReleasedRun("wc_corrupt", "advisor", k, {}, (152_000, 302_000), (0.1 * k, 0.1 * k)) for k in range(n)}
    first, last = mean_gaps([group], {("wc_corrupt", "advisor"): runs}, m=10, reps=200)
    assert (first["step"], last["step"], last["n"]) == (150_000, 300_000, n)
    assert first["difference"] == pytest.approx(0.0) and (first["ci_low"], first["ci_high"]) == pytest.approx((0, 0))
    assert last["difference"] == pytest.approx(0.2) and last["ci_low"] == pytest.approx(0.2)  # a shift in every draw
    assert last["ours"] == pytest.approx(0.1 * (n - 1) / 2 + 0.2) and last["released"] == pytest.approx(0.1 * (n - 1) / 2)
    far = {k: ReleasedRun("wc_corrupt", "advisor", k, {}, (200_000, 302_000), (0.0, 0.0)) for k in range(n)}
    assert [row["step"] for row in mean_gaps([group], {("wc_corrupt", "advisor"): far}, m=10, reps=20)] == [300_000]
    assert mean_gaps([group], {("wc_corrupt", "advisor"): runs}, m=13) == []  # fewer than m shared draws


def test_released_is_refused_for_a_sweep_that_is_not_a_grid_random_search(tmp_path):
    from coopnav_advisor.experiments.report import report
    from coopnav_advisor.experiments.sweep import SweepError

    (tmp_path / "plan.json").write_text(json.dumps({"name": "c", "trainer": "coopnav", "trials": []}))
    with pytest.raises(SweepError, match="released compares random-search grid-task sweeps only.*coopnav sweep"):
        report(tmp_path, released=COMMITTED)
