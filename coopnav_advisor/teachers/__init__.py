"""Full-visibility CoopNav teachers, shipped as package data, and their loader."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from coopnav_advisor.actors import Actor, load_actor
from coopnav_advisor.envs.core import observation_dim

SHIPPED_TEACHER = "coopnav_teacher_n3.pt"


def shipped_teacher_path() -> Path:
    """Where the teacher trained by this project lives inside the installed package."""
    return Path(str(resources.files(__package__).joinpath(SHIPPED_TEACHER)))


def load_teacher(path: str | Path | None = None, N: int = 3) -> Actor:
    """The full-visibility teacher as an :class:`Actor` in eval mode (the shipped one by default).

    A checkpoint whose observation size is not the full-visibility size for ``N`` agents is
    refused with a clear error.
    """
    return load_actor(path if path is not None else shipped_teacher_path(), obs_dim=observation_dim(N))
