"""The MastlError family: every error a user can cause is one of these.

Library code raises them and never prints or exits; the CLI turns them into one message on
stderr and exit code 2 (see mastl_cli/cli/main.py).
"""

from __future__ import annotations

from dataclasses import dataclass


class MastlError(Exception):
    """Base class: the message is a complete sentence meant for the user."""


@dataclass(frozen=True)
class Span:
    """Where a piece of a spec file sits: 1-based line and column, 0-based character offsets."""

    line: int
    column: int
    end_line: int
    end_column: int
    start: int
    end: int


def format_at(filename: str, source: str, span: Span, message: str, hint: str = "") -> str:
    """`FILE:LINE:COL: message`, the source line, a caret under the span, then the hint."""
    lines = source.splitlines() or [""]
    line_text = lines[span.line - 1] if 0 < span.line <= len(lines) else ""
    width = 1
    if span.end_line == span.line and span.end_column > span.column:
        width = span.end_column - span.column
    caret = " " * (span.column - 1) + "^" * width
    out = f"{filename}:{span.line}:{span.column}: {message}\n    {line_text}\n    {caret}"
    if hint:
        out += f"\n{hint}"
    return out


class SpecError(MastlError):
    """A problem in a .stl file, located at a span of its text."""

    def __init__(self, message: str, span: Span, filename: str = "<spec>", source: str = "",
                 hint: str = ""):
        self.message = message
        self.span = span
        self.filename = filename
        self.source = source
        self.hint = hint
        super().__init__(format_at(filename, source, span, message, hint))


class SpecSyntaxError(SpecError):
    """The text does not follow the grammar."""


class SpecSemanticError(SpecError):
    """The text parses but means nothing: unknown names, bad bounds, missing settings."""


class SpecTeamError(MastlError):
    """A file's named specs asked for in a way that does not fit them: one spec of a file with
    named specs, or a name the file does not define."""


class TraceError(MastlError):
    """A trace (CSV or array) that does not fit the spec."""


class InputFileError(MastlError):
    """A file the user named cannot be read or written."""


def read_user_file(path, what: str, binary: bool = False):
    """The contents of a file the user named (text, or bytes with `binary`); a missing,
    unreadable or non-UTF-8 file is an InputFileError that names `what` it should have been."""
    from pathlib import Path

    path = Path(path)
    try:
        return path.read_bytes() if binary else path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise InputFileError(f"{path} is a directory, not a {what}") from None
    except UnicodeDecodeError:
        raise InputFileError(f"{what} {path} is not UTF-8 text") from None
    except OSError as error:
        raise InputFileError(f"cannot read {what} {path}: {error.strerror}") from None
