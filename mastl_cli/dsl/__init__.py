"""The spec language: lark grammar, syntax tree with spans, semantic checks. No JAX here."""

from __future__ import annotations

from pathlib import Path

from mastl_cli.dsl.check import check
from mastl_cli.dsl.parser import parse
from mastl_cli.dsl.spec import Spec
from mastl_cli.errors import read_user_file


def parse_spec(text: str, filename: str = "<spec>") -> Spec:
    """Text of a .stl file -> checked Spec (SpecSyntaxError / SpecSemanticError on bad input)."""
    return check(parse(text, filename), text, filename)


def load_spec(path: str | Path) -> Spec:
    return parse_spec(read_user_file(path, "spec file"), str(path))


__all__ = ["Spec", "check", "load_spec", "parse", "parse_spec"]
