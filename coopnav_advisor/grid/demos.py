"""Expert demonstrations of the grid tasks: generated, saved, loaded and checked (numpy only).

The demonstration-based routines (``bc_demo``, ``bc_demo_ppo``, ``advisor_demo_ppo``, ``gail``)
learn from a fixed dataset of expert trajectories instead of asking the expert about the
student's own states. A dataset is made by running the expert with teacher forcing 1 (the
expert's action is executed at every step) from a fixed seed, and keeping, at every step, the
*student's* observation and the expert's action.

The released code (allenai/advisor) makes them so too:

- MiniGrid (``minigrid_and_pd_scripts/save_expert_demos.py``): the expert runs on the training
  layouts (no failed-layout repetition) until about 1M steps are saved; a run uses the first
  trajectories until their steps reach the run's budget (``restrict_max_steps_in_dataset =
  total_train_steps``). The corrupt expert's random actions and the switch tasks' dark
  observations are in the demonstrations, as here.
- PoisonedDoors (``poisoneddoors_offpolicy.py``): made on the fly, ``total_train_steps``
  one-step trajectories, each the initial observation with the good door as action. Running the
  expert with teacher forcing 1 gives exactly these: it opens the good door at once.
- 2D-Lighthouse has no demonstration routines in the released code; its dataset is made the same
  way.

``generate(task, steps, seed)`` keeps whole trajectories, in the order they finish, until their
steps reach ``steps`` (the last one is kept whole, like the released code's restriction), so a
dataset holds at least ``steps`` steps and less than one trajectory more.

File format (``FORMAT_VERSION`` 1): ``NAME.npz`` holds three arrays,

    obs      (N, *obs_shape)  the student's observation at each step, the smallest unsigned
                              integer dtype that holds the task's observation codes
    actions  (N,) int64       the expert's action at that step (the executed one)
    starts   (N,) bool        True at the first step of each trajectory

and ``NAME.json`` beside it is the card: ``format``, ``format_version``, ``generator_version``,
``task``, ``env_kwargs`` (the task arguments), ``seed``, ``num_envs``, ``requested_steps``,
``steps`` (N), ``episodes``, ``num_actions``, ``obs_shape``, ``obs_dtype``, ``mean_return`` (of the
trajectories; an expert that always succeeds on PoisonedDoors gives 2.0) and ``sha256`` (of the
.npz bytes). The .npz is written byte for byte reproducibly (fixed zip timestamps), so the same
arguments give the same files; ``load`` checks the card against the arrays and the file's hash.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coopnav_advisor.files import atomic_write_bytes, atomic_write_json
from coopnav_advisor.grid import make_batched

__all__ = ["Demos", "DemoFormatError", "generate", "save", "load", "default_name", "FORMAT", "FORMAT_VERSION",
           "GENERATOR_VERSION", "GENERATION_ENVS"]

FORMAT = "coopnav-advisor-grid-demos"
FORMAT_VERSION = 1
#: Bumped whenever ``generate`` would make a different dataset from the same arguments.
GENERATOR_VERSION = 1
#: Parallel envs of the generator (part of what fixes the dataset, recorded in the card).
GENERATION_ENVS = 16
ARRAYS = ("obs", "actions", "starts")


class DemoFormatError(ValueError):
    """A demonstration file is missing, corrupt, or not the dataset that was asked for."""


@dataclass
class Demos:
    """A demonstration dataset: ``obs`` (N, *obs_shape), ``actions`` (N,), ``starts`` (N,), and its card."""

    obs: np.ndarray
    actions: np.ndarray
    starts: np.ndarray
    card: dict[str, Any]

    def __len__(self) -> int:
        return len(self.actions)

    def episode_bounds(self) -> np.ndarray:
        """(E, 2) [start, end) of each trajectory."""
        first = np.flatnonzero(self.starts)
        return np.stack([first, np.append(first[1:], len(self))], axis=1)

    def restricted(self, steps: int) -> "Demos":
        """The first whole trajectories whose steps reach ``steps`` (the released code's
        ``restrict_max_steps_in_dataset``); all of them if there are fewer steps."""
        bounds = self.episode_bounds()
        ends = bounds[:, 1]
        k = int(np.searchsorted(ends, steps)) + 1  # the first trajectory that reaches ``steps``, kept whole
        n = int(ends[min(k, len(ends)) - 1])
        card = {**self.card, "steps": n, "episodes": min(k, len(ends)), "restricted_to": int(steps)}
        return Demos(self.obs[:n], self.actions[:n], self.starts[:n], card)


def _obs_dtype(observation_size: int) -> np.dtype:
    return np.dtype(np.min_scalar_type(max(int(observation_size) - 1, 0)))


def generate(task: str, steps: int, seed: int = 0, num_envs: int = GENERATION_ENVS, **env_kwargs) -> Demos:
    """Run the expert of ``task`` with teacher forcing 1 until ``steps`` steps of whole trajectories.

    ``env_kwargs`` are the task's arguments (``coopnav_advisor.grid.make_batched``); the same
    arguments give the same dataset.
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    env = make_batched(task, num_envs, seed=seed, **env_kwargs)
    obs = env.reset()
    dtype = _obs_dtype(env.observation_size)
    obs_shape = obs.shape[1:]
    horizon = env.max_steps
    # per env, the trajectory so far (a trajectory is never longer than the time limit)
    buf_obs = np.zeros((num_envs, horizon, *obs_shape), dtype=dtype)
    buf_act = np.zeros((num_envs, horizon), dtype=np.int64)
    length = np.zeros(num_envs, dtype=np.int64)
    ret = np.zeros(num_envs)
    capacity = steps + num_envs * horizon  # every env can finish one more trajectory at the last step
    out_obs = np.zeros((capacity, *obs_shape), dtype=dtype)
    out_act = np.zeros(capacity, dtype=np.int64)
    out_starts = np.zeros(capacity, dtype=bool)
    returns: list[float] = []
    total = 0
    while total < steps:
        actions = env.expert_actions()
        rows = np.arange(num_envs)
        buf_obs[rows, length] = obs
        buf_act[rows, length] = actions
        length += 1
        obs, reward, term, trunc, _ = env.step(actions)
        ret += reward
        done = term | trunc
        for i in np.flatnonzero(done):
            n = int(length[i])
            out_obs[total:total + n] = buf_obs[i, :n]
            out_act[total:total + n] = buf_act[i, :n]
            out_starts[total] = True
            total += n
            returns.append(float(ret[i]))
        length[done] = 0
        ret[done] = 0.0
        obs = env.reset_done(done)
    card = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "generator_version": GENERATOR_VERSION,
        "task": task, "env_kwargs": dict(env_kwargs), "seed": int(seed), "num_envs": int(num_envs),
        "requested_steps": int(steps), "steps": total, "episodes": len(returns),
        "num_actions": int(env.num_actions), "obs_shape": list(obs_shape), "obs_dtype": dtype.name,
        "mean_return": float(np.mean(returns)),
    }
    demos = Demos(out_obs[:total], out_act[:total], out_starts[:total], card).restricted(steps)
    demos.card.pop("restricted_to")
    kept = demos.card["episodes"]
    demos.card["mean_return"] = float(np.mean(returns[:kept]))
    return demos


