"""Training recipes: a YAML file with the checkpoint metadata's keys, so that a recipe reads
like the metadata of the checkpoint it makes.

    env: dubins
    network: {cone_reach: 3.0}           # fields of the network config (GcbfConfig)
    training: {n_agents: 16, iterations: 4000, crowded_envs: 8}   # fields of TrainConfig

Every section is optional; what a recipe leaves out keeps the command's defaults.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from mastl_cli.errors import MastlError

SECTIONS = ("env", "network", "training", "about")


class RecipeError(MastlError):
    """A recipe file that cannot be read or names settings mastl does not have."""


def load_recipe(path: Path) -> dict:
    """The recipe in `path` as a dict with only SECTIONS keys; `network` and `training` are
    dicts (empty where the file has none)."""
    try:
        text = Path(path).read_text()
    except OSError as error:
        raise RecipeError(f"cannot read recipe {path}: {error.strerror}") from None
    try:
        recipe = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = getattr(error, "problem", None)
        raise RecipeError(f"recipe {path} is not valid YAML{where}"
                          + (f": {problem}" if problem else "")) from None
    recipe = {} if recipe is None else recipe
    if not isinstance(recipe, dict):
        raise RecipeError(f"recipe {path} must be a mapping with keys {', '.join(SECTIONS)}")
    unknown = sorted(set(recipe) - set(SECTIONS))
    if unknown:
        raise RecipeError(f"recipe {path} has unknown key {unknown[0]!r}; it may have "
                          f"{', '.join(SECTIONS)}")
    for section in ("network", "training"):
        recipe.setdefault(section, {})
        if not isinstance(recipe[section], dict):
            raise RecipeError(f"recipe {path}: {section} must be a mapping of settings")
    return recipe


def check_fields(path: Path, section: str, values: dict, known: dict) -> None:
    """Refuse a setting of `section` that is not in `known` (name -> default), or whose type
    differs from its default's (ints are accepted where floats are expected)."""
    for name, value in values.items():
        if name not in known:
            raise RecipeError(f"recipe {path}: {section} has no setting {name!r}; known: "
                              f"{', '.join(sorted(known))}")
        default = known[name]
        if isinstance(default, dict):
            if not isinstance(value, dict):
                raise RecipeError(f"recipe {path}: {section}.{name} must be a mapping")
            check_fields(path, f"{section}.{name}", value, default)
            continue
        expected = (int, float) if isinstance(default, float) else type(default)
        if isinstance(value, bool) != isinstance(default, bool) or not isinstance(value,
                                                                                  expected):
            raise RecipeError(f"recipe {path}: {section}.{name} must be a "
                              f"{type(default).__name__}, got {value!r}")
