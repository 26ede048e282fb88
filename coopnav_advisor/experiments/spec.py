"""Sweep specs: a TOML file that names tasks, routines, fixed fields, a search space or a grid.

    name = "pd-table-a5"
    task = "poisoned_doors"            # or tasks = ["lc_once_switch", "wc_corrupt"]
    routines = ["advisor", "bc", "bc_then_ppo"]  # or "all": every routine of the trainer
    draws = 50                         # random hyperparameter draws per (task, routine)
    seed = 0                           # the sweep seed: every draw is a function of it
    sampler = "sweep"                  # or "released": the released search script's own draws
    [fixed]                            # any field of the trainer's config, for every trial
    total_steps = 300000
    [space]                            # optional; the default is the paper's (Table A.2)
    lr = { log_uniform = [1e-4, 0.5] } # also uniform = [a, b], int_uniform = [a, b], choice = [...]
    [grid]                             # optional: every combination of these values
    view_radius = [1, 5]

CoopNav sweeps (``task = "coopnav"``) use the same keys, with the fields of
``coopnav_advisor.maddpg.TrainConfig``; a grid's ``method`` list may stand in for ``routines``:
``grid = { method = ["advisor", "dagger"], visibility = [0.8, 1.6], seed = [0, 1, 2] }``.

Several grids (TOML's array of tables) run the trials of each, for comparisons that are not a
full product, e.g. every method at every visibility plus one method at another alpha::

    [[grid]]
    method = ["advisor", "rl"]
    visibility = [0.8, 1.6]
    seed = [0, 1]
    [[grid]]                           # only ADVISOR, only at 1.6, at alpha 0.01
    method = ["advisor"]
    visibility = [1.6]
    alpha = [0.01]
    seed = [0, 1]

Each grid takes its routines from its own ``method`` list (then every grid needs one) or from
``routines``. A field that a grid does not set takes its ``[fixed]`` value, else the trainer's
default. Two grids may not produce the same trial.

Trials are every (task, routine, grid point, draw), grid by grid. A trial is what the sweep sets: its
``params`` (fixed fields, the grid point, the drawn values and, for random search, its own
environment seed). Its identity is a hash of that canonical config, so the same trial has the
same id in every sweep that contains it. The trainer's defaults are not part of the hash: after
changing the trainers, write to a new output directory.

Every problem with a spec is a ``SpecError`` of one line that names the key.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from coopnav_advisor.experiments.space import (
    PAPER_SPACE, Choice, Distribution, IntUniform, draw_stream, parse_distribution, released_stream,
    searched_for, trial_seed,
)
from coopnav_advisor.experiments.tasks import GRID, Trainer, all_tasks

__all__ = ["SpecError", "Trial", "SweepSpec", "load_spec", "parse_spec", "canonical_json", "SPEC_KEYS"]

SPEC_KEYS = ("name", "description", "task", "tasks", "routines", "draws", "seed", "sampler", "fixed", "space", "grid")
SAMPLERS = ("sweep", "released")


class SpecError(ValueError):
    """A sweep spec that cannot be run; the message is one line and names the key."""


def canonical_json(obj: Any) -> str:
    """The one text of ``obj`` that its hash is taken of (sorted keys, no spaces)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep (see the module docstring)."""

    task: str
    routine: str
    draw: int | None
    params: Mapping[str, Any]
    #: names in ``params`` that vary across the sweep (drawn or from the grid)
    varied: tuple[str, ...] = ()

    @property
    def trial_id(self) -> str:
        identity = {"task": self.task, "routine": self.routine, "params": dict(self.params)}
        return hashlib.sha256(canonical_json(identity).encode()).hexdigest()[:12]

    @property
    def dir_name(self) -> str:
        return f"{self.task}-{self.routine}-{self.trial_id}"

    def to_json(self) -> dict[str, Any]:
        return {"trial_id": self.trial_id, "task": self.task, "routine": self.routine, "draw": self.draw,
                "params": dict(self.params), "varied": list(self.varied)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "Trial":
        return cls(data["task"], data["routine"], data["draw"], dict(data["params"]), tuple(data["varied"]))


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated spec. ``trials()`` lists its trials in a fixed order."""

    name: str
    tasks: tuple[str, ...]
    routines: tuple[str, ...]
    trainer: Trainer
    draws: int | None = None
    seed: int = 0
    sampler: str = "sweep"
    fixed: Mapping[str, Any] = field(default_factory=dict)
    space: Mapping[str, Distribution] = field(default_factory=dict)
    #: one grid (``[grid]``) or several (``[[grid]]``); each maps a field (or ``method``) to its values
    grids: tuple[Mapping[str, tuple], ...] = ({},)
    description: str = ""

    @property
    def grid(self) -> dict[str, tuple]:
        """Every grid axis with the values any grid gives it (the one grid, when there is one)."""
        merged: dict[str, tuple] = {}
        for grid in self.grids:
            for key, values in grid.items():
                merged[key] = merged.get(key, ()) + tuple(v for v in values if v not in merged.get(key, ()))
        return merged

    def routines_of(self, grid: Mapping[str, tuple]) -> tuple[str, ...]:
        """The routines one grid runs: its ``method`` list, else the spec's ``routines``."""
        return tuple(grid["method"]) if "method" in grid else self.routines

    def space_for(self, routine: str, grid: Mapping[str, tuple] | None = None) -> dict[str, Distribution]:
        """What ``routine`` draws in ``grid`` (default: any grid): the paper's space for it (grid
        tasks) with the spec's changes, less whatever ``[fixed]`` or that grid sets."""
        if self.draws is None:
            return {}
        space = searched_for(routine, self.space, paper_space=self.trainer is GRID)
        grid = self.grid if grid is None else grid
        return {k: v for k, v in space.items() if k not in self.fixed and k not in grid}

    def _streams(self) -> dict[str, list[Any]]:
        names = {name: dist for grid in self.grids for routine in self.routines_of(grid)
                 for name, dist in self.space_for(routine, grid).items()}
        streams = {}
        for name, dist in names.items():
            if self.sampler == "released" and name in PAPER_SPACE:
                streams[name] = released_stream(name, self.draws)
            else:
                streams[name] = draw_stream(dist, name, self.seed, self.draws)
        return streams

    def trials(self) -> list[Trial]:
        streams = self._streams() if self.draws is not None else {}
        return [trial for grid in self.grids for trial in self._grid_trials(grid, streams)]

    def _grid_trials(self, grid: Mapping[str, tuple], streams: dict[str, list[Any]]) -> list[Trial]:
        grid_keys = [k for k in grid if k != "method"]
        points = [dict(zip(grid_keys, values)) for values in itertools.product(*(grid[k] for k in grid_keys))]
        trials = []
        for task in self.tasks:
            for routine in self.routines_of(grid):
                space = self.space_for(routine, grid)
                draw_seed = self.draws is not None and "seed" not in self.fixed and "seed" not in grid \
                    and "seed" not in space
                varied = tuple(sorted(set(space) | set(grid_keys) | ({"seed"} if draw_seed else set())))
                for point in points:
                    for draw in range(self.draws) if self.draws is not None else [None]:
                        params = {**self.fixed, **point}
                        if draw is not None:
                            params.update({name: streams[name][draw] for name in space})
                            if draw_seed:
                                params["seed"] = trial_seed(self.seed, task, routine, draw)
                        trials.append(Trial(task, routine, draw, _coerced(self.trainer, params), varied))
        return trials


