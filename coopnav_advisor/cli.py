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
from coopnav_advisor.critics import CRITICS
from coopnav_advisor.maddpg import learner as _learner
from coopnav_advisor.maddpg.train import CRITIC_BATCHES, DAGGER_MIXES, LR_SCHEDULES, PROJECT_V1_CONFIG

CHOICES = {
    "method": _learner.METHODS,
    "critic": CRITICS,
    "pool": ("max", "mean"),
    "physics": ("mpe", "mpe2"),
    "reward": ("paper", "mpe2"),
    "imitation_reduction": _learner.IMITATION_REDUCTIONS,
    "rl_weighting": _learner.RL_WEIGHTINGS,
    "aux_policy": _learner.AUX_POLICIES,
    "td_actor": _learner.TD_ACTORS,
    "update_order": _learner.UPDATE_ORDERS,
    "lr_schedule": LR_SCHEDULES,
    "dagger_mix": DAGGER_MIXES,
    "critic_batch": CRITIC_BATCHES,
}


# coopnav-train --preset: the defaults under the flags a user gives
PRESETS = {"released": {}, "project_v1": PROJECT_V1_CONFIG}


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


def train_parser() -> argparse.ArgumentParser:
    """``coopnav-train``'s parser: one flag per ``TrainConfig`` field, and the run's options."""
    parser = argparse.ArgumentParser(
        prog="coopnav-train",
        description="Train a CoopNav policy (MADDPG + PIC) with RL, DAgger, a static IL+RL mix or ADVISOR.",
    )
    _add_config_arguments(parser)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="released",
                        help="the defaults of the flags not given: the paper's released code (default) or "
                             "project_v1, this project's earlier choices (results/coopnav_vis1.6)")
    parser.add_argument("--out", type=Path, default=None,
                        help="run directory (default: runs/<method>_vis<V>_<critic>_seed<S>)")
    parser.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                        help="continue the run in RUN_DIR from its last checkpoint (other flags are ignored)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--tensorboard", action="store_true",
                        help="also write the metrics (and ADVISOR's weight histogram) to RUN_DIR/tensorboard; "
                             "needs the tensorboard package (pip install -e '.[tensorboard]')")
    return parser


def parse_train_args(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None):
    """``(TrainConfig, args)`` of a ``coopnav-train`` command line: the preset's values under the
    flags given."""
    from coopnav_advisor.maddpg.train import TrainConfig

    parser = parser or train_parser()
    parser.set_defaults(**PRESETS[parser.parse_known_args(argv)[0].preset])
    args = parser.parse_args(argv)
    return TrainConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)}), args


def train_main(argv: list[str] | None = None) -> int:
    from coopnav_advisor.maddpg.train import TrainConfig, train

    parser = train_parser()
    try:
        config, args = parse_train_args(argv, parser)
        options = {"progress": not args.no_progress, "tensorboard": args.tensorboard}
        if args.resume is not None:
            run_dir = train(TrainConfig(), args.resume, resume=True, **options)
        else:
            run_dir = train(config, args.out, **options)
    except (ValueError, FileNotFoundError, FileExistsError, ImportError) as err:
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
        try:
            actor, card = load_policy(given)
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


def load_policy(given: str | Path):
    """``(actor, card)`` of a run directory (its actor.pt), an actor or training checkpoint, or
    ``"teacher"`` (the shipped one); a clear CheckpointError otherwise."""
    from coopnav_advisor.actors import load_actor

    given = Path(given)
    path = given / "actor.pt" if given.is_dir() else given
    if str(given) == "teacher":
        from coopnav_advisor.teachers import shipped_teacher_path

        path = shipped_teacher_path()
    card = _read_card(path)
    return load_actor(path), card


def render_main(argv: list[str] | None = None) -> int:
    """``coopnav-render [POLICY] [--visibility V] [--with-teacher]``: one episode as GIF/MP4."""
    import numpy as np
    import torch

    from coopnav_advisor.actors import gumbel_softmax_sample
    from coopnav_advisor.checkpoint import CheckpointError
    from coopnav_advisor.envs.rendering import add_render_arguments, check_render_arguments, record_panels

    parser = argparse.ArgumentParser(
        prog="coopnav-render",
        description="Render one CoopNav episode to a GIF or MP4, with each agent's visibility "
        "circle: a trained policy (a run directory, an actor checkpoint or 'teacher'), or random "
        "agents without one; --with-teacher adds the teacher's panel on the same episode start.",
    )
    parser.add_argument("policy", nargs="?", default=None, metavar="RUN_DIR|ACTOR.pt|teacher",
                        help="the policy to watch (default: agents acting uniformly at random)")
    parser.add_argument("--with-teacher", action="store_true",
                        help="two panels: the shipped teacher at full visibility beside the policy")
    parser.add_argument("--teacher", default="teacher", metavar="ACTOR.pt",
                        help="the teacher of --with-teacher (default: the shipped one)")
    parser.add_argument("--deterministic", action="store_true",
                        help="softmax actions without Gumbel noise (default: sampled, as in evaluation)")
    add_render_arguments(parser, visibility_default=None)
    args = parser.parse_args(argv)
    check_render_arguments(parser, args)
    generator = torch.Generator().manual_seed(args.seed)

    def acting(actor):
        @torch.inference_mode()
        def policy(obs: np.ndarray) -> np.ndarray:
            logits = actor(torch.from_numpy(np.asarray(obs, dtype=np.float32)))
            if args.deterministic:
                return torch.softmax(logits, -1).numpy()
            return gumbel_softmax_sample(logits, generator=generator).numpy()
        return policy

    panels = []
    try:
        if args.with_teacher:
            teacher, _ = load_policy(args.teacher)
            panels.append(("teacher, full visibility", acting(teacher), float("inf")))
        if args.policy is None:
            visibility = 1.6 if args.visibility is None else args.visibility
            panels.append((f"random, visibility {visibility:g}", None, visibility))
        else:
            actor, card = load_policy(args.policy)
            config = card.get("config", {})
            visibility = args.visibility
            if visibility is None:
                visibility = float(config.get("visibility", "inf"))
            name = "teacher" if args.policy == "teacher" else config.get("method", Path(args.policy).name)
            panels.append((f"{name}, visibility {visibility:g}", acting(actor), visibility,
                           bool(config.get("visibility_flags", False))))
        path, returns = record_panels(panels, args.out, seed=args.seed, fps=args.fps, N=args.N,
                                      physics=args.physics, reward=args.reward,
                                      max_cycles=args.max_cycles)
    except CheckpointError as err:
        parser.exit(2, f"coopnav-render: error: {err}\n")
    except ValueError as err:  # a bad --N or --max-cycles, or an actor for another N
        parser.error(str(err))
    print(f"wrote {path} ({args.max_cycles + 1} frames, seed {args.seed})")
    for (label, *_), episode_return in zip(panels, returns):
        print(f"  {label}: episode return {episode_return:.2f} (reward={args.reward})")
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
