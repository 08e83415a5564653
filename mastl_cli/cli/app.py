"""The typer app: the one place where a MastlError becomes a message and exit code 2."""

from __future__ import annotations

import sys

import typer
from typer.core import TyperGroup

from mastl_cli import __version__
from mastl_cli.cli.compile_cmd import compile_command
from mastl_cli.cli.eval_cmd import eval_command, eval_merge_command
from mastl_cli.cli.eval_controller_cmd import eval_controller_command
from mastl_cli.cli.plan_cmd import plan_command
from mastl_cli.cli.render_cmd import render_command
from mastl_cli.cli.simulate_cmd import simulate_command
from mastl_cli.cli.train_cmd import train_command
from mastl_cli.cli.train_controller_cmd import train_controller_command
from mastl_cli.errors import MastlError, SpecError

USAGE_ERROR_EXIT_CODE = 2


class _MastlGroup(TyperGroup):
    """Runs subcommands; a MastlError is the user's to fix, so show it without a traceback."""

    def invoke(self, ctx: typer.Context):
        try:
            return super().invoke(ctx)
        except MastlError as error:
            # a located spec error already starts FILE:LINE:COL, as compilers print them
            located = isinstance(error, SpecError)
            typer.echo(str(error) if located else f"mastl: error: {error}", err=True)
            sys.stdout.flush()
            raise SystemExit(USAGE_ERROR_EXIT_CODE) from None


app = typer.Typer(
    cls=_MastlGroup,
    name="mastl",
    help="Safe multi-agent control from Signal Temporal Logic (STL) specifications.\n\n"
         "Write a task as a .stl file, compile it to a JAX robustness function, plan "
         "waypoints for N robots and run them with a safe controller.",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
    rich_markup_mode=None,
)


def _show_version(value: bool):
    if value:
        typer.echo(f"mastl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_show_version,
                                       is_eager=True, help="Print the version and exit.")):
    """Safe multi-agent control from Signal Temporal Logic (STL) specifications."""


app.command("compile")(compile_command)
app.command("train")(train_command)
app.command("plan")(plan_command)
app.command("eval")(eval_command)
app.command("eval-merge")(eval_merge_command)
app.command("simulate")(simulate_command)
app.command("render")(render_command)
app.command("train-controller")(train_controller_command)
app.command("eval-controller")(eval_controller_command)
