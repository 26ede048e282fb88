"""The search space: distributions, the paper's space per routine (Table A.2), and the draws.

The paper (appendix A.7.1, Table A.2) searches, per routine, only the hyperparameters that had a
large effect in its preliminary experiments: the learning rate ``lr`` (log-uniform on
[1e-4, 0.5)), the first stage's share of training ``stage_split`` (uniform on [0.1, 0.9); for
two-stage routines, and for DAgger the length of its teacher-forcing decay) and ADVISOR's
temperature ``alpha`` (from {4, 8, 16, 32}). The environment seed is an implicit
hyperparameter: every random-search trial draws its own.

How values are drawn follows the released search script, which the appendix does not describe:
each hyperparameter has its own random stream, and draw k of every routine (and task) takes the
k-th value of each stream. So draw k of ``bc_then_ppo`` and draw k of ``advisor`` share their
learning rate; routines are compared on common random numbers. Draw k does not depend on how many
draws a sweep asks for, so a sweep can be extended from 10 to 50 draws and keep its first 10
trials. The environment seed is the one thing drawn per trial (the released script leaves it
to the trainer's random default); here it is a hash of (sweep seed, task, routine, k), so that
it is recorded and reproducible.

``sampler = "released"`` in a spec draws lr, stage_split and alpha exactly as the released script
did (NumPy's legacy generator seeded 1, 2 and 3, one stream per hyperparameter, regardless of the
sweep seed), so that draw k here has the hyperparameters of the paper's own draw k.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence, Union

import numpy as np

__all__ = ["LogUniform", "Uniform", "Choice", "IntUniform", "Distribution", "PAPER_SPACE", "TABLE_A2",
           "parse_distribution", "draw_stream", "released_stream", "trial_seed", "searched_for"]


def _exp(x: np.ndarray) -> list[float]:
    # math.exp, not np.exp: NumPy picks its exp by the CPU's instruction set and the two can differ
    # in the last bit (5 of the 50 released lr draws did, between two machines of this kind), which
    # changes a trial's id from one machine to the next.
    return [math.exp(v) for v in x.tolist()]


@dataclass(frozen=True)
class LogUniform:
    """Uniform in log space on [low, high)."""

    low: float
    high: float

    def sample(self, rng: np.random.Generator, size: int) -> list[float]:
        return _exp(rng.uniform(math.log(self.low), math.log(self.high), size))


@dataclass(frozen=True)
class Uniform:
    """Uniform on [low, high)."""

    low: float
    high: float

    def sample(self, rng: np.random.Generator, size: int) -> list[float]:
        return rng.uniform(self.low, self.high, size).tolist()


@dataclass(frozen=True)
class IntUniform:
    """A uniformly drawn integer in [low, high)."""

    low: int
    high: int

    def sample(self, rng: np.random.Generator, size: int) -> list[int]:
        return rng.integers(self.low, self.high, size).tolist()


@dataclass(frozen=True)
class Choice:
    """One of ``values``, each equally likely."""

    values: tuple

    def sample(self, rng: np.random.Generator, size: int) -> list[Any]:
        return [self.values[i] for i in rng.integers(0, len(self.values), size)]


Distribution = Union[LogUniform, Uniform, IntUniform, Choice]
KINDS = {"log_uniform": LogUniform, "uniform": Uniform, "int_uniform": IntUniform, "choice": Choice}

#: The paper's distributions (appendix A.7.1), identical in the released search script.
PAPER_SPACE: dict[str, Distribution] = {
    "lr": LogUniform(1e-4, 0.5),
    "stage_split": Uniform(0.1, 0.9),
    "alpha": Choice((4.0, 8.0, 16.0, 32.0)),
}

#: Table A.2: which hyperparameters each of the 15 routines searches (the released script agrees
#: routine by routine). ``stage_split`` is DAgger's decay length and the first stage's share.
TABLE_A2: dict[str, tuple[str, ...]] = {
    "ppo": ("lr",),
    "bc": ("lr",),
    "dagger": ("lr", "stage_split"),
    "bc_tf1": ("lr",),
    "bc_ppo": ("lr",),
    "bc_then_ppo": ("lr", "stage_split"),
    "dagger_then_ppo": ("lr", "stage_split"),
    "bc_tf1_then_ppo": ("lr", "stage_split"),
    "bc_demo": ("lr",),
    "bc_demo_ppo": ("lr",),
    "gail": ("lr",),
    "advisor": ("lr", "alpha"),
    "dagger_then_advisor": ("lr", "alpha", "stage_split"),
    "bc_tf1_then_advisor": ("lr", "alpha", "stage_split"),
    "advisor_demo_ppo": ("lr", "alpha"),
}


def searched_for(routine: str, overrides: Mapping[str, Distribution], paper_space: bool) -> dict[str, Distribution]:
    """The space one routine draws from.

    With ``paper_space`` (the grid tasks): the Table A.2 hyperparameters of ``routine`` with the
    paper's distributions, a spec's distribution replacing the paper's for the same name. Names
    that Table A.2 searches for some routine (lr, stage_split, alpha) stay limited to the routines
    that search them; any other name in ``overrides`` is searched by every routine. Without
    ``paper_space`` (CoopNav, which the paper does not search): ``overrides`` as they are.
    """
    if not paper_space:
        return dict(overrides)
    if routine not in TABLE_A2:
        raise ValueError(f"routine {routine!r} has no entry in Table A.2; known: {', '.join(TABLE_A2)}")
    space = {name: overrides.get(name, PAPER_SPACE[name]) for name in TABLE_A2[routine]}
    space.update({name: dist for name, dist in overrides.items() if name not in PAPER_SPACE})
    return space


def _stable_int(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")


def draw_stream(dist: Distribution, name: str, sweep_seed: int, draws: int) -> list[Any]:
    """The first ``draws`` values of hyperparameter ``name``'s stream (see the module docs)."""
    rng = np.random.default_rng([sweep_seed, _stable_int(name)])
    return dist.sample(rng, draws)


