"""What every training command does with --resume: a resumed run keeps every setting it was
started with, so it goes on bit-for-bit."""

from __future__ import annotations

import shlex
from pathlib import Path

import typer

from mastl_cli.errors import MastlError


def resumed_settings(resume: Path, out: Path | None, *, kind: str, noun: str, command: str,
                     config_class, steps_field: str, steps: int | None):
    """(metadata, training config) of the checkpoint in `resume`, refused with one sentence
    if it is of another kind, was made with settings this mastl does not know, or the user
    asks for another number of steps (the learning-rate schedule depends on it)."""
    from mastl_cli.io.checkpoint import CheckpointError, read_metadata

    if out is not None and out != resume:
        raise MastlError("--resume continues in its own directory; leave out --out")
    recorded = read_metadata(resume)
    if recorded["kind"] != kind:
        raise CheckpointError(f"{resume} holds a {recorded['kind']}, not a {noun}; pass a "
                              f"directory made by {command}")
    try:
        config = config_class(**recorded["training"])
    except TypeError:
        raise CheckpointError(f"{resume} was made by a mastl with other training settings; "
                              "train afresh with --out instead of --resume") from None
    started_with = getattr(config, steps_field)
    if steps is not None and steps != started_with:
        raise MastlError(f"{resume} was started with --steps {started_with}; a resumed run "
                         "keeps it (its learning-rate schedule depends on it)")
    return recorded, config


def command_line(ctx: typer.Context) -> str:
    """The command with every option spelled out, to record how a checkpoint was made."""
    words = ctx.command_path.split()
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if value is None or param.name == "resume":
            continue
        if param.param_type_name == "argument":
            words.append(str(value))
        elif getattr(param, "multiple", False):  # a repeatable option: once per value
            for item in value:
                words += [param.opts[0], *(map(str, item) if isinstance(item, tuple)
                                           else [str(item)])]
        elif isinstance(value, tuple):  # an option of several values, e.g. START END
            words += [param.opts[0], *map(str, value)]
        else:
            words += [param.opts[0], str(value)]
    return shlex.join(words)
