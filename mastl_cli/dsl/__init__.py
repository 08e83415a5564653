"""The spec language: lark grammar, syntax tree with spans, semantic checks. No JAX here."""

from __future__ import annotations

from pathlib import Path

from mastl_cli.dsl.check import check
from mastl_cli.dsl.parser import parse
from mastl_cli.dsl.spec import Spec
from mastl_cli.errors import InputFileError


def parse_spec(text: str, filename: str = "<spec>") -> Spec:
    """Text of a .stl file -> checked Spec (SpecSyntaxError / SpecSemanticError on bad input)."""
    return check(parse(text, filename), text, filename)


def load_spec(path: str | Path) -> Spec:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(f"spec file {path} does not exist") from None
    except IsADirectoryError:
        raise InputFileError(f"{path} is a directory, not a spec file") from None
    except UnicodeDecodeError:
        raise InputFileError(f"spec file {path} is not UTF-8 text") from None
    except OSError as error:
        raise InputFileError(f"cannot read spec file {path}: {error.strerror}") from None
    return parse_spec(text, str(path))


__all__ = ["Spec", "check", "load_spec", "parse", "parse_spec"]
