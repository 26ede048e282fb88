"""The sweep driver: plan the trials of a spec, run the missing ones, record them, report status.

An output directory ``DIR`` of ``advisor-sweep run SPEC --out DIR`` holds:

- ``spec.toml``: the spec as given (the latest run's), and ``plan.json``: its trials;
- ``records.jsonl``: one line per finished trial (its validation curve and resolved config),
  appended by the driver only, after the worker has handed the trial back;
- ``trials.csv``: the flat table the reports read, rewritten (atomically) from the records after
  every trial: one row per trial and evaluation step, with task, routine, trial id, draw,
  environment seed, every varied hyperparameter, step, validation reward and the task's other
  metrics;
- ``failures.jsonl``: the error of each trial that failed (it is tried again on the next run);
- ``runs/``: the run directories (checkpoints; not meant for git), ``runs/events.log``.

The driver can be killed at any time and rerun with the same command: finished trials are in
``records.jsonl`` or, if the driver died before recording them, finished on disk and only read
back; killed trials resume from their last checkpoint.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import io
import json
import math
import os
import statistics
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from coopnav_advisor.checkpoint import atomic_write_bytes, atomic_write_json
from coopnav_advisor.experiments.executors import LocalExecutor, default_jobs_and_threads, lock_holder, parse_jsonl
from coopnav_advisor.experiments.spec import SpecError, Trial, load_spec
from coopnav_advisor.experiments.tasks import trainer_for

__all__ = ["run_sweep", "check_spec", "sweep_status", "format_status", "watch_status", "driver_pid", "load_records",
           "adopt_records",
           "load_plan", "trials_table", "write_trials_csv", "SweepRun", "TrialState", "SweepError", "SpecError",
           "TRIALS_CSV", "RECORDS", "PLAN"]

SPEC_COPY = "spec.toml"
PLAN = "plan.json"
RECORDS = "records.jsonl"
FAILURES = "failures.jsonl"
TRIALS_CSV = "trials.csv"
DRIVER_LOCK = ".driver.lock"
ID_COLUMNS = ["task", "routine", "trial_id", "draw", "seed"]


class SweepError(RuntimeError):
    """The sweep cannot run or report as asked (a clear one-line message)."""


# ---- records ---------------------------------------------------------------------------------

def _read_jsonl(path: Path, repair: bool = False) -> list[dict[str, Any]]:
    """The JSON lines of ``path``. With ``repair``, a last line cut short by a kill is cut off the
    file, so that the next append starts on a line of its own."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    if repair and data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
        with open(path, "r+b") as f:
            f.truncate(len(data))
    try:
        return parse_jsonl(data.decode(), path)
    except ValueError as err:
        raise SweepError(str(err)) from None


def _append_jsonl(path: Path, obj: dict[str, Any]) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(obj, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())


def load_records(out: str | Path, repair: bool = False) -> dict[str, dict[str, Any]]:
    """Finished trials of the sweep in ``out``, by trial id (the first record of an id wins)."""
    records: dict[str, dict[str, Any]] = {}
    for record in _read_jsonl(Path(out) / RECORDS, repair=repair):
        records.setdefault(record["trial_id"], record)
    return records


