"""Table A.1's report of a 2D-Lighthouse sweep: the near-optimal count against the f^i teacher,
the Wilson interval, the paper's shares, the dispatch from ``advisor-sweep report``, and a real
tiny Lighthouse sweep through the engine."""

import csv
import json

import pytest

from coopnav_advisor.experiments import cli
from coopnav_advisor.experiments.lighthouse_report import load_final_lengths, wilson_interval
from coopnav_advisor.experiments.paper import TABLE_A1
from coopnav_advisor.experiments.report import report
from coopnav_advisor.experiments.spec import Trial
from coopnav_advisor.experiments.sweep import run_sweep
from coopnav_advisor.grid.lighthouse import optimal_mean_episode_length
from sweep_helpers import InProcess, write_lighthouse_spec

PNG = b"\x89PNG\r\n\x1a\n"


def _synthetic_lighthouse_sweep(out, lengths):
    """plan.json and trials.csv of a finished Lighthouse grid: (routine, i) -> final lengths; each
    trial has an earlier, worse evaluation that the report must ignore."""
    out.mkdir()
    trials, rows = [], []
    for (routine, i), finals in lengths.items():
        for seed, final in enumerate(finals):
            trial = Trial("lighthouse", routine, None, {"view_radius": i, "seed": seed}, ("view_radius", "seed"))
            trials.append(trial.to_json())
            for step, length in ((150_000, 999.0), (300_000, final)):
                rows.append({"task": "lighthouse", "routine": routine, "trial_id": trial.trial_id, "draw": "",
                             "seed": seed, "view_radius": i, "step": step, "reward": -length / 100,
                             "mean_episode_length": length, "success_rate": 1.0})
    (out / "plan.json").write_text(json.dumps({"name": "lh", "trainer": "grid", "grid": ["view_radius", "seed"],
                                               "trials": trials}))
    with open(out / "trials.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def test_wilson_interval():
    assert wilson_interval(0, 25)[0] == 0.0 and 0.1 < wilson_interval(0, 25)[1] < 0.15
    assert wilson_interval(25, 25)[1] == 1.0 and 0.85 < wilson_interval(25, 25)[0] < 0.9
    low, high = wilson_interval(13, 25)
    assert low < 13 / 25 < high and high - low < 0.4
    with pytest.raises(ValueError, match="n must be positive"):
        wilson_interval(0, 0)


def test_table_a1_counts_runs_near_the_released_optimum(tmp_path):
    o1, o15 = optimal_mean_episode_length(15, 1), optimal_mean_episode_length(15, 15)
    assert (o1, o15) == (72.0, 30.0)
    # near optimal: below 1.1 x the optimum (the released test); within 5%: below 1.05 x
    lengths = {("advisor", 1): [o1, 1.04 * o1, 1.06 * o1, 1.12 * o1],  # near 3 of 4, within 5% 2 of 4
               ("bc", 1): [1.2 * o1] * 3,                               # neither
               ("advisor", 15): [30.0, 32.9, 33.1],                      # 33 is the bound: near 2 of 3
               ("dagger", 15): [30.0, 30.0]}
    out = tmp_path / "sweep"
    _synthetic_lighthouse_sweep(out, lengths)
    paths = report(out)
    assert [p.name for p in paths] == ["table_a1.md", "table_a1.csv", "episode_lengths.png"]
    assert (out / "episode_lengths.png").read_bytes()[:8] == PNG
    with open(out / "table_a1.csv", newline="") as f:
        rows = {(r["routine"], int(r["i"])): r for r in csv.DictReader(f)}
    expected = {("advisor", 1): (3, 2, 4), ("bc", 1): (0, 0, 3), ("advisor", 15): (2, 1, 3), ("dagger", 15): (2, 2, 2)}
    for key, (near, within, runs) in expected.items():
        row = rows[key]
        assert (int(row["near_optimal"]), int(row["within_5pct"]), int(row["runs"])) == (near, within, runs)
        assert float(row["near_optimal_low"]) <= near / runs <= float(row["near_optimal_high"])
        assert float(row["paper_share"]) == TABLE_A1[key[0]][key[1]]
        assert float(row["optimal_length"]) == optimal_mean_episode_length(15, key[1])
    table = (out / "table_a1.md").read_text()
    near_part, within_part = table.split("## Within 5%")
    assert "| routine | i=1 | i=15 |" in near_part and "| routine | i=1 | i=15 |" in within_part
    line = next(l for l in near_part.splitlines() if l.startswith("| ADV (`advisor`)"))
    assert "0.75 (3/4," in line and "0.67 (2/3," in line and "paper 1" in line
    line = next(l for l in within_part.splitlines() if l.startswith("| ADV (`advisor`)"))
    assert "0.50 (2/4," in line and "0.33 (1/3," in line
    line = next(l for l in near_part.splitlines() if l.startswith("| BC (`bc`)"))
    assert "0.00 (0/3," in line and line.endswith("|  |")  # BC has no i=15 cell


def test_the_gap_case_is_its_own_column_without_a_paper_share(tmp_path):
    out = tmp_path / "sweep"
    out.mkdir()
    trial = Trial("lighthouse", "advisor", None, {"view_radius": 1, "expert_view_radius": 15, "seed": 0},
                  ("view_radius", "expert_view_radius", "seed"))
    (out / "plan.json").write_text(json.dumps({"name": "gap", "trainer": "grid", "trials": [trial.to_json()]}))
    (out / "trials.csv").write_text("task,routine,trial_id,draw,seed,expert_view_radius,view_radius,step,reward,"
                                    f"mean_episode_length\nlighthouse,advisor,{trial.trial_id},,0,15,1,300000,0.5,"
                                    "90.0\n")
    report(out)
    table = (out / "table_a1.md").read_text()
    assert "| routine | i=1, j=15 |" in table and "paper" not in table.splitlines()[4]


def test_a_trials_csv_with_another_task_is_refused(tmp_path):
    out = tmp_path / "sweep"
    _synthetic_lighthouse_sweep(out, {("advisor", 1): [80.0]})
    with open(out / "trials.csv", "a") as f:
        f.write("poisoned_doors,advisor,abc,0,0,1,300000,0.9,2.0,1.0\n")
    with pytest.raises(Exception, match="not lighthouse"):
        load_final_lengths(out)


def test_a_tiny_lighthouse_sweep_reports_table_a1(tmp_path, capsys):
    spec = write_lighthouse_spec(tmp_path / "spec.toml")
    out = tmp_path / "out"
    run_sweep(spec, out, InProcess(), threads=1, echo=lambda s: None)
    assert cli.main(["report", str(out)]) == 0
    with open(out / "table_a1.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {(r["routine"], r["i"], r["j"], r["runs"]) for r in rows} == {
        (m, i, i, "1") for m in ("advisor", "bc") for i in ("1", "3")}
    for r in rows:
        assert float(r["optimal_length"]) == optimal_mean_episode_length(15, int(r["i"]))
