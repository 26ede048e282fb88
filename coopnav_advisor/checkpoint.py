"""Checkpoints as plain ``state_dict`` files plus a small JSON card, written atomically.

A checkpoint ``NAME.pt`` holds tensors only (loaded with ``weights_only=True``, never unpickled
objects); ``NAME.json`` beside it is the card: format version, kind, config, metrics. Both are
written to a temporary file first and then renamed, so a crash never leaves half a file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from coopnav_advisor.files import atomic_write_bytes, atomic_write_json  # re-exported: their old home

FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt or of the wrong kind."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """The checkpoint file does not exist (also a FileNotFoundError, for callers that catch that)."""


def read_json(path: str | Path) -> dict[str, Any]:
    """A JSON file written by ``atomic_write_json`` (a clear error if it is missing or corrupt)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{str(path)!r} does not exist")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{str(path)!r} is not valid JSON: {err}") from None


def save_checkpoint(path: str | Path, tensors: dict[str, Any], card: dict[str, Any]) -> Path:
    """Write ``tensors`` (nested dicts of tensors and numbers) to ``path`` (.pt) and its JSON card."""
    import io

    path = Path(path)
    buffer = io.BytesIO()
    torch.save(tensors, buffer)
    atomic_write_bytes(path, buffer.getvalue())
    atomic_write_json(path.with_suffix(".json"), {"format_version": FORMAT_VERSION, **card})
    return path


def load_checkpoint(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read a checkpoint and its card; a clear :class:`CheckpointError` if either is unusable."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointNotFoundError(f"checkpoint {str(path)!r} does not exist")
    card_path = path.with_suffix(".json")
    if not card_path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} has no card {card_path.name!r} beside it")
    try:
        card = json.loads(card_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"checkpoint card {str(card_path)!r} is not valid JSON: {err}") from None
    if card.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format_version {card.get('format_version')!r}, "
            f"this library reads {FORMAT_VERSION}"
        )
    try:
        tensors = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several kinds for a truncated or foreign file
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt or not a state_dict: {err}") from None
    if not isinstance(tensors, dict):
        raise CheckpointError(f"checkpoint {str(path)!r} does not hold a dict of tensors")
    return tensors, card


def load_fused_adam_state(optimizer: torch.optim.Adam, state: dict[str, Any]) -> None:
    """Load an Adam ``state`` into the fused ``optimizer`` and keep it fused: ``load_state_dict``
    copies the saved param groups' flags, so a state saved by an earlier single-tensor or foreach
    Adam would otherwise switch it back (the same formula, slower)."""
    optimizer.load_state_dict(state)
    for group in optimizer.param_groups:
        group.update(foreach=None, fused=True)
