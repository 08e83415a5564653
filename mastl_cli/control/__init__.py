"""Controllers: (weights, state, params) -> actions; nominal here, GCBF+ in issue C."""

from mastl_cli.control.nominal import NominalController
from mastl_cli.envs import Env
from mastl_cli.errors import MastlError

CONTROLLERS = ("nominal",)


def get_controller(name: str, env: Env):
    """The controller called `name` for `env`, and its weights."""
    if name == "nominal":
        return NominalController(env), None
    raise MastlError(f"unknown controller '{name}'; choose one of {', '.join(CONTROLLERS)}")


__all__ = ["CONTROLLERS", "NominalController", "get_controller"]
