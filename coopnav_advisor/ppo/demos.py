"""Demonstrations in training: the run's dataset, its batches, the off-policy update, and
``advisor-grid-demos``.

- ``run_demos(cfg)``: the dataset of a run, restricted to its budget (the released code's size:
  ``total_steps`` steps of whole expert trajectories). It is read from ``cfg.demos`` or, when
  that is None, from ``<out_dir>/demos/<default_name>``; a missing file is generated there first
  (``coopnav_advisor.grid.demos``, seed ``DEMO_SEED``), so every run of a task shares one dataset.
- ``DemoStreams``: batches of ``length`` consecutive steps from ``streams`` parallel streams, each a
  concatenation of whole trajectories dealt out in a shuffled order, the recurrent state carried
  from batch to batch (AllenAct's ``ExpertTrajectoryIterator`` with its off-policy memory). When
  the trajectories of a pass run out mid-batch, that batch is dropped and a new pass (a new
  shuffle, all streams from zero state) begins, as AllenAct rebuilds its iterator on
  ``StopIteration``.
- ``demo_update``: ``updates`` optimiser steps, each on the next batch, with the stage's
  off-policy loss (``routines.compose_demo_loss``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn

from coopnav_advisor.grid import CROSSING_TASKS, TASKS
from coopnav_advisor.grid import demos as grid_demos
from coopnav_advisor.ppo.config import TrainConfig
from coopnav_advisor.ppo.routines import compose_demo_loss

__all__ = ["DEMO_SEED", "DemoBatch", "DemoStreams", "demo_env_kwargs", "run_demos", "demo_update", "main"]

#: The seed of every generated dataset (the released MiniGrid demos are layouts 0, 1, 2, ...).
DEMO_SEED = 0


def demo_env_kwargs(cfg: TrainConfig) -> dict:
    """The task arguments the demonstrations are made with: the run's training env, without
    failed-layout repetition (the released demo saver sets ``repeat_failed_task_for_min_steps`` 0)."""
    kwargs = cfg.env_kwargs()
    if cfg.task in CROSSING_TASKS:
        kwargs["repeat_failed_for"] = 0
    return kwargs


def run_demos(cfg: TrainConfig) -> tuple[grid_demos.Demos, Path]:
    """The demonstrations of a resolved run config and their file (generated if missing)."""
    kwargs = demo_env_kwargs(cfg)
    if cfg.demos is not None:
        path = Path(cfg.demos)
    else:
        path = Path(cfg.out_dir) / "demos" / grid_demos.default_name(cfg.task, cfg.total_steps, DEMO_SEED, kwargs)
    if not path.with_suffix(".json").is_file():  # the card is written last: without it the dataset is unfinished
        grid_demos.save(grid_demos.generate(cfg.task, cfg.total_steps, DEMO_SEED, **kwargs), path)
    demos = grid_demos.load(path, task=cfg.task, env_kwargs=kwargs, min_steps=cfg.total_steps)
    return demos.restricted(cfg.total_steps), path


@dataclass
class DemoBatch:
    """``T`` steps of ``S`` streams: obs (T, S, *obs_shape) int64, starts (T, S) bool, actions (T, S)
    int64, and state0 (S, state) the recurrent state before the first step."""

    obs: torch.Tensor
    starts: torch.Tensor
    actions: torch.Tensor
    state0: torch.Tensor


class DemoStreams:
    """Batches of demonstration steps for the off-policy updates (see the module docstring).

    ``initial_state(S)`` gives the zero recurrent state of ``S`` streams (the model's); call
    ``carry(state)`` after a batch with the state after its last step.
    """

    def __init__(self, demos: grid_demos.Demos, streams: int, length: int, rng: np.random.Generator,
                 initial_state=lambda n: torch.zeros(n, 0)) -> None:
        bounds = demos.episode_bounds()
        if len(demos) < streams * length:
            raise ValueError(f"{len(demos)} demonstration steps cannot fill one batch of {streams} streams x "
                             f"{length} steps")
        self.demos, self.bounds = demos, bounds
        self.streams, self.length, self.rng = streams, length, rng
        self.initial_state = initial_state
        self.passes = 0
        self.reset()

    def reset(self) -> None:
        """Start a new pass: a new shuffle of the trajectories, every stream from zero state."""
        self.order = self.rng.permutation(len(self.bounds)).tolist()
        self.position = np.zeros(self.streams, dtype=np.int64)  # next step of each stream's trajectory
        self.end = np.zeros(self.streams, dtype=np.int64)  # ... and that trajectory's end (none yet: 0, 0)
        self.state = self.initial_state(self.streams)
        self.passes += 1

    def _indices(self) -> np.ndarray | None:
        """(T, S) dataset indices of the next batch, or None if this pass runs out."""
        index = np.empty((self.length, self.streams), dtype=np.int64)
        for s in range(self.streams):
            filled = 0
            while filled < self.length:
                if self.position[s] == self.end[s]:
                    if not self.order:
                        return None
                    self.position[s], self.end[s] = self.bounds[self.order.pop()]
                take = min(self.length - filled, int(self.end[s] - self.position[s]))
                index[filled:filled + take, s] = np.arange(self.position[s], self.position[s] + take)
                self.position[s] += take
                filled += take
        return index

    def next_batch(self) -> DemoBatch:
        index = self._indices()
        if index is None:
            self.reset()
            index = self._indices()
            if index is None:  # every stream needs trajectories of its own (AllenAct asserts as much)
                raise ValueError(f"{len(self.demos)} demonstration steps in {len(self.bounds)} trajectories cannot "
                                 f"fill one batch of {self.streams} streams x {self.length} steps; the dataset is "
                                 "the run's total_steps of trajectories: a larger budget (or fewer envs) fits")
        d = self.demos
        return DemoBatch(torch.from_numpy(d.obs[index].astype(np.int64)), torch.from_numpy(d.starts[index]),
                         torch.from_numpy(d.actions[index]), self.state)

    def carry(self, state: torch.Tensor) -> None:
        self.state = state.detach()


def demo_update(model: nn.Module, optimizer: torch.optim.Optimizer, streams: DemoStreams, kind: str, updates: int,
                *, alpha: float, max_grad_norm: float) -> dict[str, float]:
    """``updates`` optimiser steps of the off-policy loss ``kind`` on consecutive demonstration
    batches; returns the mean ``demo_loss`` (the main head's part) and ``demo_weight_mean``."""
    sums = {"demo_loss": 0.0, "demo_weight_mean": 0.0}
    for _ in range(updates):
        batch = streams.next_batch()
        logits, aux_logits, _, state = model.unroll(batch.obs, batch.starts, batch.state0, return_state=True)
        streams.carry(state)
        loss, parts = compose_demo_loss(kind, logits.reshape(-1, logits.shape[-1]),
                                        aux_logits.reshape(-1, aux_logits.shape[-1]), batch.actions.reshape(-1),
                                        alpha=alpha)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), max_grad_norm)
        optimizer.step()
        sums["demo_loss"] += float(parts["main"].detach().mean())
        sums["demo_weight_mean"] += float(parts["weight"].mean())
    return {k: v / max(updates, 1) for k, v in sums.items()}


