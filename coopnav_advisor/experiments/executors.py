"""Where trials run: a local process pool (the default) or a Ray cluster.

Both run the same function, ``run_unit``, on a unit of trials: one trial (``run_trial``) or,
with ``population`` > 1, up to that many draws of one grid routine trained side by side in one
process (``run_population``, ``coopnav_advisor.ppo.population``; ``population_units`` groups
them). Each worker hands one ``TrialOutcome`` per trial back to the driver,
which alone writes the sweep's records; a trial therefore never appears twice, whichever
worker ran it and however often it was retried. ``run_trial`` is safe to call again on the same
trial at any time:

- it holds an exclusive lock on the trial (``RUNS/.locks/<id>.lock``, an ``flock`` that the
  kernel releases when its process dies), so two workers never train the same run;
- a finished run (the trainer's own done file) is not trained again, only read;
- a killed run resumes from its last checkpoint, or starts over when it never wrote one.

A population holds every one of its trials' locks while it trains, and its trials' run
directories are those of single runs. Every worker appends what it did to ``RUNS/events.log``
(one JSON object a line: start, finish, read), which is how a sweep's history can be checked
after the fact.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import json
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

from coopnav_advisor.experiments.spec import Trial
from coopnav_advisor.experiments.tasks import trainer_for

__all__ = ["TrialOutcome", "run_trial", "run_population", "run_unit", "population_units", "LocalExecutor",
           "RayExecutor", "default_jobs_and_threads",
           "lock_holder", "read_events", "EVENTS_FILE", "LOCKS_DIR"]

EVENTS_FILE = "events.log"
LOCKS_DIR = ".locks"


@dataclass
class TrialOutcome:
    """What a worker hands back: the run's validation curve and resolved config, and how it went."""

    trial_id: str
    curve: list[dict[str, Any]]
    config: dict[str, Any]
    trained: bool  # False: the run had already finished, it was only read
    resumed: bool  # True: continued from a checkpoint
    wall_time: float
    host: str = field(default_factory=socket.gethostname)
    pid: int = field(default_factory=os.getpid)
    population: int = 1  # how many trials trained side by side with this one (wall_time is theirs together)


