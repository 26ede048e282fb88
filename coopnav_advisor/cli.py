"""Command-line entry points: ``coopnav-train``, ``coopnav-eval`` and ``coopnav-plot``.

``coopnav-train`` is generated from :class:`~coopnav_advisor.maddpg.train.TrainConfig`: every
field is a flag (``--num-envs`` for ``num_envs``), with the dataclass default and docstring.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing
from pathlib import Path

from coopnav_advisor.envs.rendering import visibility_arg
from coopnav_advisor.maddpg import learner as _learner

CHOICES = {
    "method": _learner.METHODS,
    "critic": ("pic", "mlp"),
    "pool": ("max", "mean"),
    "physics": ("mpe", "mpe2"),
    "reward": ("paper", "mpe2"),
    "imitation_reduction": _learner.IMITATION_REDUCTIONS,
    "rl_weighting": _learner.RL_WEIGHTINGS,
    "aux_policy": _learner.AUX_POLICIES,
    "td_actor": _learner.TD_ACTORS,
    "update_order": _learner.UPDATE_ORDERS,
    "lr_schedule": ("linear", "half_linear"),
    "dagger_mix": ("blend", "switch"),
    "critic_batch": ("separate", "shared"),
}


def _bool(text: str) -> bool:
    lowered = text.lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _optional(kind):
    def parse(text: str):
        return None if text.lower() in ("none", "default") else kind(text)

    return parse


def _add_config_arguments(parser: argparse.ArgumentParser) -> None:
    from coopnav_advisor.maddpg.train import TrainConfig

    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        hint = hints[f.name]
        default = f.default
        kwargs: dict = {"default": default, "dest": f.name}
        if f.name == "visibility":
            kwargs["type"] = visibility_arg
        elif hint is bool:
            kwargs.update(nargs="?", const=True, type=_bool)
        elif hint is int:
            kwargs["type"] = int
        elif hint is float:
            kwargs["type"] = float
        elif hint == (float | None):
            kwargs["type"] = _optional(float)
        elif hint == (bool | None):
            kwargs["type"] = _optional(_bool)
        else:
            kwargs["type"] = str
        if f.name in CHOICES:
            kwargs["choices"] = CHOICES[f.name]
        kwargs["help"] = f"default: {default}"
        parser.add_argument(flag, **kwargs)


def train_main(argv: list[str] | None = None) -> int:
    from coopnav_advisor.maddpg.train import TrainConfig, train

    parser = argparse.ArgumentParser(
        prog="coopnav-train",
        description="Train a CoopNav policy (MADDPG + PIC) with RL, DAgger, a static IL+RL mix or ADVISOR.",
    )
    _add_config_arguments(parser)
    parser.add_argument("--out", type=Path, default=None,
                        help="run directory (default: runs/<method>_vis<V>_<critic>_seed<S>)")
    parser.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                        help="continue the run in RUN_DIR from its last checkpoint (other flags are ignored)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)}
    try:
        if args.resume is not None:
            run_dir = train(TrainConfig(), args.resume, resume=True, progress=not args.no_progress)
        else:
            run_dir = train(TrainConfig(**values), args.out, progress=not args.no_progress)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        parser.exit(2, f"coopnav-train: error: {err}\n")
    print(f"run written to {run_dir}")
    _print_table([_last_row(run_dir)])
    return 0


def _last_row(run_dir: Path) -> dict:
    import csv

    with open(Path(run_dir) / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    return {"policy": str(run_dir), **rows[-1]}


def _print_table(rows: list[dict]) -> None:
    columns = ["policy", "step", "return_mean", "return_std", "mpe2_return", "collisions", "covered"]
    rows = [{c: _fmt(r.get(c, "")) for c in columns} for r in rows]
    widths = {c: max(len(c), *(len(r[c]) for r in rows)) for c in columns}
    print("  ".join(c.ljust(widths[c]) for c in columns))
    for r in rows:
        print("  ".join(r[c].ljust(widths[c]) for c in columns))


def _fmt(value) -> str:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return str(value)
    return f"{number:.2f}" if not number.is_integer() else str(int(number))


def eval_main(argv: list[str] | None = None) -> int:
    from coopnav_advisor.actors import load_actor
    from coopnav_advisor.checkpoint import CheckpointError
    from coopnav_advisor.evaluation import evaluate

    parser = argparse.ArgumentParser(
        prog="coopnav-eval",
        description="Evaluate CoopNav actors (run directories or actor checkpoints) on fixed episodes.",
    )
    parser.add_argument("policies", nargs="+", type=Path, metavar="RUN_DIR_OR_CHECKPOINT",
                        help="a run directory (its actor.pt), an actor .pt file, or 'teacher' for the shipped teacher")
    parser.add_argument("--visibility", type=visibility_arg, default=None,
                        help="visibility to evaluate at (default: the run's own, inf for the teacher)")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--deterministic", action="store_true", help="softmax actions without Gumbel noise")
    parser.add_argument("--physics", choices=CHOICES["physics"], default="mpe")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    rows = []
    for given in args.policies:
        path = given / "actor.pt" if given.is_dir() else given
        try:
            if str(given) == "teacher":
                from coopnav_advisor.teachers import shipped_teacher_path

                path = shipped_teacher_path()
            card = _read_card(path)
            actor = load_actor(path)
        except CheckpointError as err:
            parser.exit(2, f"coopnav-eval: error: {err}\n")
        config = card.get("config", {})
        visibility = args.visibility
        if visibility is None:
            visibility = float(config.get("visibility", "inf"))
        flags = bool(config.get("visibility_flags", False))
        result = evaluate(actor, visibility, episodes=args.episodes, seed=args.seed,
                          stochastic=not args.deterministic, physics=args.physics,
                          visibility_flags=flags)
        rows.append({"policy": f"{given} @vis {visibility:g}", "step": card.get("step", ""), **result})
    _print_table(rows)
    return 0


def _read_card(path: Path) -> dict:
    import json

    from coopnav_advisor.checkpoint import CheckpointError

    card_path = Path(path).with_suffix(".json")
    try:
        return json.loads(card_path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {str(path)!r} has no card {card_path.name!r}") from None
    except ValueError as err:
        raise CheckpointError(f"checkpoint card {str(card_path)!r} is not valid JSON: {err}") from None


if __name__ == "__main__":
    sys.exit(train_main())
