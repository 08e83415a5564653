#!/usr/bin/env python3
"""Writes man/mastl.1 and man/mastl-COMMAND.1 from the typer app (click-man cannot read
typer >= 0.26, so this walks typer.main.get_command(app) itself).

    python scripts/gen_man.py           # rewrite man/
    python scripts/gen_man.py --check   # exit 1 if man/ is stale
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from mastl_cli import __version__
from mastl_cli.cli.app import app

MAN_DIR = Path(__file__).resolve().parent.parent / "man"
HAND_WRITTEN = {"mastl-spec.5", "mastl-plan.5"}  # file formats: prose, kept by hand


def _roff(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace("-", "\\-")
    return "\n".join(("\\&" + line) if line.startswith((".", "'")) else line
                     for line in escaped.splitlines())


def _paragraphs(text: str) -> str:
    blocks = [" ".join(block.split()) for block in (text or "").strip().split("\n\n")]
    return "\n.PP\n".join(_roff(block) for block in blocks if block)


def _option_lines(command, ctx) -> list[str]:
    lines = []
    for param in command.get_params(ctx):
        if not isinstance(param, typer.core.TyperOption):
            continue
        record = param.get_help_record(ctx)
        if record is None:
            continue
        names, help_text = record
        lines += [".TP", f".B {_roff(names)}", _roff(" ".join(help_text.split())) or "."]
    return lines


def _page(title: str, command, ctx, see_also: list[str]) -> str:
    usage = " ".join(command.collect_usage_pieces(ctx))
    short = (command.get_short_help_str(limit=200) or "").rstrip(".")
    lines = [
        f'.TH {title.upper()} 1 "" "mastl {__version__}" "mastl manual"',
        ".SH NAME",
        f"{_roff(title)} \\- {_roff(short)}",
        ".SH SYNOPSIS",
        f".B {_roff(ctx.command_path)}",
        _roff(usage),
        ".SH DESCRIPTION",
        _paragraphs(command.help or ""),
    ]
    arguments = [p for p in command.get_params(ctx) if isinstance(p, typer.core.TyperArgument)]
    if arguments:
        lines.append(".SH ARGUMENTS")
        for argument in arguments:
            lines += [".TP", f".B {_roff(argument.metavar or argument.name.upper())}",
                      _roff(" ".join((argument.help or "").split())) or "."]
    if isinstance(command, typer.core.TyperGroup):
        lines.append(".SH COMMANDS")
        for name in sorted(command.list_commands(ctx)):
            sub = command.get_command(ctx, name)
            see = f" See \\fBmastl\\-{_roff(name)}\\fR(1)."
            lines += [".TP", f".B {_roff(name)}", _roff(sub.get_short_help_str(limit=200)) + see]
    options = _option_lines(command, ctx)
    if options:
        lines += [".SH OPTIONS", *options]
    if see_also:
        lines += [".SH SEE ALSO", ", ".join(f"\\fB{_roff(name)}\\fR({section})"
                                            for name, section in see_also)]
    return "\n".join(lines) + "\n"


def render_pages() -> dict[str, str]:
    """File name -> roff text for the top command and every subcommand."""
    root = typer.main.get_command(app)
    root_ctx = typer.Context(root, info_name="mastl", **root.context_settings)
    names = sorted(root.list_commands(root_ctx))
    pages = {"mastl.1": _page("mastl", root, root_ctx,
                              [(f"mastl-{name}", 1) for name in names]
                              + [("mastl-spec", 5), ("mastl-plan", 5)])}
    for name in names:
        command = root.get_command(root_ctx, name)
        ctx = typer.Context(command, info_name=name, parent=root_ctx)
        pages[f"mastl-{name}.1"] = _page(f"mastl-{name}", command, ctx,
                                         [("mastl", 1), ("mastl-spec", 5)])
    return pages


def stale_pages(pages: dict[str, str]) -> list[str]:
    """Names of pages that differ from man/, or that man/ has but the CLI no longer does."""
    stale = [name for name, text in pages.items()
             if not (MAN_DIR / name).is_file() or (MAN_DIR / name).read_text() != text]
    generated = {p.name for p in MAN_DIR.glob("mastl*.[0-9]")} - HAND_WRITTEN
    return sorted(set(stale) | (generated - set(pages)))


def main(argv: list[str]) -> int:
    pages = render_pages()
    if "--check" in argv:
        stale = stale_pages(pages)
        if stale:
            print(f"man/ is stale: {', '.join(stale)}; run python scripts/gen_man.py",
                  file=sys.stderr)
            return 1
        return 0
    MAN_DIR.mkdir(exist_ok=True)
    for old in set(p.name for p in MAN_DIR.glob("mastl*.[0-9]")) - HAND_WRITTEN - set(pages):
        (MAN_DIR / old).unlink()
    for name, text in pages.items():
        (MAN_DIR / name).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