def released_stream(name: str, draws: int) -> list[Any]:
    """The first ``draws`` values of ``name`` as the released search script drew them."""
    if name == "lr":
        u = np.random.RandomState(1).rand(draws)
        return _exp(u * (math.log(0.5) - math.log(1e-4)) + math.log(1e-4))
    if name == "stage_split":
        return (np.random.RandomState(2).rand(draws) * 0.8 + 0.1).tolist()
    if name == "alpha":
        rng = np.random.RandomState(3)
        return [float(rng.choice([4.0, 8.0, 16.0, 32.0])) for _ in range(draws)]
    raise ValueError(f"the released sampler draws only lr, stage_split and alpha, not {name!r}")


def trial_seed(sweep_seed: int, task: str, routine: str, draw: int) -> int:
    """The environment seed of draw ``draw`` of ``routine`` on ``task``: in [0, 2**31)."""
    return _stable_int(f"{sweep_seed}/{task}/{routine}/{draw}") % 2**31


def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{key}: bounds must be finite numbers, got {value!r}")
    return value


def parse_distribution(key: str, table: Any) -> Distribution:
    """A distribution from its TOML form, e.g. ``{ log_uniform = [1e-4, 0.5] }``.

    ``key`` (e.g. ``space.lr``) names the entry in errors.
    """
    if not isinstance(table, Mapping) or len(table) != 1 or next(iter(table)) not in KINDS:
        raise ValueError(f"{key}: expected one of {{ {' | '.join(f'{k} = [...]' for k in KINDS)} }}, got {table!r}")
    kind, value = next(iter(table.items()))
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ValueError(f"{key}.{kind}: expected a list, got {value!r}")
    if kind == "choice":
        if not value:
            raise ValueError(f"{key}.choice: the list of values is empty")
        return Choice(tuple(value))
    if len(value) != 2:
        raise ValueError(f"{key}.{kind}: expected [low, high], got {value!r}")
    low, high = (_number(f"{key}.{kind}", v) for v in value)
    if not low < high:
        raise ValueError(f"{key}.{kind}: the interval [{low}, {high}) is empty (low must be < high)")
    if kind == "log_uniform" and low <= 0:
        raise ValueError(f"{key}.log_uniform: bounds must be > 0, got {value!r}")
    if kind == "int_uniform":
        if not all(isinstance(v, int) for v in value):
            raise ValueError(f"{key}.int_uniform: bounds must be integers, got {value!r}")
        return IntUniform(int(low), int(high))
    return KINDS[kind](float(low), float(high))
