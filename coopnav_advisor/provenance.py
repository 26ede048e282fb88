"""Where a run came from: the git commit of the code that trained it."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def git_commit(path: str | Path = _PACKAGE_DIR) -> str | None:
    """The commit checked out at ``path`` (this package's own by default), with ``+dirty`` when
    tracked files have uncommitted changes; ``None`` outside a git checkout or without git."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(path), *args], capture_output=True, text=True,
                              check=True, timeout=10).stdout.strip()

    try:
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "")


@functools.lru_cache(maxsize=1)
def loaded_commit() -> str | None:
    """The commit of the code this process runs: this package's checkout the first time it is asked
    in the process (its run-directory writer asks when it is imported). A process that lives on
    while the checkout moves to a later commit (a sweep's pool worker, say) still runs the code it
    imported, and records that."""
    return git_commit()
