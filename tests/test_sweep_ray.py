"""The Ray executor, on loopback only: a local instance gives the same trials and metrics as the
local pool; a Ray worker killed mid-trial is retried and recorded once; a trial's own error comes
back as itself; ``--ray ADDRESS`` joins a head started with ``ray start --head``.

Every Ray process here is started by these tests and stopped by them, by pid (never ``ray stop``,
which would stop every Ray instance on the machine).
"""

import os

# Before Ray is imported: keep its services on 127.0.0.1 (it otherwise binds to the machine's
# network address; read once, at import).
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"

import secrets  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import pytest  # noqa: E402
import ray  # noqa: E402

from coopnav_advisor.experiments import cli  # noqa: E402
from coopnav_advisor.experiments.executors import RayExecutor, lock_holder  # noqa: E402
from coopnav_advisor.experiments.spec import Trial, load_spec  # noqa: E402
from coopnav_advisor.experiments.sweep import run_sweep  # noqa: E402
from sweep_helpers import events_by_kind, metrics_by_trial, read_trials_csv, write_spec  # noqa: E402


def descendants(root: int) -> list[int]:
    """``root`` and every process below it (read from /proc), to stop exactly what a test started."""
    children: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(name))
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo += children.get(pid, [])
    return found


def ray_processes_below_us() -> list[int]:
    pids = []
    for pid in descendants(os.getpid())[1:]:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().decode(errors="replace")
        except OSError:
            continue
        if "ray" in cmd and "pytest" not in cmd:
            pids.append(pid)
    return pids


def test_a_local_ray_instance_gives_the_same_trials_and_metrics_as_the_pool(local_sweep, tmp_path):
    spec, local_out, _ = local_sweep
    out = tmp_path / "ray"
    assert not ray.is_initialized()
    assert cli.main(["run", str(spec), "--out", str(out), "--ray", "--jobs", "2", "--threads", "1"]) == 0
    assert not ray.is_initialized()  # the sweep's own instance is stopped at the end
    local_rows, ray_rows = read_trials_csv(local_out), read_trials_csv(out)
    assert metrics_by_trial(ray_rows) == metrics_by_trial(local_rows)  # same trials, same metrics
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]  # noqa: E731
    assert strip(ray_rows) == strip(local_rows)
    assert set(events_by_kind(out, "finish").values()) == {1} and len(events_by_kind(out, "finish")) == 4
    deadline = time.time() + 120  # a hang guard
    while ray_processes_below_us() and time.time() < deadline:
        time.sleep(0.5)
    assert not ray_processes_below_us()


@pytest.fixture
def ray_head(tmp_path):
    """``ray start --head`` on 127.0.0.1 with its own token file; stopped (by pid) afterwards."""
    token = tmp_path / "ray_token"
    token.write_text(secrets.token_hex(32))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_AUTH_TOKEN_PATH=str(token))
    log = open(tmp_path / "head.log", "w")
    head = subprocess.Popen(["ray", "start", "--head", "--block", f"--port={port}", "--node-ip-address=127.0.0.1",
                             "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats"],
                            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.time() + 600  # a hang guard, generous for a loaded machine
        while "Ray runtime started" not in (tmp_path / "head.log").read_text():
            assert head.poll() is None and time.time() < deadline, (tmp_path / "head.log").read_text()
            time.sleep(0.5)
        yield f"127.0.0.1:{port}", token
    finally:
        pids = descendants(head.pid)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for pid in pids:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            time.sleep(2)
        head.wait(30)
        log.close()


def test_joining_a_head_started_with_ray_start(ray_head, local_sweep, tmp_path):
    address, token = ray_head
    spec, local_out, _ = local_sweep
    command = [sys.executable, "-m", "coopnav_advisor.experiments", "run", str(spec), "--out", str(tmp_path / "joined"),
               "--ray", address]
    env = {k: v for k, v in os.environ.items() if k != "RAY_AUTH_TOKEN_PATH"}
    # Without the head's token (this machine's default token is another one): a clear error.
    denied = subprocess.run(command, env={**env, "RAY_AUTH_TOKEN_PATH": str(tmp_path / "other_token")},
                            capture_output=True, text=True, timeout=300)
    assert denied.returncode == 2
    assert f"could not join the Ray cluster at {address}" in denied.stderr and "RAY_AUTH_TOKEN_PATH" in denied.stderr
    # With it, as a user joining a cluster: the same trials and metrics as the local pool.
    joined = subprocess.run(command, env={**env, "RAY_AUTH_TOKEN_PATH": str(token)}, capture_output=True, text=True,
                            timeout=300)
    assert joined.returncode == 0, joined.stderr[-2000:]
    assert f"on the Ray cluster at {address}" in joined.stdout
    assert metrics_by_trial(read_trials_csv(tmp_path / "joined")) == metrics_by_trial(read_trials_csv(local_out))


@pytest.fixture(scope="module")
def ray_instance():
    """One local single-node instance on 127.0.0.1 for the tests below (the executor joins it)."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    try:
        assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
        yield
    finally:
        ray.shutdown()


def test_a_ray_worker_killed_mid_trial_is_retried_and_recorded_once(ray_instance, tmp_path):
    spec = write_spec(tmp_path / "spec.toml", routines=("bc",), draws=2, total_steps=8000, eval_every=4000)
    out = tmp_path / "out"
    trials = load_spec(spec).trials()
    result = {}
    thread = threading.Thread(target=lambda: result.update(run=run_sweep(
        spec, out, RayExecutor(), threads=1, echo=lambda s: None)))
    thread.start()
    victim = trials[0]
    deadline = time.time() + 600  # a hang guard, generous for a loaded machine
    while not (lock_holder(out / "runs", victim.trial_id) and (out / "runs" / victim.dir_name / "metrics.csv").is_file()):
        assert time.time() < deadline, "the trial never started training"
        time.sleep(0.1)
    pid = int(lock_holder(out / "runs", victim.trial_id).split()[-1])
    assert pid in ray_processes_below_us()  # a worker of the instance this module started
    os.kill(pid, signal.SIGKILL)
    thread.join(300)
    run = result["run"]
    assert run.complete and not run.failed
    assert events_by_kind(out, "start")[victim.trial_id] == 2  # retried by Ray
    assert set(events_by_kind(out, "finish").values()) == {1}
    assert sorted(r["trial_id"] for r in read_trials_csv(out)) == sorted(t.trial_id for t in trials for _ in range(2))
    assert len((out / "records.jsonl").read_text().splitlines()) == 2


def test_a_trials_own_error_comes_back_as_itself(ray_instance, tmp_path):
    bad = Trial("poisoned_doors", "bc", 0, {"total_steps": -1})
    [(trial, outcome)] = list(RayExecutor().run([bad], str(tmp_path), 1))
    assert trial == bad and isinstance(outcome, ValueError) and "total_steps must be a positive integer" in str(outcome)