def _npz_bytes(demos: Demos) -> bytes:
    """The arrays as .npz bytes (deflated), the same bytes for the same arrays: the zip entries get a
    fixed timestamp, where ``np.savez`` would stamp the current time."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in ARRAYS:
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            array = io.BytesIO()
            np.lib.format.write_array(array, np.ascontiguousarray(getattr(demos, name)), allow_pickle=False)
            archive.writestr(info, array.getvalue())
    return buffer.getvalue()


def save(demos: Demos, path: str | Path) -> Path:
    """Write ``path`` (.npz) and its card (.json beside it), each atomically; returns ``path``."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"demonstration files end in .npz, got {str(path)!r}")
    data = _npz_bytes(demos)
    atomic_write_bytes(path, data)
    atomic_write_json(path.with_suffix(".json"), {**demos.card, "sha256": hashlib.sha256(data).hexdigest()})
    return path


def load(path: str | Path, *, task: str | None = None, env_kwargs: dict | None = None,
         min_steps: int | None = None) -> Demos:
    """Read and check a dataset written by ``save``.

    Raises ``DemoFormatError`` (a ValueError; FileNotFoundError for a missing file) naming what is
    wrong: a missing or foreign card, a hash that does not match, arrays that do not match the
    card, or (when given) another ``task``, other ``env_kwargs`` or fewer than ``min_steps`` steps.
    """
    path = Path(path)
    card_path = path.with_suffix(".json")
    if not path.is_file():
        raise FileNotFoundError(f"demonstration file {str(path)!r} does not exist")
    if not card_path.is_file():
        raise DemoFormatError(f"demonstration file {str(path)!r} has no card {card_path.name!r} beside it")
    try:
        card = json.loads(card_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DemoFormatError(f"demonstration card {str(card_path)!r} is not valid JSON: {err}") from None
    if card.get("format") != FORMAT or card.get("format_version") != FORMAT_VERSION:
        raise DemoFormatError(f"{str(card_path)!r} is not a {FORMAT} card of format_version {FORMAT_VERSION} "
                              f"(format {card.get('format')!r}, format_version {card.get('format_version')!r})")
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != card.get("sha256"):
        raise DemoFormatError(f"demonstration file {str(path)!r} does not match the sha256 of its card "
                              "(changed or truncated); regenerate it with advisor-grid-demos")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in ARRAYS}
    except (KeyError, ValueError, zipfile.BadZipFile) as err:
        raise DemoFormatError(f"demonstration file {str(path)!r} lacks the arrays {ARRAYS}: {err}") from None
    demos = Demos(arrays["obs"], arrays["actions"], arrays["starts"], card)
    _check(demos, str(path))
    if task is not None and card["task"] != task:
        raise DemoFormatError(f"demonstrations {str(path)!r} are of task {card['task']!r}, not {task!r}")
    if env_kwargs is not None and card["env_kwargs"] != json.loads(json.dumps(env_kwargs)):
        raise DemoFormatError(f"demonstrations {str(path)!r} were made with task arguments {card['env_kwargs']}, "
                              f"the run's are {env_kwargs}")
    if min_steps is not None and len(demos) < min_steps:
        raise DemoFormatError(f"demonstrations {str(path)!r} hold {len(demos)} steps, fewer than the {min_steps} "
                              f"needed; regenerate with advisor-grid-demos --steps {min_steps}")
    return demos


