"""The sweep driver on the local process pool: trials.csv, records, status, reruns, failures,
and a driver SIGKILLed mid-sweep then rerun finishing every trial exactly once."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from coopnav_advisor.experiments import cli
from coopnav_advisor.experiments.executors import LocalExecutor, lock_holder, run_trial
from coopnav_advisor.experiments.spec import Trial, load_spec
from coopnav_advisor.experiments.sweep import (
    SweepError, TrialState, _driver_lock, _trial_seconds, format_status, load_records, run_sweep, seconds_to_go,
    sweep_status, untimed_routines,
)
from sweep_helpers import InProcess, events_by_kind, metrics_by_trial, read_trials_csv, write_spec


def test_every_trial_recorded_once_with_its_curve(local_sweep):
    spec_path, out, result = local_sweep
    assert result.complete and result.ran == 4 and not result.failed
    trials = load_spec(spec_path).trials()
    rows = read_trials_csv(out)
    assert list(rows[0]) == ["task", "routine", "trial_id", "draw", "seed", "alpha", "lr", "step", "reward",
                             "mean_episode_length", "success_rate", "wall_time"]
    by_trial = metrics_by_trial(rows)
    assert set(by_trial) == {t.trial_id for t in trials}
    for trial in trials:
        assert [s for s, *_ in by_trial[trial.trial_id]] == [2000, 4000]  # one row per evaluation
        trial_rows = [r for r in rows if r["trial_id"] == trial.trial_id]
        assert {r["routine"] for r in trial_rows} == {trial.routine}
        assert float(trial_rows[0]["lr"]) == trial.params["lr"] and int(trial_rows[0]["seed"]) == trial.params["seed"]
        assert (trial_rows[0]["alpha"] != "") == (trial.routine == "advisor")
        # The run directory's own evaluation is what was recorded.
        eval_csv = (out / "runs" / trial.dir_name / "eval.csv").read_text().splitlines()
        assert [float(line.split(",")[2]) for line in eval_csv[1:]] == [m[1] for m in by_trial[trial.trial_id]]
    records = load_records(out)
    assert len(records) == 4 and len((out / "records.jsonl").read_text().splitlines()) == 4
    assert all(r["config"]["torch_threads"] == 1 and r["config"]["total_steps"] == 4000 for r in records.values())
    assert set(events_by_kind(out, "finish").values()) == {1}


def test_rerun_runs_nothing_and_extending_draws_keeps_the_old_trials(local_sweep, tmp_path):
    spec_path, out, _ = local_sweep
    before = (out / "trials.csv").read_text()
    again = run_sweep(spec_path, out, LocalExecutor(jobs=2), threads=1, echo=lambda s: None)
    assert again.complete and again.ran == 0 and (out / "trials.csv").read_text() == before
    # A copy of the sweep with one more draw trains only the two new trials.
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    bigger = write_spec(tmp_path / "bigger.toml", draws=3)
    messages = []
    result = run_sweep(bigger, copy, InProcess(), threads=1, echo=messages.append)
    assert result.ran == 2 and result.done == 6
    assert "differs from" in messages[0]
    assert set(events_by_kind(copy, "finish").values()) == {1} and len(events_by_kind(copy, "finish")) == 6


def _as_drawn_elsewhere(record, nudge):
    """``record`` as another machine would have written it: lr moved by ``nudge`` (relative), and
    so a different trial id."""
    from coopnav_advisor.experiments.spec import Trial

    params = {**record["params"], "lr": record["params"]["lr"] * (1 + nudge)}
    trial = Trial(record["task"], record["routine"], record["draw"], params, tuple(record["varied"]))
    return {**record, "params": params, "trial_id": trial.trial_id}


def test_a_sweep_moved_to_a_machine_that_draws_the_last_bit_differently_keeps_its_trials(local_sweep, tmp_path):
    import shutil

    spec_path, out, _ = local_sweep
    moved = tmp_path / "moved"
    shutil.copytree(out, moved, ignore=shutil.ignore_patterns("runs"))  # a new machine has no run dirs
    planned = {t.trial_id for t in load_spec(spec_path).trials()}
    lines = [_as_drawn_elsewhere(json.loads(line), 2e-16) for line in (moved / "records.jsonl").read_text().splitlines()]
    assert not {r["trial_id"] for r in lines} & planned
    (moved / "records.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    messages = []
    result = run_sweep(spec_path, moved, InProcess(), threads=1, echo=messages.append)
    assert result.complete and result.ran == 0
    assert any("4 finished trials kept" in m for m in messages)
    rewritten = [json.loads(line) for line in (moved / "records.jsonl").read_text().splitlines()]
    assert {r["trial_id"] for r in rewritten} == planned
    assert {r["adopted_from"] for r in rewritten} == {r["trial_id"] for r in lines}
    assert (moved / "trials.csv").read_text() == (out / "trials.csv").read_text()


def test_records_with_a_really_different_draw_are_not_adopted(local_sweep):
    from coopnav_advisor.experiments.sweep import adopt_records

    spec_path, out, _ = local_sweep
    trials = load_spec(spec_path).trials()
    for nudge, kept in [(1e-6, 0), (-3e-16, 4)]:
        records = {r["trial_id"]: r for r in map(lambda r: _as_drawn_elsewhere(r, nudge), load_records(out).values())}
        assert len(adopt_records(trials, records)) == kept
    # Two records of one planned trial: the first takes it, as the first record of an id wins.
    record = next(iter(load_records(out).values()))
    twins = [_as_drawn_elsewhere(record, 2e-16), _as_drawn_elsewhere(record, 4e-16)]
    assert len({t["trial_id"] for t in twins}) == 2
    adopted = adopt_records(trials, {t["trial_id"]: t for t in twins})
    assert list(adopted) == [twins[0]["trial_id"]]


def test_status_of_a_finished_sweep_and_the_cli(local_sweep, capsys):
    _, out, _ = local_sweep
    assert {s.state for s in sweep_status(out)} == {"done"}
    text = format_status(out)
    assert "tiny: 4 trials: 4 done, 0 running, 0 failed, 0 to do" in text and "100.0%" in text
    assert cli.main(["status", str(out)]) == 0
    assert "4 done" in capsys.readouterr().out


def test_status_into_a_pipe_closed_early_says_nothing(local_sweep):
    _, out, _ = local_sweep
    status = subprocess.Popen([sys.executable, "-m", "coopnav_advisor.experiments", "status", str(out)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    status.stdout.close()  # before the CLI has imported anything, let alone written
    assert status.wait(timeout=120) == 0
    assert status.stderr.read() == b""


def test_status_shows_running_failed_and_to_do(tmp_path):
    from coopnav_advisor.experiments.executors import _trial_lock

    spec = write_spec(tmp_path / "spec.toml")
    out = tmp_path / "out"
    trials = load_spec(spec).trials()

    class Scripted:  # records trial 0, fails trial 1, leaves the rest
        jobs = 1

        def describe(self):
            return "a scripted executor"

        def run(self, todo, runs_root, threads):
            yield todo[0], run_trial(todo[0], runs_root, threads)
            yield todo[1], ValueError("lr too large\nsecond line")

    result = run_sweep(spec, out, Scripted(), threads=1, echo=lambda s: None)
    assert result.done == 1 and list(result.failed.values()) == ["ValueError: lr too large"]
    runs = out / "runs"
    partial = runs / trials[2].dir_name
    partial.mkdir(parents=True)
    (partial / "config.json").write_text(json.dumps({"total_steps": 4000}))
    (partial / "metrics.csv").write_text("step,wall_time\n2000,1.0\n")
    with _trial_lock(runs / ".locks" / f"{trials[2].trial_id}.lock"):  # as a worker holds it
        assert lock_holder(runs, trials[2].trial_id).endswith(str(os.getpid()))
        states = {s.trial.trial_id: s for s in sweep_status(out)}
        assert [states[t.trial_id].state for t in trials] == ["done", "failed", "running", "to do"]
        assert (states[trials[2].trial_id].step, states[trials[2].trial_id].budget) == (2000, 4000)
        text = format_status(out)
    assert "1 done, 1 running, 1 failed, 1 to do" in text
    assert f"running {trials[2].dir_name} [##########..........] 2,000/4,000 steps (pid {os.getpid()}" in text
    assert f"failed  {trials[1].dir_name}: ValueError: lr too large" in text
    assert "[" + "#" * 11 + "." * 19 + "]  37.5%" in text  # 1 done + half of one, of 4
    assert "to go: about " in text and "trials at a time" not in text  # one running
    assert lock_holder(runs, trials[2].trial_id) is None
    # The next run tries the failed and unfinished trials again.
    again = run_sweep(spec, out, InProcess(), threads=1, echo=lambda s: None)
    assert again.complete and again.ran == 3
    assert {s.state for s in sweep_status(out)} == {"done"}


def test_time_to_go_takes_each_routines_median_and_the_share_of_steps_left():
    def state(routine, kind, seconds=0.0, step=0):
        return TrialState(Trial("wc", routine, 0, {"lr": 1e-3}), kind, step, 100, seconds=seconds)

    assert seconds_to_go([state("ppo", "to do")]) is None  # nothing done, nothing to go by
    states = [state("ppo", "done", 100.0), state("ppo", "done", 120.0), state("ppo", "done", 900.0),  # median 120
              state("bc", "done", 10.0),
              state("ppo", "to do"), state("ppo", "running", step=25), state("bc", "failed"),
              state("gail", "to do")]  # no gail done yet: the median of all done trials (110)
    assert seconds_to_go(states) == pytest.approx(120 + 0.75 * 120 + 10 + 110)
    assert untimed_routines(states) == ["gail"]  # the status names it: its cost is a guess
    assert seconds_to_go(states[:4]) == 0.0 and untimed_routines(states[:4]) == []
    # A routine none of whose trials is done goes by the pace of its started ones: 200 s for a
    # fifth of its steps is 1000 s a trial; a trial killed with no clock read says nothing.
    started = [state("gail", "running", seconds=200.0, step=20), state("gail", "to do", step=50)]
    assert seconds_to_go(states[:4] + started + [state("gail", "to do")]) == pytest.approx(800 + 500 + 1000)
    assert untimed_routines(states[:4] + started) == []
    assert untimed_routines([state("ppo", "to do")]) == ["ppo"]  # nothing done at all
    # A resumed trial's record times only its last run; its curve's clock counts the earlier runs too.
    resumed = {"wall_time": 60.0, "curve": [{"step": 500, "wall_time": 400.0}, {"step": 1000, "wall_time": 850.0}]}
    assert _trial_seconds(resumed) == 850.0 and _trial_seconds({"wall_time": 60.0, "curve": []}) == 60.0


def test_one_driver_per_directory(tmp_path):
    spec = write_spec(tmp_path / "spec.toml")
    out = tmp_path / "out"
    out.mkdir()
    with _driver_lock(out):
        with pytest.raises(SweepError, match="another advisor-sweep run is driving"):
            run_sweep(spec, out, LocalExecutor(jobs=1), echo=lambda s: None)


def test_a_record_cut_short_by_a_kill_is_dropped(tmp_path):
    from coopnav_advisor.experiments.sweep import _append_jsonl

    out = tmp_path
    _append_jsonl(out / "records.jsonl", {"trial_id": "a"})
    with open(out / "records.jsonl", "a") as f:
        f.write('{"trial_id": "b", "cur')
    assert set(load_records(out)) == {"a"}
    assert set(load_records(out, repair=True)) == {"a"}
    _append_jsonl(out / "records.jsonl", {"trial_id": "c"})
    assert set(load_records(out)) == {"a", "c"}


def _wait_for(condition, timeout, what):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if condition():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def test_driver_sigkilled_mid_sweep_then_rerun_finishes_every_trial_once(tmp_path):
    spec = write_spec(tmp_path / "spec.toml", routines=("advisor", "bc", "ppo"), draws=1, total_steps=8000,
                      eval_every=4000)
    out = tmp_path / "out"
    driver = subprocess.Popen([sys.executable, "-m", "coopnav_advisor.experiments", "run", str(spec), "--out",
                               str(out), "--jobs", "2", "--threads", "1"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        def recorded_one_and_running_more():
            states = sweep_status(out) if (out / "plan.json").is_file() else []
            return any(s.state == "done" for s in states) and any(s.state == "running" and s.step for s in states)

        _wait_for(recorded_one_and_running_more, 600, "a recorded trial and a running one")
    finally:
        driver.send_signal(signal.SIGKILL)
        driver.wait()
    killed_at = time.time()
    # Its pool workers die with it (PR_SET_PDEATHSIG): no trial stays locked by an orphan.
    trials = load_spec(spec).trials()
    _wait_for(lambda: all(lock_holder(out / "runs", t.trial_id) is None for t in trials), 120, "orphans to die")
    first = load_records(out)
    assert 1 <= len(first) < len(trials)

    result = run_sweep(spec, out, InProcess(), threads=1, echo=lambda s: None)  # the same driver, rerun
    assert result.complete and result.ran == len(trials) - len(first)
    records_lines = (out / "records.jsonl").read_text().splitlines()
    assert sorted(json.loads(line)["trial_id"] for line in records_lines) == sorted(t.trial_id for t in trials)
    rows = read_trials_csv(out)
    assert sorted(r["trial_id"] for r in rows) == sorted(t.trial_id for t in trials for _ in range(2))
    finished = events_by_kind(out, "finish")
    read_back = events_by_kind(out, "read")
    for trial in trials:  # trained to the end exactly once: by the first driver or by the rerun
        assert finished[trial.trial_id] + (trial.trial_id in read_back) >= 1
        assert finished[trial.trial_id] == 1, trial.dir_name
    starts = events_by_kind(out, "start")
    assert all(starts[t] == 1 for t in first)  # recorded before the kill: never started again
    assert any(starts[t.trial_id] == 2 for t in trials)  # the ones killed mid-run started again
    from coopnav_advisor.experiments.executors import read_events

    orphans = [e for e in read_events(out / "runs") if e["event"] == "finish" and e["time"] > killed_at
               and e["pid"] not in {r["pid"] for r in read_events(out / "runs") if r["time"] > killed_at
                                    and r["event"] == "start"}]
    assert not orphans  # nothing of the first driver's kept going after it was killed


def test_a_pool_worker_killed_mid_trial_is_retried_and_recorded_once(tmp_path):
    spec = write_spec(tmp_path / "spec.toml", routines=("bc",), draws=1, total_steps=8000, eval_every=4000)
    out = tmp_path / "out"
    trials = load_spec(spec).trials()
    result = {}
    thread = threading.Thread(target=lambda: result.update(run=run_sweep(
        spec, out, LocalExecutor(jobs=1), threads=1, echo=lambda s: None)))
    thread.start()
    victim = trials[0]
    _wait_for(lambda: lock_holder(out / "runs", victim.trial_id) is not None
              and (out / "runs" / victim.dir_name / "metrics.csv").is_file(), 600, "the trial to start training")
    pid = int(lock_holder(out / "runs", victim.trial_id).split()[-1])
    assert pid != os.getpid()
    os.kill(pid, signal.SIGKILL)  # a pool worker this test's sweep started
    thread.join(300)
    run = result["run"]
    assert run.complete and not run.failed
    assert events_by_kind(out, "start")[victim.trial_id] == 2
    assert set(events_by_kind(out, "finish").values()) == {1}
    assert sorted(r["trial_id"] for r in read_trials_csv(out)) == sorted(t.trial_id for t in trials for _ in range(2))


def test_cli_dry_run_and_errors(tmp_path, capsys):
    spec = write_spec(tmp_path / "spec.toml", draws=5)
    assert cli.main(["run", str(spec), "--out", str(tmp_path / "out"), "--dry-run", "true"]) == 0
    assert "tiny: 10 trials (1 task(s) x 2 routine(s) x 5 draws)" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "b"\ntask = "poisoned_doors"\nroutines = ["nope"]\n')
    with pytest.raises(SystemExit) as exit_:
        cli.main(["run", str(bad), "--out", str(tmp_path / "out")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "routines: unknown routine 'nope'" in err
    with pytest.raises(SystemExit):
        cli.main(["status", str(tmp_path / "nothing")])
    assert "holds no sweep" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["run", str(spec)])
    assert "the following arguments are required: --out" in capsys.readouterr().err


def test_only_a_last_line_cut_short_is_forgiven(tmp_path):
    from coopnav_advisor.experiments.executors import parse_jsonl

    assert parse_jsonl('{"a": 1}\n{"b": 2', tmp_path / "f") == [{"a": 1}]
    with pytest.raises(ValueError, match="line 1 is not valid JSON"):
        parse_jsonl('{"a": 1\n{"b": 2}\n', tmp_path / "f")


def test_status_budget_of_a_trial_left_to_the_task_default(tmp_path):
    from coopnav_advisor.experiments.spec import Trial
    from coopnav_advisor.experiments.sweep import _progress

    # No total_steps in the trial and no config.json yet: the budget is the task's default.
    lighthouse = Trial(task="lighthouse", routine="bc", draw=0, params={"seed": 3})
    assert _progress(lighthouse, tmp_path / "not-started") == (0, 300_000)
    doors = Trial(task="poisoned_doors", routine="ppo", draw=0, params={"seed": 3, "total_steps": 1234})
    assert _progress(doors, tmp_path / "not-started") == (0, 1234)


def test_a_checkpoint_cut_short_before_its_card_is_not_resumed(tmp_path):
    from coopnav_advisor.experiments.tasks import trainer_for

    for task, name in (("poisoned_doors", "checkpoints/last.pt"), ("coopnav", "checkpoint.pt")):
        trainer, run_dir = trainer_for(task), tmp_path / task
        (run_dir / name).parent.mkdir(parents=True)
        (run_dir / name).write_bytes(b"tensors")  # killed after the tensors, before the card
        assert trainer.checkpoint_file == name and not trainer.resumable(run_dir)
        (run_dir / name).with_suffix(".json").write_text("{}")
        assert trainer.resumable(run_dir)