def default_jobs_and_threads(jobs: int | None = None, threads: int | None = None) -> tuple[int, int]:
    """Jobs and torch threads per job; by default one single-threaded job per core."""
    cores = os.cpu_count() or 1
    jobs = jobs if jobs is not None else max(1, cores // (threads or 1))
    threads = threads if threads is not None else max(1, cores // jobs)
    for name, value in (("jobs", jobs), ("threads", threads)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return jobs, threads


def _log_event(runs_root: Path, event: str, trial: Trial, **extra: Any) -> None:
    line = json.dumps({"time": round(time.time(), 3), "event": event, "trial_id": trial.trial_id,
                       "host": socket.gethostname(), "pid": os.getpid(), **extra})
    with open(runs_root / EVENTS_FILE, "a") as f:  # one short O_APPEND write: lines never interleave
        f.write(line + "\n")


def parse_jsonl(text: str, path: Path) -> list[dict[str, Any]]:
    """The records of a JSON-lines file. Only its last line may be unreadable (cut short by a kill,
    and then skipped); an unreadable line before it is corruption, a ``ValueError`` naming it."""
    lines = text.splitlines()
    out = []
    for number, line in enumerate(lines, 1):
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if number < len(lines):
                raise ValueError(f"{str(path)!r} line {number} is not valid JSON: {line[:80]!r}") from None
    return out


def read_events(runs_root: str | Path) -> list[dict[str, Any]]:
    """Every event in ``RUNS/events.log`` (a last line cut short by a kill is skipped)."""
    path = Path(runs_root) / EVENTS_FILE
    return parse_jsonl(path.read_text(), path) if path.is_file() else []


@contextlib.contextmanager
def _trial_lock(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # waits while another live process holds the trial
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{socket.gethostname()} {os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def lock_holder(runs_root: str | Path, trial_id: str) -> str | None:
    """``"host pid"`` of the process running the trial now, or None when nobody holds it."""
    path = Path(runs_root) / LOCKS_DIR / f"{trial_id}.lock"
    if not path.is_file():
        return None
    fd = os.open(path, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return os.pread(fd, 200, 0).decode(errors="replace").strip() or "?"
        return None
    finally:
        os.close(fd)


def run_trial(trial: Trial, runs_root: str, threads: int = 1) -> TrialOutcome:
    """Train ``trial`` in ``runs_root/<task>-<routine>-<id>`` (or resume, or only read it)."""
    trainer = trainer_for(trial.task)
    root = Path(runs_root)
    root.mkdir(parents=True, exist_ok=True)
    run_dir = root / trial.dir_name
    with _trial_lock(root / LOCKS_DIR / f"{trial.trial_id}.lock"):
        start = time.time()
        trained = resumed = False
        if not trainer.finished(run_dir):
            config = trainer.make_config(trial.task, trial.routine, dict(trial.params), run_dir, threads)
            resumed = trainer.resumable(run_dir)
            if not resumed and run_dir.exists():
                shutil.rmtree(run_dir)  # killed before its first checkpoint: nothing to resume
            _log_event(root, "start", trial, resume=resumed)
            trainer.train(config, run_dir, resume=resumed)
            trained = True
        curve = trainer.curve(run_dir)
        config_json = json.loads((run_dir / "config.json").read_text())
        wall = time.time() - start
        _log_event(root, "finish" if trained else "read", trial, wall_time=round(wall, 2))
    return TrialOutcome(trial.trial_id, curve, config_json, trained, resumed, wall)


def run_population(trials: tuple[Trial, ...], runs_root: str, threads: int = 1) -> list[TrialOutcome]:
    """``run_trial`` for trials of one grid routine at once: the unfinished ones train (or resume)
    as one population; every trial's outcome, in order. Trials whose configs cannot train
    together (``ppo.population.check_population``) run one after another instead; an error
    while the population trains is every one of its trials' error."""
    trainer = trainer_for(trials[0].task)
    root = Path(runs_root)
    root.mkdir(parents=True, exist_ok=True)
    try:
        configs = {t.trial_id: trainer.make_config(t.task, t.routine, dict(t.params), root / t.dir_name, threads)
                   for t in trials}
        trainer.check_population(list(configs.values()))
    except ValueError:
        return [run_trial(trial, runs_root, threads) for trial in trials]
    with contextlib.ExitStack() as locks:
        for trial in sorted(trials, key=lambda t: t.trial_id):  # one order for every worker: no deadlock
            locks.enter_context(_trial_lock(root / LOCKS_DIR / f"{trial.trial_id}.lock"))
        start = time.time()
        todo = [t for t in trials if not trainer.finished(root / t.dir_name)]
        resumed = {}
        for trial in todo:
            run_dir = root / trial.dir_name
            resumed[trial.trial_id] = trainer.resumable(run_dir)
            if not resumed[trial.trial_id] and run_dir.exists():
                shutil.rmtree(run_dir)  # killed before its first checkpoint: nothing to resume
            _log_event(root, "start", trial, resume=resumed[trial.trial_id], population=len(todo))
        if todo:
            trainer.train_population([configs[t.trial_id] for t in todo], resume=any(resumed.values()))
        wall = time.time() - start
        outcomes = []
        for trial in trials:
            run_dir = root / trial.dir_name
            trained = trial.trial_id in resumed
            _log_event(root, "finish" if trained else "read", trial, wall_time=round(wall, 2))
            outcomes.append(TrialOutcome(trial.trial_id, trainer.curve(run_dir),
                                         json.loads((run_dir / "config.json").read_text()), trained,
                                         resumed.get(trial.trial_id, False), wall,
                                         population=len(todo) if trained else 1))
    return outcomes


def run_unit(unit: tuple[Trial, ...], runs_root: str, threads: int = 1) -> list[TrialOutcome]:
    """What one worker runs: one trial, or a population of them."""
    if len(unit) == 1:
        return [run_trial(unit[0], runs_root, threads)]
    return run_population(unit, runs_root, threads)


def population_units(trials: Iterable[Trial], size: int = 1) -> list[tuple[Trial, ...]]:
    """The trials as units of work: populations of up to ``size`` trials that share their task,
    routine and every parameter but the draw fields (seed, lr, alpha, stage split), and a unit of
    its own for each trial that cannot train in a population. Populations come first (they finish
    the most trials per hour), then the single trials, each in the trials' order."""
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise ValueError(f"population must be a positive integer, got {size!r}")
    groups: dict[Any, list[Trial]] = {}
    for index, trial in enumerate(trials):
        trainer = trainer_for(trial.task)
        if size == 1 or not trainer.supports_population(trial.task, trial.routine):
            groups[index] = [trial]
            continue
        shared = {k: v for k, v in trial.params.items() if k not in trainer.draw_fields}
        groups.setdefault((trial.task, trial.routine, json.dumps(shared, sort_keys=True, default=str)), []).append(trial)
    units = [tuple(group[i:i + size]) for group in groups.values() for i in range(0, len(group), size)]
    return sorted(units, key=lambda unit: len(unit) == 1)  # stable: each kind keeps its order


# ---- local process pool ----------------------------------------------------------------------

def _die_with_parent(parent_pid: int) -> None:
    """Pool-worker initializer: on Linux, get SIGKILL when the driver dies (even by SIGKILL), so
    that no orphan keeps training after its driver is gone."""
    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
        if os.getppid() != parent_pid:  # the driver died before prctl took effect
            os._exit(1)


class LocalExecutor:
    """A pool of ``jobs`` worker processes on this machine (each trial with ``threads`` threads).

    A worker that dies (killed, out of memory) breaks the pool; the pool is then made anew and the
    unfinished trials are submitted again. A trial that was running in ``max_retries + 1`` broken
    pools is reported as failed.
    """

    def __init__(self, jobs: int | None = None, max_retries: int = 2):
        self.jobs = default_jobs_and_threads(jobs)[0]
        self.max_retries = max_retries

    def describe(self) -> str:
        return f"a local pool of {self.jobs} job{'s' * (self.jobs > 1)}"

    def run(self, trials: Iterable[Trial], runs_root: str, threads: int,
            population: int = 1) -> Iterator[tuple[Trial, Any]]:
        """Yield ``(trial, TrialOutcome or the exception it raised)`` as trials end (a population's
        trials together, when it ends)."""
        pending = population_units(trials, population)
        attempts: Counter[str] = Counter()
        context = multiprocessing.get_context("spawn")  # no fork of a parent holding torch threads
        while pending:
            since = time.time()
            with ProcessPoolExecutor(min(self.jobs, len(pending)), mp_context=context,
                                     initializer=_die_with_parent, initargs=(os.getpid(),)) as pool:
                futures = {pool.submit(run_unit, unit, runs_root, threads): unit for unit in pending}
                pending = []
                broken = []
                for future in as_completed(futures):
                    unit = futures[future]
                    try:
                        yield from zip(unit, future.result())
                    except BrokenProcessPool:
                        broken.append(unit)
                    except Exception as err:  # the unit's own error: reported, not retried
                        yield from ((trial, err) for trial in unit)
            started = {e["trial_id"] for e in read_events(runs_root) if e["event"] == "start" and e["time"] >= since}
            for unit in broken:
                key = unit[0].trial_id
                attempts[key] += any(t.trial_id in started for t in unit)
                if attempts[key] > self.max_retries:
                    yield from ((trial, RuntimeError(f"its worker died {attempts[key]} times")) for trial in unit)
                else:
                    pending.append(unit)


# ---- Ray -------------------------------------------------------------------------------------

def _import_ray():
    try:
        import ray
    except ImportError as err:
        raise ImportError("--ray needs Ray: pip install -e '.[ray]' (or pip install 'coopnav-advisor[ray]')") from err
    return ray


class RayExecutor:
    """Each trial a Ray task declaring ``threads`` CPUs, retried by Ray when its worker dies.

    ``address`` None starts a local single-node instance for this sweep (stopped at the end),
    bound to 127.0.0.1; ``"auto"`` or ``"HOST:PORT"`` joins a running cluster (``RAY_ADDRESS``
    works too). Joining needs the cluster's token when token authentication is on
    (``RAY_AUTH_TOKEN_PATH``), and coopnav-advisor installed on every node; run directories are
    written on the node that runs the trial, so use a shared file system for ``--out`` if a
    retried trial should resume from its checkpoint on another node.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None, max_retries: int = 3):
        self.address = address if address is not None else os.environ.get("RAY_ADDRESS") or None
        self.num_cpus = num_cpus
        self.max_retries = max_retries

    def describe(self) -> str:
        return f"the Ray cluster at {self.address}" if self.address else "a local Ray instance"

    def _init(self, ray) -> bool:
        if ray.is_initialized():
            return False
        if self.address:
            try:
                ray.init(address=self.address, log_to_driver=False)
            except (ray.exceptions.AuthenticationError, ConnectionError) as err:
                raise ConnectionError(
                    f"could not join the Ray cluster at {self.address}: {str(err).splitlines()[0][:300]} "
                    "(a cluster with token authentication needs its token: RAY_AUTH_TOKEN_PATH=FILE, "
                    "the output of `ray get-auth-token` on its head)") from None
        else:
            # address="local": a new instance, never a cluster that `ray start` left on this machine
            ray.init(address="local", num_cpus=self.num_cpus, include_dashboard=False, log_to_driver=False,
                     _node_ip_address="127.0.0.1")
        return True

    def run(self, trials: Iterable[Trial], runs_root: str, threads: int,
            population: int = 1) -> Iterator[tuple[Trial, Any]]:
        units = population_units(trials, population)
        if not units:
            return
        if not self.address:
            # Keep a local instance on loopback: Ray otherwise binds its services to the
            # machine's network address. Read by Ray when it is imported.
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        ray = _import_ray()
        started = self._init(ray)
        try:
            task = ray.remote(run_unit).options(num_cpus=threads, max_retries=self.max_retries,
                                                retry_exceptions=False)
            refs = {task.remote(unit, str(Path(runs_root).resolve()), threads): unit for unit in units}
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1)
                for ref in ready:
                    unit = refs.pop(ref)
                    try:
                        yield from zip(unit, ray.get(ref))
                    except ray.exceptions.RayTaskError as err:  # the unit's own error
                        cause = err.cause if isinstance(err.cause, BaseException) else err
                        yield from ((trial, cause) for trial in unit)
                    except ray.exceptions.RayError as err:  # worker or node lost, retries used up
                        yield from ((trial, err) for trial in unit)
        finally:
            if started:
                ray.shutdown()