def _same_params(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Equal, except that two floats may differ in their last few bits."""
    if a.keys() != b.keys():
        return False
    for key, x in a.items():
        y = b[key]
        if isinstance(x, float) and isinstance(y, float):
            if not math.isclose(x, y, rel_tol=1e-12):
                return False
        elif x != y:
            return False
    return True


def adopt_records(trials: list[Trial], records: dict[str, dict[str, Any]]) -> dict[str, str]:
    """Give records whose id no planned trial has the id of the one planned trial they ran.

    A drawn hyperparameter can come out one bit apart on another machine (a different libm or
    NumPy exp), and the trial id is a hash of it, so a sweep moved between machines would train its
    finished trials again. A record is adopted when exactly one planned trial without a record has
    its task, routine and draw, and its params up to such bits. ``records`` is re-keyed in place;
    the returned map is old id -> planned id.
    """
    planned = {t.trial_id for t in trials}
    candidates: dict[tuple[str, str, Any], list[Trial]] = {}
    for trial in trials:
        if trial.trial_id not in records:
            candidates.setdefault((trial.task, trial.routine, trial.draw), []).append(trial)
    adopted: dict[str, str] = {}
    for old_id in [i for i in records if i not in planned]:
        record = records[old_id]
        key = (record.get("task"), record.get("routine"), record.get("draw"))
        matches = [t for t in candidates.get(key, []) if _same_params(dict(t.params), record.get("params", {}))]
        if len(matches) == 1 and matches[0].trial_id not in records:
            new_id = matches[0].trial_id
            records[new_id] = _readdressed(records.pop(old_id), new_id)
            adopted[old_id] = new_id
    return adopted


def _readdressed(record: dict[str, Any], new_id: str) -> dict[str, Any]:
    return {**record, "trial_id": new_id, "adopted_from": record["trial_id"]}


def _rewrite_record_ids(out: Path, adopted: dict[str, str]) -> None:
    lines = []
    for record in _read_jsonl(out / RECORDS):
        if record["trial_id"] in adopted:
            record = _readdressed(record, adopted[record["trial_id"]])
        lines.append(json.dumps(record, sort_keys=True) + "\n")
    atomic_write_bytes(out / RECORDS, "".join(lines).encode())


def load_plan(out: str | Path) -> dict[str, Any]:
    path = Path(out) / PLAN
    if not path.is_file():
        raise SweepError(f"{out} holds no sweep (no {PLAN}); start one with advisor-sweep run SPEC --out {out}")
    plan = json.loads(path.read_text())
    plan["trials"] = [Trial.from_json(t) for t in plan["trials"]]
    return plan


def trials_table(trials: list[Trial], records: dict[str, dict[str, Any]],
                 grid_axes: Iterable[str] = ()) -> tuple[list[str], list[dict[str, Any]]]:
    """Columns and rows of trials.csv for the finished ``trials`` (plan order, then step).

    A varied name that a trial does not set is blank when it is a drawn hyperparameter that the
    trial's routine does not search, and the value in the trial's config when it is one of
    ``grid_axes`` (an axis of another of the spec's grids)."""
    grid_axes = set(grid_axes)
    varied = sorted({name for t in trials for name in t.varied if name != "seed"})
    report_fields = sorted({f for t in trials for f in trainer_for(t.task).report_fields} - set(varied))
    metric_columns: list[str] = []
    rows = []
    for trial in trials:
        record = records.get(trial.trial_id)
        if record is None:
            continue
        config = record["config"]
        head = {"task": trial.task, "routine": trial.routine, "trial_id": trial.trial_id,
                "draw": "" if trial.draw is None else trial.draw, "seed": config.get("seed", "")}
        head.update({k: trial.params.get(k, config.get(k, "") if k in grid_axes else "") for k in varied})
        head.update({k: trial.params.get(k, config.get(k, "")) for k in report_fields})
        for point in record["curve"]:
            for key in point:
                if key not in ("step", "reward") and key not in metric_columns:
                    metric_columns.append(key)
            rows.append({**head, **point})
    return ID_COLUMNS + varied + report_fields + ["step", "reward"] + metric_columns, rows


def write_trials_csv(out: Path, trials: list[Trial], records: dict[str, dict[str, Any]],
                     grid_axes: Iterable[str] = ()) -> Path:
    columns, rows = trials_table(trials, records, grid_axes)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(out / TRIALS_CSV, buffer.getvalue().encode())
    return out / TRIALS_CSV


# ---- run -------------------------------------------------------------------------------------

@dataclass
class SweepRun:
    """What one ``run_sweep`` call did."""

    total: int
    done: int
    ran: int = 0  # trials handed back by workers in this call
    failed: dict[str, str] = field(default_factory=dict)  # trial id -> one-line error

    @property
    def complete(self) -> bool:
        return self.done == self.total


@contextlib.contextmanager
def _driver_lock(out: Path) -> Iterator[None]:
    fd = os.open(out / DRIVER_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 100, 0).decode().strip()
            raise SweepError(f"another advisor-sweep run is driving {out} (pid {holder}); "
                             "wait for it, or stop it first") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


def driver_pid(out: str | Path) -> int | None:
    """The pid of the driver running the sweep in ``out``, or None."""
    path = Path(out) / DRIVER_LOCK
    if not path.is_file():
        return None
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return None
    except BlockingIOError:
        text = os.pread(fd, 100, 0).decode().strip()
        return int(text) if text.isdigit() else -1
    finally:
        os.close(fd)


def _one_line(err: BaseException) -> str:
    text = f"{type(err).__name__}: {err}".strip().splitlines()
    return text[0] if text else type(err).__name__


def run_sweep(spec_path: str | Path, out: str | Path, executor: Any = None, threads: int | None = None,
              echo: Callable[[str], None] = print, population: int = 1) -> SweepRun:
    """Run every trial of the spec that has no record in ``out`` yet; return what happened.

    ``executor``: a ``LocalExecutor`` (default, one job per core) or a ``RayExecutor``.
    ``threads``: torch threads per job (default: the cores divided among the local jobs).
    ``population``: train up to this many draws of one grid routine side by side in one job
    (``coopnav_advisor.ppo.population``; routines it cannot batch run one trial per job).
    """
    if isinstance(population, bool) or not isinstance(population, int) or population < 1:
        raise ValueError(f"population must be a positive integer (1: one trial per job), got {population!r}")
    spec = load_spec(spec_path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    executor = executor or LocalExecutor()
    threads = threads if threads is not None else default_jobs_and_threads(getattr(executor, "jobs", None))[1]
    runs_root = out / "runs"
    trials = spec.trials()
    with _driver_lock(out):
        previous = (out / SPEC_COPY).read_text() if (out / SPEC_COPY).is_file() else None
        text = Path(spec_path).read_text()
        if previous is not None and previous != text:
            echo(f"note: {out / SPEC_COPY} differs from {spec_path}; the sweep now follows {spec_path} "
                 "(trials both share are kept)")
        if Path(spec_path).resolve() != (out / SPEC_COPY).resolve():
            atomic_write_bytes(out / SPEC_COPY, text.encode())
        grid_axes = [k for k in spec.grid if k != "method"]
        atomic_write_json(out / PLAN, {"name": spec.name, "description": spec.description, "trainer": spec.trainer.name,
                                       "runs": "runs", "grid": grid_axes, "trials": [t.to_json() for t in trials]})
        records = load_records(out, repair=True)
        adopted = adopt_records(trials, records)
        if adopted:
            _rewrite_record_ids(out, adopted)
            echo(f"note: {len(adopted)} finished trial{'s' * (len(adopted) > 1)} kept whose hyperparameters "
                 "differ from this plan's only in the last bits (drawn on another machine)")
        _read_jsonl(out / FAILURES, repair=True)
        todo = [t for t in trials if t.trial_id not in records]
        result = SweepRun(total=len(trials), done=len(trials) - len(todo))
        echo(f"{spec.name}: {len(trials)} trials, {result.done} done, {len(todo)} to run on "
             f"{executor.describe()} ({threads} thread{'s' * (threads > 1)} each)")
        write_trials_csv(out, trials, records, grid_axes)
        runs = executor.run(todo, str(runs_root), threads, population) if population > 1 else \
            executor.run(todo, str(runs_root), threads)
        for trial, outcome in runs:
            if isinstance(outcome, BaseException):
                message = _one_line(outcome)
                result.failed[trial.trial_id] = message
                _append_jsonl(out / FAILURES, {"trial_id": trial.trial_id, "time": round(time.time(), 3),
                                               "error": message, "traceback": "".join(
                                                   traceback.format_exception(outcome))[-4000:]})
                echo(f"FAILED {trial.dir_name}: {message}")
                continue
            if trial.trial_id in records:  # handed back twice (cannot happen with one driver)
                continue
            record = {**trial.to_json(), "curve": outcome.curve, "config": outcome.config,
                      "trained": outcome.trained, "resumed": outcome.resumed,
                      "wall_time": round(outcome.wall_time, 2), "population": getattr(outcome, "population", 1),
                      "host": outcome.host, "recorded": round(time.time(), 3)}
            _append_jsonl(out / RECORDS, record)
            records[trial.trial_id] = record
            result.done += 1
            result.ran += 1
            write_trials_csv(out, trials, records, grid_axes)
            final = outcome.curve[-1]["reward"] if outcome.curve else float("nan")
            how = "resumed, " if outcome.resumed else "" if outcome.trained else "already finished, "
            echo(f"[{result.done}/{result.total}] {trial.dir_name}: final reward {final:.3f} "
                 f"({how}{outcome.wall_time:.0f} s)")
    echo(f"{spec.name}: {result.done}/{result.total} done" + (f", {len(result.failed)} failed" if result.failed else "")
         + f"; results in {out / TRIALS_CSV}")
    return result


# ---- status ----------------------------------------------------------------------------------

@dataclass
class TrialState:
    trial: Trial
    state: str  # "done" | "running" | "failed" | "to do"
    step: int = 0  # environment steps reached (running or killed trials)
    budget: int = 0
    note: str = ""  # who runs it, or the failure
    seconds: float = 0.0  # wall time of a done trial (``_trial_seconds``), or of a started one so far


def _progress(trial: Trial, run_dir: Path) -> tuple[int, int]:
    """(steps reached, step budget) of a trial's run directory (0 steps if it has not started)."""
    step, budget, _ = _progress_and_clock(trial, run_dir)
    return step, budget


def _progress_and_clock(trial: Trial, run_dir: Path) -> tuple[int, int, float]:
    """``_progress`` and the run's own clock (``wall_time``, seconds) at its last logged step."""
    trainer = trainer_for(trial.task)
    budget = trial.params.get(trainer.budget_field)
    config_path = run_dir / "config.json"
    if config_path.is_file():
        with contextlib.suppress(ValueError, OSError):
            budget = json.loads(config_path.read_text()).get(trainer.budget_field, budget)
    if budget is None:
        # The field's default may be "the task's default" (None), so ask the resolved config.
        with contextlib.suppress(ValueError, TypeError):
            config = trainer.make_config(trial.task, trial.routine, dict(trial.params), run_dir, threads=1)
            budget = getattr(config, trainer.budget_field)
    if budget is None:
        budget = 0
    step, clock = 0, 0.0
    metrics = run_dir / "metrics.csv"
    if metrics.is_file():
        with contextlib.suppress(OSError, ValueError):
            lines = metrics.read_text().splitlines()
            if len(lines) > 1:
                header, last = lines[0].split(","), lines[-1].split(",")
                step = int(float(last[header.index("step")]))
                clock = float(last[header.index("wall_time")]) if "wall_time" in header else 0.0
    return step, int(budget), clock


def _trial_seconds(record: dict[str, Any]) -> float:
    """A done trial's wall time: the run's own clock at its last evaluation when the curve has it
    (it counts the runs before a resume too; the record's ``wall_time`` is the last run's only)."""
    curve = record.get("curve") or [{}]
    return float(max(record.get("wall_time") or 0.0, curve[-1].get("wall_time") or 0.0))


def sweep_status(out: str | Path) -> list[TrialState]:
    """The state of every planned trial of the sweep in ``out``."""
    out = Path(out)
    plan = load_plan(out)
    runs_root = out / plan.get("runs", "runs")
    records = load_records(out)
    failures = {f["trial_id"]: f for f in _read_jsonl(out / FAILURES)}
    states = []
    for trial in plan["trials"]:
        if trial.trial_id in records:
            states.append(TrialState(trial, "done", seconds=_trial_seconds(records[trial.trial_id])))
            continue
        step, budget, clock = _progress_and_clock(trial, runs_root / trial.dir_name)
        holder = lock_holder(runs_root, trial.trial_id)
        if holder is not None:
            state, note = "running", f"pid {holder.split()[-1]} on {holder.split()[0]}"
        elif trial.trial_id in failures:
            state, note = "failed", failures[trial.trial_id]["error"]
        else:
            state, note = "to do", "killed, will resume" if step else ""
        states.append(TrialState(trial, state, step, budget, note, seconds=clock))
    return states


def _bar(fraction: float, width: int = 30) -> str:
    filled = int(round(max(0.0, min(1.0, fraction)) * width))
    return "[" + "#" * filled + "." * (width - filled) + "]"


def _seconds_per_trial(states: list[TrialState]) -> tuple[dict[str, float], float] | None:
    """Each routine's wall time for a whole trial: the median of its done trials; for a routine
    with none done, the pace of its started ones (their clock over their share of steps done, the
    median). Also the median of all done trials, for routines with neither. None while no trial
    is done."""
    times: dict[str, list[float]] = {}
    for t in states:
        if t.state == "done" and t.seconds > 0:
            times.setdefault(t.trial.routine, []).append(t.seconds)
    if not times:
        return None
    overall = statistics.median(s for v in times.values() for s in v)
    median = {routine: statistics.median(v) for routine, v in times.items()}
    paces: dict[str, list[float]] = {}
    for t in states:
        if t.state != "done" and t.trial.routine not in median and t.step > 0 and t.budget and t.seconds > 0:
            paces.setdefault(t.trial.routine, []).append(t.seconds * t.budget / t.step)
    median.update({routine: statistics.median(v) for routine, v in paces.items()})
    return median, overall


def seconds_to_go(states: list[TrialState]) -> float | None:
    """Trial time the unfinished trials still need, in seconds: each trial's routine's time per
    trial (``_seconds_per_trial``) times the share of its steps still to run. None while no trial
    is done. Routines differ several-fold in cost (a failing policy's evaluation episodes run to
    the step cap; GAIL trains a discriminator beside the policy), hence per routine."""
    timing = _seconds_per_trial(states)
    if timing is None:
        return None
    median, overall = timing
    total = 0.0
    for t in states:
        if t.state != "done":
            left = 1.0 - (t.step / t.budget if t.budget else 0.0)
            total += max(0.0, left) * median.get(t.trial.routine, overall)
    return total


def untimed_routines(states: list[TrialState]) -> list[str]:
    """The routines with trials to go that ``seconds_to_go`` can only count at the median of all
    done trials (none of their trials done or started), in the plan's order."""
    timing = _seconds_per_trial(states)
    timed = timing[0] if timing is not None else {}
    return list(dict.fromkeys(t.trial.routine for t in states if t.state != "done" and t.trial.routine not in timed))


def _duration(seconds: float) -> str:
    if seconds >= 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 60:.0f} min" if seconds >= 60 else f"{seconds:.0f} s"


def format_status(out: str | Path, states: list[TrialState] | None = None, width: int = 30) -> str:
    """A few lines: counts, an overall progress bar, one bar per running trial, the failures."""
    states = sweep_status(out) if states is None else states
    counts = {s: sum(1 for t in states if t.state == s) for s in ("done", "running", "failed", "to do")}
    total = len(states)
    partial = sum(t.step / t.budget for t in states if t.state != "done" and t.budget)
    fraction = (counts["done"] + partial) / total if total else 1.0
    pid = driver_pid(out)
    plan = load_plan(out)
    lines = [f"{plan['name']}: {total} trials: " + ", ".join(f"{n} {s}" for s, n in counts.items()),
             f"{_bar(fraction, width)} {100 * fraction:5.1f}%  "
             + (f"driver running (pid {pid})" if pid else "no driver running")]
    to_go = seconds_to_go(states)
    if to_go:
        at_once = counts["running"]
        lines.append(f"to go: about {_duration(to_go)} of trial time"
                     + (f", {_duration(to_go / at_once)} at {at_once} trials at a time" if at_once > 1 else "")
                     + " (per routine: the median wall time of its done trials, else the pace of its started ones)")
        untimed = untimed_routines(states)
        if untimed:
            lines.append("  not timed yet (counted at the median of all done trials, so the estimate may be off): "
                         + ", ".join(untimed))
    for t in states:
        if t.state == "running":
            frac = t.step / t.budget if t.budget else 0.0
            lines.append(f"  running {t.trial.dir_name} {_bar(frac, 20)} {t.step:,}/{t.budget:,} steps ({t.note})")
    for t in states:
        if t.state == "failed":
            lines.append(f"  failed  {t.trial.dir_name}: {t.note}")
    return "\n".join(lines)


def watch_status(out: str | Path, every: float, echo: Callable[[str], None] = print) -> None:
    """Print the status every ``every`` seconds until no driver is running the sweep."""
    while True:
        echo(format_status(out))
        if driver_pid(out) is None:
            return
        time.sleep(every)


def check_spec(spec_path: str | Path) -> str:
    """One line saying what the spec would run (or raise ``SpecError``)."""
    spec = load_spec(spec_path)
    parts = []
    for grid in spec.grids:
        routines = spec.routines_of(grid)
        points = math.prod(len(v) for k, v in grid.items() if k != "method")
        parts.append(f"{len(spec.tasks)} task(s) x {len(routines)} routine(s)"
                     + (f" x {points} grid points" if points > 1 else "")
                     + (f" x {spec.draws} draws" if spec.draws else ""))
    return f"{spec.name}: {len(spec.trials())} trials ({' + '.join(parts)})"

