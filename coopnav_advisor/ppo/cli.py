"""``advisor-grid-train``: train one grid-task run; every flag is a ``TrainConfig`` field."""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from typing import Sequence

from coopnav_advisor.config_cli import parse_bool
from coopnav_advisor.grid import TASKS
from coopnav_advisor.ppo.config import CHOICES, TrainConfig
from coopnav_advisor.ppo.routines import METHODS

__all__ = ["build_parser", "config_from_args", "main"]


def build_parser() -> argparse.ArgumentParser:
    """One flag per ``TrainConfig`` field (``--total-steps`` for ``total_steps``)."""
    parser = argparse.ArgumentParser(
        prog="advisor-grid-train",
        description="Train PPO / imitation / ADVISOR on a grid task (PoisonedDoors, 2D-Lighthouse, MiniGrid "
                    "crossings). Defaults are the paper's released code; --resume RUN_DIR continues a killed run.",
    )
    parser.add_argument("--resume", default=None, metavar="RUN_DIR",
                        help="continue the killed run in RUN_DIR from its last evaluation (other flags are ignored)")
    hints = typing.get_type_hints(TrainConfig)
    for field in dataclasses.fields(TrainConfig):
        flag = "--" + field.name.replace("_", "-")
        hint = hints[field.name]
        base = next((a for a in typing.get_args(hint) if a is not type(None)), hint)
        kwargs: dict = {"default": None, "help": f"default: {field.default}"}
        if field.name == "task":
            kwargs["choices"] = TASKS
        elif field.name == "method":
            kwargs["choices"] = METHODS
        elif field.name in CHOICES:
            kwargs["choices"] = CHOICES[field.name]
        if base is bool:  # --flag true|false, or --flag alone for true
            kwargs.update(type=parse_bool, metavar="{true,false}", nargs="?", const=True)
        else:
            kwargs["type"] = base
        parser.add_argument(flag, **kwargs)
    return parser


def config_from_args(argv: Sequence[str] | None = None) -> TrainConfig:
    """Parse ``argv`` into a resolved ``TrainConfig`` (errors name the flag and allowed values)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    overrides = {k: v for k, v in vars(args).items() if v is not None and k != "resume"}
    try:
        return TrainConfig(**overrides).resolved()
    except ValueError as exc:
        parser.error(str(exc))
        raise  # unreachable


def main(argv: Sequence[str] | None = None) -> None:
    parser = build_parser()
    resume_dir = parser.parse_args(argv).resume
    config = config_from_args(argv)
    from coopnav_advisor.ppo.ppo import resume, train  # torch import only after argument checks
    from coopnav_advisor.runs import RunExistsError

    try:  # train asks for TensorBoard before it writes anything: a missing package leaves no run
        summary = resume(resume_dir, progress=config.progress) if resume_dir else train(config)
    except (RunExistsError, FileNotFoundError, ValueError, ImportError) as exc:
        parser.error(str(exc))
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