def _check(demos: Demos, where: str) -> None:
    card, n = demos.card, len(demos.actions)
    problems = []
    if demos.actions.shape != (n,) or demos.actions.dtype != np.int64:
        problems.append(f"actions must be ({n},) int64, got {demos.actions.shape} {demos.actions.dtype}")
    if demos.starts.shape != (n,) or demos.starts.dtype != np.bool_:
        problems.append(f"starts must be ({n},) bool, got {demos.starts.shape} {demos.starts.dtype}")
    if demos.obs.shape != (n, *card.get("obs_shape", ())) or demos.obs.dtype.name != card.get("obs_dtype"):
        problems.append(f"obs must be {(n, *card.get('obs_shape', ()))} {card.get('obs_dtype')}, "
                        f"got {demos.obs.shape} {demos.obs.dtype}")
    if n != card.get("steps"):
        problems.append(f"the card says {card.get('steps')} steps, the arrays hold {n}")
    if not problems:
        if n == 0 or not demos.starts[0]:
            problems.append("the first step must start a trajectory")
        elif int(demos.starts.sum()) != card.get("episodes"):
            problems.append(f"the card says {card.get('episodes')} trajectories, starts mark {int(demos.starts.sum())}")
        if ((demos.actions < 0) | (demos.actions >= card.get("num_actions", 0))).any():
            problems.append(f"actions must be in 0..{card.get('num_actions', 0) - 1}")
    if problems:
        raise DemoFormatError(f"demonstration file {where!r}: " + "; ".join(problems))


def default_name(task: str, steps: int, seed: int, env_kwargs: dict) -> str:
    """A file name that tells datasets apart: task, steps, seed and a hash of the task arguments."""
    digest = hashlib.sha256(json.dumps(env_kwargs, sort_keys=True).encode()).hexdigest()[:8]
    return f"{task}-n{steps}-seed{seed}-{digest}.npz"
