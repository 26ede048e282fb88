"""Slow learning checks for CoopNav (run with `python -m pytest -m slow`)."""

import csv

import pytest

from coopnav_advisor.cli import train_main


@pytest.mark.slow
def test_advisor_student_learns_quickly_at_visibility_1_6(tmp_path):
    # The paper's headline: ADVISOR does most of its learning within 0.2M steps. A random policy
    # scores about -680 and the teacher acting at visibility 1.6 about -420.
    run = tmp_path / "advisor"
    train_main(["--method", "advisor", "--visibility", "1.6", "--steps", "150000", "--eval-every", "50000",
                "--out", str(run), "--no-progress"])
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[0]["return_mean"]) < -600
    assert float(rows[-1]["return_mean"]) > -440
