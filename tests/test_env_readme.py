"""The README's CoopNav examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def coopnav_examples() -> list[str]:
    text = README.read_text()
    match = re.search(r"^## CoopNav environment\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert match, "README has no 'CoopNav environment' section"
    return re.findall(r"```python\n(.*?)```", match.group(1), re.S)


@pytest.mark.parametrize("index", range(2))
def test_readme_coopnav_example_runs(index: int, capsys) -> None:
    examples = coopnav_examples()
    assert len(examples) == 2
    exec(compile(examples[index], f"README.md CoopNav example {index + 1}", "exec"), {})
    printed = capsys.readouterr().out
    assert ("(19,) (14,)" in printed) if index == 0 else ("(24, 14) (24,)" in printed)
