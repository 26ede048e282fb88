"""This project's compiled code: C++ extensions built on first use, each with a Python reference.

Four hot spots are written twice, in Python (the reference, and the fallback) and in C++:

- ``"recurrence"`` (``ppo/recurrence_kernels.cpp``): the masked LSTM and GRU loops of
  ``coopnav_advisor.ppo.recurrence``, one matrix product and one or two fused, vectorised passes
  per step (``coopnav_advisor.ppo.kernels`` says more), and the crossing model's acting step
  (``MiniGridActorCritic.step`` without gradient);
- ``"released_expert"`` (``grid/released_expert.cpp``): the released crossing expert's graph and
  search of ``coopnav_advisor.grid.released_expert``, which the crossing tasks query at every step.
- ``"crossing_views"`` (``grid/crossing_views.cpp``): the crossing tasks' egocentric views with
  MiniGrid's occlusion (``BatchedCrossing._views``), computed at every step.
- ``"networks"`` (``networks_kernels.cpp``): the forward and backward passes of the CoopNav actor
  and PIC critic (``coopnav_advisor.actors``, ``coopnav_advisor.critics.compiled``), their
  matrix products with one fused pass between each two of them.

An extension is compiled with ``torch.utils.cpp_extension`` the first time it is used (once per
machine, source and torch version: about a minute for the recurrences, 20 s for the expert) into
``$TORCH_EXTENSIONS_DIR/<name>/`` (default ``~/.cache/torch_extensions``). It needs a C++
compiler and ninja (a dependency of this package); the recurrences also need a CPU with AVX2 (the
vector code is written for it). Where any of these is missing the Python code runs, after one
warning. Processes that start together (a sweep's pool, Ray workers) build it once: the first
takes an exclusive ``flock`` on the build directory, which the kernel releases if it dies, and
the library appears under its final name only once it is complete. ``build_source`` builds
another version of an extension's source the same way, under its own name (the benchmarks time an
earlier commit's against this checkout's).

``COOPNAV_ADVISOR_KERNELS=0`` in the environment (read at an extension's first use in a process)
turns the compiled code off; ``python_loops()`` does so inside a ``with`` block (the tests and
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
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import torch

__all__ = ["compiled", "python_loops", "python_loops_active", "build", "build_source", "EXTENSIONS"]

_HERE = Path(__file__).parent


@dataclass(frozen=True)
class Extension:
    source: Path
    flags: tuple[str, ...]
    needs_avx2: bool
    what: str  # for messages


EXTENSIONS = {
    # -mavx2/-mfma let the compiler emit AVX2; the CPU_CAPABILITY defines select ATen's AVX2
    # specialisation of Vectorized<T> (SLEEF's 8-wide exp and tanh) instead of its scalar fallback
    "recurrence": Extension(_HERE / "ppo" / "recurrence_kernels.cpp",
                            ("-O3", "-mavx2", "-mfma", "-DCPU_CAPABILITY_AVX2", "-DCPU_CAPABILITY=AVX2"),
                            True, "recurrence loops"),
    "released_expert": Extension(_HERE / "grid" / "released_expert.cpp", ("-O3",), False,
                                 "released crossing expert"),
    "crossing_views": Extension(_HERE / "grid" / "crossing_views.cpp", ("-O3",), False, "crossing views"),
    "networks": Extension(_HERE / "networks_kernels.cpp",
                          ("-O3", "-mavx2", "-mfma", "-DCPU_CAPABILITY_AVX2", "-DCPU_CAPABILITY=AVX2"), True,
                          "CoopNav networks"),
}


def _extension(name: str) -> Extension:
    if name not in EXTENSIONS:
        raise ValueError(f"unknown extension {name!r}; allowed: {', '.join(EXTENSIONS)}")
    return EXTENSIONS[name]


def _build_name(name: str, source: bytes) -> str:
    """The build's name: a hash of the source, the flags and torch's version, so that no build
    is ever reused for another of them."""
    key = source + " ".join([*_extension(name).flags, torch.__version__]).encode()
    return f"coopnav_{name}_{hashlib.sha1(key).hexdigest()[:10]}"


def _import(name: str, library: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, library)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@functools.lru_cache(maxsize=None)
def build(extension: str) -> ModuleType:
    """The compiled ``extension`` (a key of ``EXTENSIONS``), compiled first if this machine has no
    build of its source. Raises when it cannot be built (or needs AVX2 and this CPU lacks it)."""
    return _build(extension, _extension(extension).source)


@functools.lru_cache(maxsize=None)
def build_source(extension: str, source: str) -> ModuleType:
    """``extension`` compiled from other source text (an earlier commit's, for a benchmark), with
    this checkout's flags, under its own name; once per machine, as ``build``."""
    name = _build_name(extension, source.encode())
    path = _build_root() / name / "source" / _extension(extension).source.name
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        staged = path.with_suffix(".partial")
        staged.write_text(source)
        os.replace(staged, path)
    return _build(extension, path)


def _build_root() -> Path:
    return Path(os.environ.get("TORCH_EXTENSIONS_DIR") or Path.home() / ".cache" / "torch_extensions")


def _build(extension: str, source: Path) -> ModuleType:
    ext = _extension(extension)
    if ext.needs_avx2 and torch.backends.cpu.get_cpu_capability() not in ("AVX2", "AVX512"):
        raise RuntimeError(f"the compiled {ext.what} need AVX2; this CPU offers {torch.backends.cpu.get_cpu_capability()}")
    name = _build_name(extension, source.read_bytes())
    build_dir = _build_root() / name
    build_dir.mkdir(parents=True, exist_ok=True)
    library = build_dir / f"{name}.so"
    with open(build_dir / "build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # held until this block ends, or this process dies
        if library.exists():
            return _import(name, library)
        from torch.utils import cpp_extension

        _put_ninja_on_path()
        print(f"coopnav_advisor: compiling the {ext.what} (once per machine, up to a minute)",
              file=sys.stderr, flush=True)
        staging = Path(tempfile.mkdtemp(dir=build_dir))  # a killed build leaves only this behind
        try:
            module = cpp_extension.load(name=name, sources=[str(source)], extra_cflags=list(ext.flags),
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


@functools.lru_cache(maxsize=None)
def _available(extension: str) -> ModuleType | None:
    if os.environ.get("COOPNAV_ADVISOR_KERNELS", "1") == "0":
        return None
    try:
        return build(extension)
    except Exception as err:  # no compiler, no ninja, no AVX2: the Python code does the same work
        warnings.warn(f"coopnav_advisor: the compiled {_extension(extension).what} cannot be used ({err}); "
                      "running its Python code, which is slower", RuntimeWarning, stacklevel=3)
        return None


_forced_off = 0  # how many python_loops() blocks are open


def compiled(extension: str) -> ModuleType | None:
    """The compiled ``extension``, or None where the Python code must run (turned off, or unavailable)."""
    return None if _forced_off else _available(extension)


def python_loops_active() -> bool:
    """Whether a ``python_loops()`` block is open."""
    return _forced_off > 0


@contextlib.contextmanager
def python_loops():
    """Run the Python code of every extension inside this block (the reference the C++ matches)."""
    global _forced_off
    _forced_off += 1
    try:
        yield
    finally:
        _forced_off -= 1