def _coerced(trainer: Trainer, params: dict[str, Any]) -> dict[str, Any]:
    hints = typing.get_type_hints(trainer.config_class())
    return {k: _coerce(k, v, hints[k]) for k, v in params.items()}


def _base_type(hint: Any) -> Any:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0] if len(args) == 1 else hint
    return hint


def _coerce(key: str, value: Any, hint: Any) -> Any:
    """``value`` as the field's type (an int where a float is expected becomes a float)."""
    base = _base_type(hint)
    if base is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if base is int and isinstance(value, float) and value.is_integer():
        return int(value)  # total_steps = 3e5
    ok = {bool: lambda v: isinstance(v, bool), int: lambda v: isinstance(v, int) and not isinstance(v, bool),
          str: lambda v: isinstance(v, str)}.get(base, lambda v: True)
    if not ok(value):
        raise SpecError(f"{key}: expected {getattr(base, '__name__', base)}, got {value!r}")
    return value


def _field_key(section: str, key: str, trainer: Trainer, fields: Mapping[str, Any]) -> None:
    if key in trainer.reserved:
        raise SpecError(f"{section}.{key}: set by the sweep itself, not by a spec; remove it")
    if key not in fields:
        allowed = ", ".join(k for k in fields if k not in trainer.reserved)
        raise SpecError(f"{section}.{key}: unknown field of the {trainer.name} trainer's config; allowed: {allowed}")


