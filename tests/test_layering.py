"""The design's one direction of data flow, checked on the import statements themselves."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "coopnav_advisor"


def imports_of(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def modules(sub: str) -> list[Path]:
    target = PACKAGE / sub
    return [target] if target.suffix == ".py" else sorted(target.rglob("*.py"))


LEARNING = ("torch", "coopnav_advisor.maddpg", "coopnav_advisor.ppo", "coopnav_advisor.critics",
            "coopnav_advisor.losses", "coopnav_advisor.actors", "coopnav_advisor.teachers")


@pytest.mark.parametrize("sub, forbidden", [
    ("envs", LEARNING),
    ("grid", LEARNING),
    ("losses.py", ("coopnav_advisor", "numpy")),
    ("maddpg", ("coopnav_advisor.ppo",)),
    ("ppo", ("coopnav_advisor.maddpg",)),
    ("actors.py", ("coopnav_advisor.maddpg", "coopnav_advisor.ppo")),
    ("evaluation.py", ("coopnav_advisor.maddpg", "coopnav_advisor.ppo")),
    ("teachers", ("coopnav_advisor.maddpg", "coopnav_advisor.ppo")),
    # experiments/ sits on top: nothing below it reaches up into it
    *((sub, ("coopnav_advisor.experiments",)) for sub in (
        "envs", "grid", "maddpg", "ppo", "critics", "teachers", "actors.py", "evaluation.py", "checkpoint.py",
        "losses.py", "config_cli.py", "plotting.py", "cli.py")),
    ("config_cli.py", ("coopnav_advisor", "torch")),
])
def test_imports_flow_one_way(sub, forbidden):
    for path in modules(sub):
        bad = {name for name in imports_of(path) for f in forbidden if name == f or name.startswith(f + ".")}
        assert not bad, f"{path.relative_to(PACKAGE.parent)} imports {sorted(bad)}"


def test_critics_import_nothing_of_the_project_but_its_compiled_code():
    for path in modules("critics"):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.update(f"{node.module}.{alias.name}" for alias in node.names)
        project = {name for name in names if name.split(".")[0] == "coopnav_advisor"}
        assert project <= {"coopnav_advisor.kernels"}, f"{path.relative_to(PACKAGE.parent)} imports {sorted(project)}"
