"""A command line made from a dataclass: one flag per field, help from the field's own docs.

    @dataclass
    class Options:
        out: str = "runs"  # where to write
        jobs: int = 2
        verbose: bool = False

    parser = build_parser(Options, prog="tool")
    options = from_args(Options, parser.parse_args(["--jobs", "4", "--verbose", "true"]))

Rules, the same for every field:

- ``--total-steps`` for ``total_steps``; a field with ``metadata={"positional": True}`` is a
  positional argument instead. A field without a default is required.
- The type comes from the annotation: ``int``, ``float`` (``inf`` parses; write ``--flag=-inf`` for minus infinity),
  ``str``, ``bool`` (``--flag true|false``, also 1/0 and yes/no; ``--flag`` alone is true), ``Optional[X]`` (``none``
  gives None), ``Literal[...]`` (its values become the choices), ``list[X]`` (one or more
  values: ``--seeds 0 1 2``).
- Help comes from, in order: ``metadata["help"]``, a string literal right below the field (an
  attribute docstring), a trailing ``# comment`` on the field's line, or a ``name: text`` line
  of the class docstring. The default is appended (unless the help already speaks of it).
- Flags that are not given keep the dataclass's default (``from_args`` sees only given flags).
- ``metadata={"cli": {...}}`` passes extra ``argparse`` keyword arguments (``nargs``, ``const``,
  ``choices``, ``metavar``) for the rare field that needs them.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import math
import textwrap
import tokenize
import types
import typing
from typing import Any, Iterable, Mapping

__all__ = ["build_parser", "add_dataclass_arguments", "from_args", "field_docs", "parse_bool"]


def parse_bool(text: str) -> bool:
    """``true/false``, ``1/0``, ``yes/no`` (any case) as a bool; anything else is an error."""
    lowered = text.lower()
    if lowered in ("1", "true", "yes"):
        return True
    if lowered in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _optional(parse):
    def parse_or_none(text: str):
        return None if text.lower() == "none" else parse(text)

    parse_or_none.__name__ = getattr(parse, "__name__", "value")  # argparse names it in errors
    return parse_or_none


def _class_source_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings and trailing comments of the fields, read from the class's source."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # classes made at run time have no source
        return {}
    docs: dict[str, str] = {}
    body = ast.parse(source).body[0].body
    for node, after in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(after, ast.Expr) and isinstance(getattr(after, "value", None), ast.Constant) \
                    and isinstance(after.value.value, str):
                docs[node.target.id] = inspect.cleandoc(after.value.value)
    lines = source.splitlines()
    comments = {tok.start[0]: tok.string.lstrip("#").strip()
                for tok in tokenize.generate_tokens(io.StringIO(source).readline) if tok.type == tokenize.COMMENT}
    for node in body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id not in docs:
            line = node.end_lineno or node.lineno
            if line in comments and lines[line - 1].split("#")[0].strip():
                docs[node.target.id] = comments[line]
    return docs


def field_docs(cls: type) -> dict[str, str]:
    """Each field's documentation, from the sources listed in this module's docstring."""
    names = [f.name for f in dataclasses.fields(cls)]
    docs = {}
    for line in inspect.cleandoc(cls.__doc__ or "").splitlines():  # "name: text" lines
        head, sep, text = line.partition(":")
        for name in (n.strip() for n in head.split("/")):
            if sep and name in names and text.strip() and name not in docs:
                docs[name] = text.strip()
    docs.update(_class_source_docs(cls))
    for f in dataclasses.fields(cls):
        if "help" in f.metadata:
            docs[f.name] = f.metadata["help"]
    return docs


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


def _show(value: Any) -> str:
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return str(value)


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type, *, exclude: Iterable[str] = (),
                            choices: Mapping[str, Iterable[Any]] | None = None) -> argparse.ArgumentParser:
    """Add one argument per field of ``cls`` (except ``exclude``) to ``parser``; return it.

    ``choices`` restricts a field's values (e.g. a routine name to the trainer's list).
    """
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    choices = dict(choices or {})
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        hint = hints[f.name]
        args = typing.get_args(hint)
        optional = typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args
        base = next((a for a in args if a is not type(None)), hint) if optional else hint
        kwargs: dict[str, Any] = {}
        if typing.get_origin(base) is list and typing.get_args(base):  # list[X]: one or more values
            kwargs["nargs"] = "+"
            base = typing.get_args(base)[0]
        if typing.get_origin(base) is typing.Literal:
            kwargs["choices"] = list(typing.get_args(base))
            base = type(kwargs["choices"][0])
        if base is bool:
            parse, kwargs["metavar"] = parse_bool, "{true,false}"
            if not optional:  # ``--flag`` alone means true
                kwargs.update(nargs="?", const=True)
        elif base in (int, float, str):
            parse = base
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: the command line cannot parse a field of type {hint}")
        kwargs["type"] = _optional(parse) if optional else parse
        if f.name in choices:
            kwargs["choices"] = list(choices[f.name])
        default = _default_of(f)
        help_text = docs.get(f.name, "")
        if default is not dataclasses.MISSING and "default" not in help_text:
            help_text = f"{help_text} (default: {_show(default)})".strip()
        kwargs["help"] = help_text.replace("%", "%%")
        kwargs.update(f.metadata.get("cli", {}))
        if f.metadata.get("positional"):
            if default is not dataclasses.MISSING:
                kwargs.setdefault("nargs", "?")
                kwargs["default"] = argparse.SUPPRESS
            parser.add_argument(f.name, **kwargs)
        else:
            kwargs["default"] = argparse.SUPPRESS  # not given: the dataclass default applies
            kwargs["required"] = default is dataclasses.MISSING
            kwargs["dest"] = f.name
            parser.add_argument("--" + f.name.replace("_", "-"), **kwargs)
    return parser


def build_parser(cls: type, *, prog: str | None = None, description: str | None = None,
                 exclude: Iterable[str] = (), choices: Mapping[str, Iterable[Any]] | None = None,
                 **parser_kwargs: Any) -> argparse.ArgumentParser:
    """A new ``ArgumentParser`` with one argument per field of ``cls`` (see the module docs)."""
    if description is None:
        description = inspect.cleandoc(cls.__doc__ or "").split("\n\n")[0] or None
    parser = argparse.ArgumentParser(prog=prog, description=description, **parser_kwargs)
    return add_dataclass_arguments(parser, cls, exclude=exclude, choices=choices)


def from_args(cls: type, namespace: argparse.Namespace | Mapping[str, Any], **overrides: Any) -> Any:
    """An instance of ``cls`` from the fields present in ``namespace`` (others keep their defaults)."""
    given = vars(namespace) if isinstance(namespace, argparse.Namespace) else dict(namespace)
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in given.items() if k in names}, **overrides)
