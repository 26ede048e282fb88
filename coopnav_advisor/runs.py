"""The run directory: one writer for what a training run leaves on disk.

A run directory holds ``config.json`` (the resolved config, with the git commit it was trained
at), CSV logs that grow one row at a time (``metrics.csv``, ``eval.csv``), checkpoints
(``coopnav_advisor.checkpoint``: a state_dict plus a JSON card, written atomically) and a JSON
file that marks the run finished (``summary.json``); with ``--tensorboard``, also TensorBoard
event files under ``tensorboard/`` (a mirror for viewing: the CSV logs stay the record).
Everything is written so that a crash leaves a directory that ``--resume`` can continue: CSV
rows are flushed as they are written and, on resume, rows logged after the last checkpoint are
dropped so that none is written twice.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, Iterable

from coopnav_advisor.checkpoint import atomic_write_json, read_json
from coopnav_advisor.provenance import git_commit, loaded_commit

__all__ = ["RunDirectory", "RunExistsError", "git_commit", "loaded_commit", "tensorboard_writer_class",
           "write_scalars"]

loaded_commit()  # read now, while the code this process runs is being imported


class RunExistsError(FileExistsError):
    """The run directory already holds a run (pass resume to continue it, or choose another)."""


def tensorboard_writer_class():
    """torch's ``SummaryWriter``, or an ImportError naming the optional dependency. Trainers ask
    before they create the run directory, so that a missing package leaves nothing behind."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as err:
        raise ImportError(
            "--tensorboard needs the tensorboard package: pip install -e '.[tensorboard]' "
            "(metrics.csv is written either way)"
        ) from err
    return SummaryWriter


def write_scalars(writer, prefix: str, row: dict[str, Any], step: int) -> None:
    """The numbers of one CSV row as TensorBoard scalars ``prefix/<column>`` at ``step``."""
    for name, value in row.items():
        if name != "step" and isinstance(value, (int, float)) and not isinstance(value, bool):
            writer.add_scalar(f"{prefix}/{name}", value, step)


class CsvLog:
    """An append-only CSV file with a fixed header, flushed after every row."""

    def __init__(self, path: Path, fields: list[str]) -> None:
        self.path, self.fields = path, fields
        new = not path.exists() or path.stat().st_size == 0
        self._file = open(path, "a", newline="")
        self._writer = csv.DictWriter(self._file, fields)
        if new:
            self._writer.writeheader()
            self._file.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class RunDirectory:
    """The files of one run under ``path``; see the module docstring.

    ``finished`` names the file that marks the run finished: ``summary.json`` (grid runs) or
    ``done.json`` (CoopNav runs).
    """

    CONFIG, SUMMARY, TENSORBOARD = "config.json", "summary.json", "tensorboard"

    def __init__(self, path: str | Path, finished: str = SUMMARY) -> None:
        self.path = Path(path)
        self.finished = finished

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    def exists(self) -> bool:
        return (self.path / self.CONFIG).is_file()

    def is_finished(self) -> bool:
        return (self.path / self.finished).is_file()

    def read_config(self) -> dict[str, Any]:
        """The recorded config, without the provenance fields this writer adds."""
        return {k: v for k, v in read_json(self.path / self.CONFIG).items() if k not in ("git_commit", "resumed_at")}

    def check_resumable(self) -> None:
        if not self.exists():
            raise FileNotFoundError(f"cannot resume: {str(self.path / self.CONFIG)!r} does not exist")
        if self.is_finished():
            raise ValueError(f"cannot resume {str(self.path)!r}: the run has already finished")

    def start(self, config: dict[str, Any], *, resume: bool) -> None:
        """Create the directory and write ``config.json``; refuse to overwrite a run unless ``resume``
        (then the resume is recorded in ``config.json``: ``resumed_at``, with the commit)."""
        if resume:
            self.check_resumable()
            recorded = read_json(self.path / self.CONFIG)
            recorded.setdefault("resumed_at", []).append({"git_commit": loaded_commit()})
            atomic_write_json(self.path / self.CONFIG, recorded)
            return
        if self.exists():
            raise RunExistsError(f"{str(self.path)!r} already holds a run; resume it (--resume) or choose another "
                                 "directory")
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.path / self.CONFIG, {**config, "git_commit": loaded_commit()})

    def log(self, name: str, fields: list[str], *, keep_until_step: int | None = None) -> CsvLog:
        """Open the CSV log ``name`` for appending. With ``keep_until_step``, rows of a later step
        (written after the checkpoint a resumed run restarts from) are dropped first."""
        path = self.path / name
        if keep_until_step is not None and path.exists():
            _truncate_after(path, keep_until_step)
        return CsvLog(path, fields)

    def tensorboard(self, writer_class):
        """A ``writer_class`` (``tensorboard_writer_class()``) writing under ``path/tensorboard``."""
        return writer_class(log_dir=str(self.path / self.TENSORBOARD))

    def write_json(self, name: str, data: dict[str, Any]) -> None:
        atomic_write_json(self.path / name, data)


def _truncate_after(path: Path, step: int) -> None:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    header, body = rows[0], rows[1:]
    at = header.index("step")
    kept: Iterable[list[str]] = [r for r in body if r and float(r[at]) <= step]
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(kept)
    tmp.replace(path)
