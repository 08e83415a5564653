"""`mastl compile`: check a spec, print it, and optionally score a trace against it."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from mastl_cli.cli.render import print_json, stderr_console, stdout_console
from mastl_cli.dsl import load_spec
from mastl_cli.dsl import spec as s
from mastl_cli.dsl.serialize import json_number, spec_to_dict
from mastl_cli.errors import MastlError
from mastl_cli.io.trace_csv import read_trace


def compile_command(
    spec_path: Path = typer.Argument(..., metavar="SPEC", help="The .stl file to compile."),
    trace: Optional[Path] = typer.Option(
        None, "--trace", metavar="TRACE.csv",
        help="A CSV trace (header naming x,y; one row per plan step): print its robustness "
             "at t=0."),
    smooth: Optional[float] = typer.Option(
        None, "--smooth", metavar="TEMP",
        help="Use smooth robustness at this temperature (> 0) instead of the exact value."),
    operator: str = typer.Option(
        "logsumexp", "--operator", metavar="OP",
        help="Smooth max/min: logsumexp, or softmax (the softmax-weighted mean of the "
             "paper's code)."),
    spec_name: Optional[str] = typer.Option(
        None, "--spec-name", metavar="NAME",
        help="With --trace, the named spec to score it on (required for a file with named "
             "specs, `spec NAME = ...`)."),
    as_json: bool = typer.Option(False, "--json",
                                 help="Print one JSON object on stdout instead of text."),
):
    """Check a spec and print its formula (constants folded), regions, horizon and plan; for a
    file with named specs, each one with its horizon.

    With --trace, print the robustness of the trace at t=0 (exact, or smooth with --smooth).
    Errors in the file are shown as FILE:LINE:COL with the line and a caret.
    """
    from mastl_cli.stl import SMOOTH_OPERATORS  # JAX loads only when a trace is scored

    if operator not in SMOOTH_OPERATORS:
        raise MastlError(f"unknown --operator '{operator}'; choose one of "
                         f"{', '.join(SMOOTH_OPERATORS)}")
    if smooth is not None and not smooth > 0:
        raise MastlError(f"--smooth takes a temperature above 0, not {smooth:g}")
    spec = load_spec(spec_path)
    notes = stderr_console()
    for warning in spec.warnings:
        notes.print(f"warning: {warning}")
    if trace is None:
        if as_json:
            print_json(spec_to_dict(spec))
        else:
            _print_spec(spec)
        return
    if spec.is_team and spec_name is None:
        raise MastlError(f"{spec_path} holds named specs ({', '.join(spec.names)}); say which "
                         "one to score the trace on with --spec-name NAME")
    if spec_name is not None:
        spec = spec.member(spec_name)
    values = read_trace(trace)
    if len(values) != spec.plan.length + 1:
        notes.print(f"note: the trace has {len(values)} rows; the plan has "
                    f"{spec.plan.length + 1} waypoints")
    robustness = _robustness(spec, values, smooth, operator)
    if as_json:
        print_json({
            "robustness": json_number(robustness),
            "satisfied": robustness >= 0,
            "mode": "exact" if smooth is None else "smooth",
            "temperature": smooth,
            "operator": None if smooth is None else operator,
            "steps": len(values),
            "spec": str(spec_path),
            "spec_name": spec_name,
            "sha256": spec.sha256,
        })
        return
    mode = "exact" if smooth is None else f"smooth, {operator} at temperature {smooth:g}"
    verdict = "satisfied" if robustness >= 0 else "violated"
    stdout_console().print(f"robustness at t=0 ({mode}): {robustness:.6g}  ({verdict})")


def _robustness(spec: s.Spec, values, smooth: float | None, operator: str) -> float:
    import jax

    from mastl_cli.stl import compile_spec

    with jax.enable_x64(True):  # a user's trace is scored in double precision
        compiled = compile_spec(spec)
        return float(compiled.robustness(jax.numpy.asarray(values), smooth, operator))


def _print_spec(spec: s.Spec) -> None:
    console = stdout_console()
    horizon = spec.horizon
    console.print(f"[bold]spec[/bold] {spec.filename}  (sha256 {spec.sha256[:12]})")
    if spec.is_team:
        for name, formula in zip(spec.names, spec.formulas):
            reach = s.horizon(formula)
            console.print(f"spec {name}: {s.format_formula(formula)}  (horizon "
                          f"{'unbounded' if reach is None else reach} plan steps)")
    else:
        console.print(f"formula: {s.format_formula(spec.formula)}")
    console.print(f"plan:    length {spec.plan.length} ({spec.plan.length + 1} waypoints "
                  f"0..{spec.plan.length}), interval {spec.plan.interval} env steps")
    console.print(f"horizon: {'unbounded' if horizon is None else horizon} plan steps")
    if spec.constants:
        console.print("constants: " + ", ".join(f"{name} = {s.format_number(value)}"
                                                for name, value in spec.constants))
    table = Table("region", "shape", title=None, box=None, show_edge=False)
    for region in spec.regions:
        table.add_row(region.name, s.format_region(region))
    if spec.regions:
        console.print(table)
