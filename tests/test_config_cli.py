"""The dataclass-to-command-line helper: types, Optional, bools, inf, help from the field docs."""

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal, Optional

import pytest

from coopnav_advisor import config_cli
from coopnav_advisor.maddpg import TrainConfig as CoopNavConfig
from coopnav_advisor.ppo import TrainConfig as GridConfig


@dataclass
class Options:
    """Options of a made-up tool.

    jobs: how many at once (from the class docstring)
    """

    spec: str = field(metadata={"positional": True, "help": "the spec file"})
    out: str = "runs"  # where to write (a trailing comment)
    jobs: int = 2
    rate: float = math.inf
    """Steps per second at most (an attribute docstring)."""
    limit: Optional[int] = None  # None: no limit
    verbose: bool = False
    mode: Literal["fast", "slow"] = "fast"
    address: Optional[str] = field(default=None, metadata={"cli": {"nargs": "?", "const": "local"}})


def parse(argv):
    return config_cli.from_args(Options, config_cli.build_parser(Options, prog="tool").parse_args(argv))


def test_defaults_and_types():
    o = parse(["a.toml"])
    assert o == Options(spec="a.toml")
    o = parse(["a.toml", "--out", "x", "--jobs", "4", "--rate", "2.5", "--limit", "7", "--verbose", "true",
               "--mode", "slow", "--address"])
    assert (o.out, o.jobs, o.rate, o.limit, o.verbose, o.mode, o.address) == ("x", 4, 2.5, 7, True, "slow", "local")
    assert parse(["a.toml", "--rate", "inf"]).rate == math.inf
    assert parse(["a.toml", "--rate=-inf"]).rate == -math.inf
    assert parse(["a.toml", "--limit", "none"]).limit is None
    assert parse(["a.toml", "--verbose", "0"]).verbose is False
    assert parse(["a.toml", "--verbose"]).verbose is True  # a bool flag alone is true
    assert parse(["a.toml", "--verbose", "--jobs", "3"]).verbose is True
    assert parse(["a.toml", "--address", "10.0.0.1:6379"]).address == "10.0.0.1:6379"


@pytest.mark.parametrize("argv, message", [
    (["a", "--jobs", "two"], "--jobs: invalid int value: 'two'"),
    (["a", "--verbose", "maybe"], "--verbose: expected true or false, got 'maybe'"),
    (["a", "--mode", "medium"], "--mode: invalid choice: 'medium'"),
    (["a", "--bogus", "1"], "unrecognized arguments: --bogus"),
    ([], "the following arguments are required: spec"),
])
def test_errors_name_the_flag(argv, message, capsys):
    with pytest.raises(SystemExit):
        parse(argv)
    assert message in capsys.readouterr().err


def test_help_from_every_kind_of_field_doc(capsys):
    with pytest.raises(SystemExit):
        parse(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for expected in ["Options of a made-up tool.", "the spec file", "where to write (a trailing comment) (default: runs)",
                     "how many at once (from the class docstring) (default: 2)",
                     "Steps per second at most (an attribute docstring). (default: inf)",
                     "None: no limit (default: None)", "--verbose [{true,false}]", "{fast,slow}"]:
        assert expected in text


def test_every_field_of_both_trainer_configs_becomes_a_flag():
    for cls in (GridConfig, CoopNavConfig):
        parser = config_cli.build_parser(cls)
        flags = {a.dest for a in parser._actions if a.option_strings and a.dest != "help"}
        assert flags == {f.name for f in dataclasses.fields(cls)}
        assert config_cli.from_args(cls, parser.parse_args([])) == cls()
    grid = config_cli.from_args(GridConfig, config_cli.build_parser(GridConfig).parse_args(
        ["--lr", "0.01", "--alpha", "none", "--clip-decay", "false", "--total-steps", "5000"]))
    assert (grid.lr, grid.alpha, grid.clip_decay, grid.total_steps) == (0.01, None, False, 5000)
    coop = config_cli.from_args(CoopNavConfig, config_cli.build_parser(CoopNavConfig).parse_args(
        ["--visibility", "inf", "--lr-decay", "none", "--method", "advisor"]))
    assert coop.visibility == math.inf and coop.lr_decay is None and coop.method == "advisor"
    docs = config_cli.field_docs(GridConfig)  # trailing comments of the grid config
    assert "parallel environments" in docs["num_envs"]
    assert "Cooperative" not in config_cli.field_docs(CoopNavConfig).get("steps", "")
    assert "environment steps" in config_cli.field_docs(CoopNavConfig)["steps"]  # its class docstring


def test_choices_and_exclude():
    parser = config_cli.build_parser(GridConfig, exclude=("name", "out_dir"), choices={"method": ("ppo", "bc")})
    assert "name" not in {a.dest for a in parser._actions}
    with pytest.raises(SystemExit):
        parser.parse_args(["--method", "advisor"])


def test_a_list_field_takes_one_or_more_values(capsys):
    @dataclass
    class Many:
        dirs: list[str] = field(metadata={"positional": True})
        seeds: list[int] = field(default_factory=lambda: [0])

    parser = config_cli.build_parser(Many)
    assert config_cli.from_args(Many, parser.parse_args(["a", "b"])) == Many(dirs=["a", "b"])
    assert config_cli.from_args(Many, parser.parse_args(["a", "--seeds", "3", "4"])).seeds == [3, 4]
    with pytest.raises(SystemExit):
        parser.parse_args(["a", "--seeds", "x"])
    assert "--seeds: invalid int value: 'x'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser.parse_args([])


def test_unparseable_field_type_is_a_clear_error():
    @dataclass
    class Bad:
        values: list = field(default_factory=list)

    with pytest.raises(TypeError, match=r"Bad.values: the command line cannot parse"):
        config_cli.build_parser(Bad)