def _table(data: Mapping[str, Any], key: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise SpecError(f"{key}: expected a table ([{key}] or {key} = {{ ... }}), got {value!r}")
    return dict(value)


def _int(data: Mapping[str, Any], key: str, default: Any, minimum: int | None = None) -> Any:
    value = data.get(key, default)
    if value is default:
        return value
    if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
        bound = f" >= {minimum}" if minimum is not None else ""
        raise SpecError(f"{key}: must be an integer{bound}, got {value!r}")
    return value


def _names(data: Mapping[str, Any], key: str) -> tuple[str, ...]:
    value = data[key]
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise SpecError(f"{key}: expected a non-empty list of names, got {value!r}")
    duplicates = sorted({v for v in value if value.count(v) > 1})
    if duplicates:
        raise SpecError(f"{key}: {', '.join(duplicates)} listed twice")
    return tuple(value)


def parse_spec(data: Mapping[str, Any], source: str = "spec") -> SweepSpec:
    """Validate a spec's TOML data and return the ``SweepSpec`` (or raise ``SpecError``)."""
    try:
        return _parse(data)
    except SpecError as err:
        raise SpecError(f"{source}: {err}") from None


def _parse(data: Mapping[str, Any]) -> SweepSpec:
    unknown = [k for k in data if k not in SPEC_KEYS]
    if unknown:
        raise SpecError(f"{unknown[0]}: unknown key; allowed: {', '.join(SPEC_KEYS)}")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise SpecError(f"name: required, a non-empty string (got {name!r})")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SpecError(f"description: expected a string, got {description!r}")

    if ("task" in data) == ("tasks" in data):
        raise SpecError("task: give exactly one of task = \"...\" or tasks = [...]")
    task_key = "task" if "task" in data else "tasks"
    tasks = _names(data, task_key)
    known = all_tasks()
    for task in tasks:
        if task not in known:
            raise SpecError(f"{task_key}: unknown task {task!r}; allowed: {', '.join(known)}")
    trainers = {known[t].name for t in tasks}
    if len(trainers) > 1:
        raise SpecError(f"{task_key}: coopnav and the grid tasks use different trainers; make one sweep for each")
    trainer = known[tasks[0]]
    fields = trainer.fields()
    hints = typing.get_type_hints(trainer.config_class())

    labelled = _grids(data)
    grids = tuple(_grid(label, table, trainer, fields, hints) for label, table in labelled)

    with_method = [label for (label, _), grid in zip(labelled, grids) if "method" in grid]
    if "routines" in data and with_method:
        raise SpecError("routines: give the routines either as routines = [...] or as grid.method, not both")
    if "routines" not in data and len(with_method) < len(grids):
        if not with_method:
            raise SpecError("routines: required (a list of routine names, or grid.method)")
        missing = next(label for (label, _), grid in zip(labelled, grids) if "method" not in grid)
        raise SpecError(f"{missing}.method: required in every grid when routines = [...] is not given")
    allowed = trainer.routines()
    if data.get("routines") == "all":  # every routine the installed trainer has
        routines = allowed
    elif "routines" in data:
        routines = _names(data, "routines")
        for routine in routines:
            if routine not in allowed:
                raise SpecError(f"routines: unknown routine {routine!r}; allowed: {', '.join(allowed)}")
    else:
        per_grid = []
        for (label, _), grid in zip(labelled, grids):
            names = _names({f"{label}.method": list(grid["method"])}, f"{label}.method")
            for routine in names:
                if routine not in allowed:
                    raise SpecError(f"{label}.method: unknown routine {routine!r}; allowed: {', '.join(allowed)}")
            per_grid.extend(names)
        routines = tuple(dict.fromkeys(per_grid))  # every grid's routines, in the order first named

    draws = _int(data, "draws", None, minimum=1)
    seed = _int(data, "seed", 0)
    sampler = data.get("sampler", "sweep")
    if sampler not in SAMPLERS:
        raise SpecError(f"sampler: unknown sampler {sampler!r}; allowed: {', '.join(SAMPLERS)}")

    fixed = _table(data, "fixed")
    grid = {key: values for g in grids for key, values in g.items()}  # every grid axis
    for key, value in fixed.items():
        _field_key("fixed", key, trainer, fields)
        if key in grid:
            raise SpecError(f"fixed.{key}: also in [grid]; a field is either fixed or a grid axis")
        fixed[key] = _coerce(f"fixed.{key}", value, hints[key])

    space: dict[str, Distribution] = {}
    if "space" in data:
        raw = _table(data, "space")
        if not raw:
            raise SpecError("space: is empty; leave [space] out for the paper's search space, "
                            "or give at least one hyperparameter")
        if draws is None:
            raise SpecError("space: a search space needs draws = N (how many random draws per routine)")
        for key, value in raw.items():
            _field_key("space", key, trainer, fields)
            for section, table in (("fixed", fixed), ("grid", grid)):
                if key in table:
                    raise SpecError(f"space.{key}: also in [{section}]; a field is fixed, a grid axis or searched")
            dist = _distribution(f"space.{key}", value)
            base = _base_type(hints[key])
            if isinstance(dist, Choice):
                dist = Choice(tuple(_coerce(f"space.{key}.choice", v, hints[key]) for v in dist.values))
            elif base is not (int if isinstance(dist, IntUniform) else float):
                raise SpecError(f"space.{key}: a {type(dist).__name__} draws numbers of the wrong type for this "
                                f"{getattr(base, '__name__', base)} field")
            if sampler == "released" and key in PAPER_SPACE:
                raise SpecError(f"space.{key}: sampler = \"released\" draws the paper's own {key} values; "
                                f"remove space.{key} or use sampler = \"sweep\"")
            space[key] = dist
    if sampler == "released" and trainer is not GRID:
        raise SpecError("sampler: \"released\" reproduces the released grid-task search; CoopNav has none")

    spec = SweepSpec(name=name, tasks=tasks, routines=routines, trainer=trainer, draws=draws, seed=seed,
                     sampler=sampler, fixed=fixed, space=space, grids=grids, description=description)
    _check_trials(spec)
    return spec


def _grids(data: Mapping[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """The spec's grids with the names errors call them by: ``grid`` for one ``[grid]`` table,
    ``grid[1]``, ``grid[2]``, ... for the tables of ``[[grid]]``."""
    value = data.get("grid", {})
    if isinstance(value, list):
        if not value:
            raise SpecError("grid: an empty list of grids; give one [[grid]] table per grid, or leave grid out")
        if len(value) == 1:
            return [("grid", _table({"grid": value[0]}, "grid"))]
        return [(f"grid[{i}]", _table({f"grid[{i}]": table}, f"grid[{i}]")) for i, table in enumerate(value, 1)]
    return [("grid", _table(data, "grid"))]


def _grid(label: str, grid: dict[str, Any], trainer: Trainer, fields: Mapping[str, Any],
          hints: Mapping[str, Any]) -> dict[str, tuple]:
    """One grid's axes, checked and coerced to the fields' types."""
    for key, values in grid.items():
        if key != "method":
            _field_key(label, key, trainer, fields)
        if not isinstance(values, list) or not values:
            raise SpecError(f"{label}.{key}: expected a non-empty list of values, got {values!r}")
        if key != "method":
            values = [_coerce(f"{label}.{key}", v, hints[key]) for v in values]
        if len({canonical_json(v) for v in values}) != len(values):
            raise SpecError(f"{label}.{key}: a value is listed twice")
        grid[key] = tuple(values)
    return grid


def _distribution(key: str, value: Any) -> Distribution:
    try:
        return parse_distribution(key, value)
    except ValueError as err:
        raise SpecError(str(err)) from None


def _check_trials(spec: SweepSpec) -> None:
    """Build every trial's config once, so that a bad value fails before anything trains."""
    trials = spec.trials()
    seen: dict[str, Trial] = {}
    for trial in trials:
        if trial.trial_id in seen:
            where = f"draw {trial.draw}" if trial.draw is not None else f"at {canonical_json(dict(trial.params))}"
            raise SpecError(f"trials: {trial.task}/{trial.routine} {where} repeats another trial's config"
                            + (" (two grids give the same trial)" if len(spec.grids) > 1 else ""))
        seen[trial.trial_id] = trial
    checked = set()
    for trial in trials:
        key = (trial.task, trial.routine, canonical_json({k: v for k, v in trial.params.items() if k != "seed"}))
        if key in checked:
            continue
        checked.add(key)
        try:
            spec.trainer.make_config(trial.task, trial.routine, dict(trial.params), Path("runs") / trial.dir_name, 1)
        except (ValueError, TypeError) as err:
            where = f"draw {trial.draw}" if trial.draw is not None else "its grid point"
            raise SpecError(f"{trial.task}/{trial.routine} ({where}): {err}") from None


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate the spec at ``path`` (a ``SpecError`` naming the file and the key)."""
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"{path}: no such spec file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise SpecError(f"{path}: not valid TOML: {err}") from None
    return parse_spec(data, source=str(path))

