"""Training recipes: a YAML file with the checkpoint metadata's keys, so that a recipe reads
like the metadata of the checkpoint it makes.

    env: dubins
    network: {cone_reach: 3.0}           # fields of the network config (GcbfConfig)
    training: {n_agents: 16, iterations: 4000, crowded_envs: 8}   # fields of TrainConfig

Every section is optional; what a recipe leaves out keeps the command's defaults. A
checkpoint's metadata.json is a recipe too: the keys only a checkpoint records (its hashes,
command, timings) are ignored. `--set KEY=VALUE` settings (parse_setting) override a recipe's.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import yaml

from mastl_cli.errors import MastlError

SECTIONS = ("env", "network", "training", "about")
# what a checkpoint's metadata.json records besides a recipe's sections
CHECKPOINT_KEYS = ("format", "format_version", "kind", "mastl_version", "spec", "controller",
                   "iterations_done", "training_time_s", "command", "hardware", "files",
                   "validation")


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
    unknown = sorted(set(recipe) - set(SECTIONS) - set(CHECKPOINT_KEYS))
    if unknown:
        raise RecipeError(f"recipe {path} has unknown key {unknown[0]!r}; it may have "
                          f"{', '.join(SECTIONS)}")
    for section in ("network", "training"):
        recipe.setdefault(section, {})
        if not isinstance(recipe[section], dict):
            raise RecipeError(f"recipe {path}: {section} must be a mapping of settings")
    return {key: value for key, value in recipe.items() if key in SECTIONS}


def load_checked_recipe(path: Path, env_name: str, known: dict[str, dict],
                        optional: dict[str, frozenset[str]] | None = None) -> dict:
    """load_recipe(path), refused with one sentence if it is for another env or a setting of
    a section in `known` (section -> name -> default) is unknown or of the wrong type."""
    recipe = load_recipe(path)
    if recipe.get("env", env_name) != env_name:
        raise RecipeError(f"recipe {path} is for env {recipe['env']!r}; pass --env "
                          f"{recipe['env']} or another recipe")
    for section, defaults in known.items():
        check_fields(f"recipe {path}", section, recipe[section], defaults,
                     (optional or {}).get(section, frozenset()))
    return recipe


def check_fields(where: str, section: str, values: dict, known: dict,
                 optional: frozenset[str] = frozenset()) -> None:
    """Refuse (naming `where`, e.g. "recipe FILE") a setting of `section` that is not in
    `known` (name -> default), or whose type differs from its default's: ints are accepted
    where floats are expected, lists where tuples are, and None for the names in `optional`
    (an optional setting whose default is None takes a number)."""
    for name, value in values.items():
        if name not in known:
            raise RecipeError(f"{where}: {section} has no setting {name!r}; known: "
                              f"{', '.join(sorted(known))}")
        default = known[name]
        if isinstance(default, dict):
            if not isinstance(value, dict):
                raise RecipeError(f"{where}: {section}.{name} must be a mapping")
            check_fields(where, f"{section}.{name}", value, default)
            continue
        if value is None and name in optional:
            continue
        if default is None and name in optional:
            expected, shown = (int, float), "number or null"
        elif isinstance(default, tuple):
            expected, shown = (list, tuple), "list"
        else:
            expected = (int, float) if isinstance(default, float) else type(default)
            shown = type(default).__name__
        if isinstance(value, bool) != isinstance(default, bool) or not isinstance(value,
                                                                                  expected):
            raise RecipeError(f"{where}: {section}.{name} must be a {shown}, got {value!r}")


def optional_fields(config_class) -> frozenset[str]:
    """The fields of a dataclass that may be None (annotated `X | None`)."""
    return frozenset(f.name for f in fields(config_class) if "None" in str(f.type))


def parse_setting(text: str, sections: dict[str, dict]) -> tuple[tuple[str, ...], object]:
    """A --set KEY=VALUE as (path, value): KEY is SECTION.NAME (e.g. training.steps or
    network.gnn.width) or a bare NAME found in exactly one of `sections` (name -> known
    settings); VALUE is read as YAML (3, 0.5, [0.5, 0.8], null, reach)."""
    key, equals, raw = text.partition("=")
    key = key.strip()
    if not equals or not key:
        raise RecipeError(f"--set {text!r} must be KEY=VALUE, e.g. --set lambda_length=0.1")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise RecipeError(f"--set {key}: {raw!r} is not a value (a number, list, null or "
                          "word)") from None
    parts = tuple(key.split("."))
    if parts[0] not in sections:
        owners = [name for name, known in sections.items() if parts[0] in known]
        if not owners:
            raise RecipeError(f"--set {key}: there is no setting {parts[0]!r} in "
                              f"{' or '.join(sections)} (the checkpoint metadata's keys)")
        if len(owners) > 1:
            raise RecipeError(f"--set {key}: both {' and '.join(owners)} have a setting "
                              f"{parts[0]!r}; spell it SECTION.NAME, e.g. "
                              f"{owners[0]}.{parts[0]}")
        parts = (owners[0], *parts)
    known = sections[parts[0]]
    for depth, name in enumerate(parts[1:-1], start=1):
        if not isinstance(known.get(name), dict):
            raise RecipeError(f"--set {key}: {'.'.join(parts[:depth])} has no group {name!r}")
        known = known[name]
    if len(parts) < 2 or parts[-1] not in known:
        raise RecipeError(f"--set {key}: {'.'.join(parts[:-1])} has no setting "
                          f"{parts[-1]!r}; known: {', '.join(sorted(known))}")
    return parts, value


def apply_setting(recipe: dict, parts: tuple[str, ...], value) -> None:
    """Put `value` at recipe[parts[0]][parts[1]]... (creating groups on the way)."""
    target = recipe
    for name in parts[:-1]:
        target = target.setdefault(name, {})
    target[parts[-1]] = value
