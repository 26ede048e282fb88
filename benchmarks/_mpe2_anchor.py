"""The mpe2 simple_spread the benchmarks run beside this project (their anchor).

mpe2 1.2 ships ``simple_spread_v4`` only, older mpe2 ``simple_spread_v3`` only; the physics of
the two are the same, so either serves as the anchor. Imported by the scripts next to it.
"""

from __future__ import annotations

import importlib


def simple_spread():
    """``(name, module)`` of the newest mpe2 simple_spread installed; a clear error without mpe2."""
    for version in ("simple_spread_v4", "simple_spread_v3"):
        try:
            return version, importlib.import_module(f"mpe2.{version}")
        except ModuleNotFoundError as err:
            if err.name == "mpe2":
                raise ModuleNotFoundError(
                    "the benchmarks run mpe2 as their anchor: pip install -e '.[test]'"
                ) from err
    raise ModuleNotFoundError("mpe2 has neither simple_spread_v4 nor simple_spread_v3")