# ---- advisor-grid-demos ------------------------------------------------------------------------
TASK_FLAGS = ("world_radius", "view_radius", "expert_view_radius", "max_steps", "corruption", "lights_out")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="advisor-grid-demos",
        description="Generate a grid task's expert demonstrations (the expert with teacher forcing 1, a fixed "
                    "seed), as the demonstration routines (bc_demo, bc_demo_ppo, advisor_demo_ppo, gail) use them. "
                    "Format: coopnav_advisor.grid.demos.")
    parser.add_argument("--task", required=True, choices=TASKS)
    parser.add_argument("--steps", required=True, type=int, help="steps of whole trajectories (a run's total_steps)")
    parser.add_argument("--out", default=None, help="the .npz file (default: demos/<task>-n<steps>-seed<seed>-<hash>.npz,"
                                                    " the name a run looks for in <out_dir>/demos/)")
    parser.add_argument("--seed", type=int, default=DEMO_SEED)
    defaults = TrainConfig()
    for name in TASK_FLAGS:
        default = getattr(defaults, name)
        parser.add_argument("--" + name.replace("_", "-"), default=None,
                            type=str if isinstance(default, str) else int, help=f"task argument (default: {default})")
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be a positive integer, got {args.steps}")
    try:
        cfg = TrainConfig(task=args.task, total_steps=args.steps,
                          **{k: getattr(args, k) for k in TASK_FLAGS if getattr(args, k) is not None}).resolved()
    except ValueError as exc:
        parser.error(str(exc))
    kwargs = demo_env_kwargs(cfg)
    out = Path(args.out) if args.out else Path("demos") / grid_demos.default_name(args.task, args.steps, args.seed, kwargs)
    demos = grid_demos.generate(args.task, args.steps, args.seed, **kwargs)
    try:
        grid_demos.save(demos, out)
    except ValueError as exc:
        parser.error(str(exc))
    print(json.dumps({"path": str(out), **demos.card}, indent=2))


if __name__ == "__main__":
    main()
