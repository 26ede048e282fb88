import pytest

from coopnav_advisor.experiments.executors import LocalExecutor
from coopnav_advisor.experiments.sweep import run_sweep
from sweep_helpers import write_spec


@pytest.fixture(scope="session")
def local_sweep(tmp_path_factory):
    """2 routines x 2 draws x 4000 PoisonedDoors steps, run once on a local pool of 2 (shared by
    the sweep, Ray and report tests)."""
    root = tmp_path_factory.mktemp("local")
    spec = write_spec(root / "spec.toml")
    out = root / "out"
    result = run_sweep(spec, out, LocalExecutor(jobs=2), threads=1, echo=lambda s: None)
    return spec, out, result
