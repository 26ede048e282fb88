"""Compiled loops for the recurrences of ``coopnav_advisor.ppo.recurrence``, built on first use.

``masked_lstm`` and ``masked_gru`` run a Python loop of a dozen small tensor operations per time
step; on a PPO minibatch (10-40 rows) each operation costs more in dispatch and allocation than
in arithmetic. ``recurrence_kernels.cpp`` runs the same equations with one matrix product and one
or two fused, vectorised passes per step (about 2x faster on this project's 2-core machines; see
``benchmarks/recurrence_speed.py``). The Python loops stay as the reference and the fallback.

The extension is compiled with ``torch.utils.cpp_extension`` the first time a recurrence runs
(about a minute, once per machine and torch version; torch caches it under
``TORCH_EXTENSIONS_DIR``, by default ``~/.cache/torch_extensions``). It needs a C++ compiler and
ninja (a dependency of this package), and a CPU with AVX2 (the vector code is written for it).
Where any of these is missing the recurrences run the Python loops, after one warning.

``COOPNAV_ADVISOR_KERNELS=0`` in the environment turns the compiled loops off; ``python_loops()``
does so inside a ``with`` block (the tests and benchmarks compare the two).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import os
import sys
import time
import warnings
from pathlib import Path
from types import ModuleType

import torch

__all__ = ["compiled", "python_loops", "build"]

SOURCE = Path(__file__).with_name("recurrence_kernels.cpp")
_FLAGS = ["-O3", "-mavx2", "-mfma", "-DCPU_CAPABILITY_AVX2", "-DCPU_CAPABILITY=AVX2"]
_forced_off = 0


#: a build lock older than this was left by a process killed while compiling
_STALE_LOCK_SECONDS = 600


@functools.lru_cache(maxsize=1)
def build() -> ModuleType:
    """The compiled extension, compiled first if this machine has no build of this source.
    Raises when it cannot be built or this CPU lacks AVX2."""
    if torch.backends.cpu.get_cpu_capability() not in ("AVX2", "AVX512"):
        raise RuntimeError(f"the recurrence kernels need AVX2; this CPU offers "
                           f"{torch.backends.cpu.get_cpu_capability()}")
    from torch.utils import cpp_extension

    # the name carries the source's, the flags' and torch's hash: a build is never reused for another
    key = SOURCE.read_bytes() + " ".join([*_FLAGS, torch.__version__]).encode()
    name = f"coopnav_recurrence_{hashlib.sha1(key).hexdigest()[:10]}"
    build_dir = Path(cpp_extension._get_build_directory(name, False))
    library = build_dir / f"{name}.so"
    if library.exists():
        # loaded directly: torch's ``load`` would take its build lock even to find nothing to do,
        # and a process killed while holding it (a sweep stopped by hand) would hang every later one
        spec = importlib.util.spec_from_file_location(name, library)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    lock = build_dir / "lock"
    if lock.exists() and time.time() - lock.stat().st_mtime > _STALE_LOCK_SECONDS:
        lock.unlink(missing_ok=True)
    _put_ninja_on_path()
    print("coopnav_advisor: compiling the recurrence kernels (once per machine, about a minute)",
          file=sys.stderr, flush=True)
    return cpp_extension.load(name=name, sources=[str(SOURCE)], extra_cflags=_FLAGS, verbose=False)


def _put_ninja_on_path() -> None:
    """torch looks for ``ninja`` on PATH; the pip package's lies beside this interpreter, which
    is not on PATH when the venv is used without being activated."""
    try:
        import ninja
    except ImportError:
        return  # a ninja of the system's, if any
    if ninja.BIN_DIR not in os.environ.get("PATH", "").split(os.pathsep):
        os.environ["PATH"] = ninja.BIN_DIR + os.pathsep + os.environ.get("PATH", "")


@functools.lru_cache(maxsize=1)
def _available() -> ModuleType | None:
    if os.environ.get("COOPNAV_ADVISOR_KERNELS", "1") == "0":
        return None
    try:
        return build()
    except Exception as err:  # no compiler, no ninja, no AVX2: the Python loops do the same work
        warnings.warn(f"coopnav_advisor: the compiled recurrence kernels are unavailable ({err}); "
                      "using the Python loops, which are slower", RuntimeWarning, stacklevel=3)
        return None


def compiled() -> ModuleType | None:
    """The compiled kernels, or None where the Python loops must run (turned off, or unavailable)."""
    return None if _forced_off else _available()


@contextlib.contextmanager
def python_loops():
    """Run the recurrences' Python loops inside this block (the reference the kernels match)."""
    global _forced_off
    _forced_off += 1
    try:
        yield
    finally:
        _forced_off -= 1
