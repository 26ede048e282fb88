"""Compiled loops for the recurrences of ``coopnav_advisor.ppo.recurrence``, built on first use.

``masked_lstm`` and ``masked_gru`` run a Python loop of a dozen small tensor operations per time
step; on a PPO minibatch (10-40 rows) each operation costs more in dispatch and allocation than
in arithmetic. ``recurrence_kernels.cpp`` runs the same equations with one matrix product and one
or two fused, vectorised passes per step: 1.3-2.2x faster per recurrence, forward and backward,
and 1.4-1.6x per PPO update on this project's 2-core machines (``benchmarks/recurrence_speed.py``).
The Python loops stay as the reference and the fallback.

The extension is compiled with ``torch.utils.cpp_extension`` the first time a recurrence runs
(about a minute, once per machine, source and torch version) into
``$TORCH_EXTENSIONS_DIR/<name>/`` (default ``~/.cache/torch_extensions``). It needs a C++
compiler and ninja (a dependency of this package), and a CPU with AVX2 (the vector code is
written for it). Where any of these is missing the recurrences run the Python loops, after one
warning. Processes that start together (a sweep's pool, Ray workers) build it once: the first
takes an exclusive ``flock`` on the build directory, which the kernel releases if it dies, and
the library appears under its final name only once it is complete.

``COOPNAV_ADVISOR_KERNELS=0`` in the environment (read at the first recurrence of a process)
turns the compiled loops off; ``python_loops()`` does so inside a ``with`` block (the tests and
benchmarks compare the two).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
import warnings
from pathlib import Path
from types import ModuleType

import torch

__all__ = ["compiled", "python_loops", "build"]

SOURCE = Path(__file__).with_name("recurrence_kernels.cpp")
# -mavx2/-mfma let the compiler emit AVX2; the CPU_CAPABILITY defines select ATen's AVX2
# specialisation of Vectorized<T> (SLEEF's 8-wide exp and tanh) instead of its scalar fallback
_FLAGS = ["-O3", "-mavx2", "-mfma", "-DCPU_CAPABILITY_AVX2", "-DCPU_CAPABILITY=AVX2"]


def _build_name() -> str:
    """The build's name: a hash of the source, the flags and torch's version, so that no build
    is ever reused for another of them."""
    key = SOURCE.read_bytes() + " ".join([*_FLAGS, torch.__version__]).encode()
    return f"coopnav_recurrence_{hashlib.sha1(key).hexdigest()[:10]}"


def _import(name: str, library: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, library)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@functools.lru_cache(maxsize=1)
def build() -> ModuleType:
    """The compiled extension, compiled first if this machine has no build of this source.
    Raises when it cannot be built or this CPU lacks AVX2."""
    if torch.backends.cpu.get_cpu_capability() not in ("AVX2", "AVX512"):
        raise RuntimeError(f"the recurrence kernels need AVX2; this CPU offers "
                           f"{torch.backends.cpu.get_cpu_capability()}")
    name = _build_name()
    root = Path(os.environ.get("TORCH_EXTENSIONS_DIR") or Path.home() / ".cache" / "torch_extensions")
    build_dir = root / name
    build_dir.mkdir(parents=True, exist_ok=True)
    library = build_dir / f"{name}.so"
    with open(build_dir / "build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # held until this block ends, or this process dies
        if library.exists():
            return _import(name, library)
        from torch.utils import cpp_extension

        _put_ninja_on_path()
        print("coopnav_advisor: compiling the recurrence kernels (once per machine, about a minute)",
              file=sys.stderr, flush=True)
        staging = Path(tempfile.mkdtemp(dir=build_dir))  # a killed build leaves only this behind
        try:
            module = cpp_extension.load(name=name, sources=[str(SOURCE)], extra_cflags=_FLAGS,
                                        build_directory=str(staging), verbose=False)
            os.replace(staging / f"{name}.so", library)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return module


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


_forced_off = 0  # how many python_loops() blocks are open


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
