"""A run killed mid-training, for the resume tests: a function that raises on its n-th call."""

from __future__ import annotations

from typing import Any


def kill_at_call(monkeypatch, module: Any, name: str, n: int) -> Any:
    """Replace ``module.name`` by a wrapper that raises ``KeyboardInterrupt`` on call ``n``; returns
    the original, so that the test can put it back before resuming."""
    real, calls = getattr(module, name), {"n": 0}

    def dies(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == n:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, dies)
    return real
