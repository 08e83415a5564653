"""Shared test helpers: a seeded random STL formula generator and random traces, the tiny
trained models the CLI tests share, and the run's set-up (a JAX compilation cache, and the
xdist groups that keep each module on one worker, longest first).

The generator emits one random formula twice: as mastl spec text (parsed by
mastl_cli.dsl.parse_spec) and as rtamt specification text with the same meaning, so the two
implementations can be compared on the same trace. Everything is driven by a plain NumPy RNG,
so a failing case is reproduced by its seed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from tests.xla_flags import SUITE_XLA_FLAGS

# Set before jax starts its backend; the environment carries them into the workers and the
# subprocesses the tests start.
os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""), *SUITE_XLA_FLAGS]).strip()

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

from mastl_cli.cli.app import app

# A window bound beyond every test trace (at most 25 steps): rtamt has no `inf`, so an
# unbounded upper bound is written as this, and the constants true / false become empty
# windows starting here (rtamt has no true / false either). Kept small: rtamt's cost grows
# with the window.
FAR = 40
# Compilations cheaper than this are not worth a cache file (most eager op-by-op kernels).
CACHE_MIN_COMPILE_S = 0.2


def pytest_configure(config):
    """A persistent JAX compilation cache in the run's own .pytest_cache folder: on two cores
    most of the suite's time is XLA compiling, and many tests (and the subprocesses some of
    them start) compile the same programs again. Set before any test compiles; the
    environment variables carry it into subprocesses."""
    cache = Path(config.rootpath) / ".pytest_cache" / "jax-compilation"
    settings = {"jax_compilation_cache_dir": str(cache),
                "jax_persistent_cache_min_compile_time_secs": CACHE_MIN_COMPILE_S,
                "jax_persistent_cache_min_entry_size_bytes": 0}
    for name, value in settings.items():
        os.environ[name.upper()] = str(value)
        jax.config.update(name, value)


@dataclass(frozen=True)
class Region:
    name: str
    kind: str  # "box", "ball", "diamond"
    center: tuple[float, float]
    size: tuple[float, float] | float  # (width, height) for a box, a radius otherwise

    def mastl(self) -> str:
        cx, cy = self.center
        if self.kind == "box":
            w, h = self.size
            size = repr(w) if w == h else f"({w!r}, {h!r})"
            return f"region {self.name} = box(center=({cx!r}, {cy!r}), size={size})"
        return f"region {self.name} = {self.kind}(center=({cx!r}, {cy!r}), radius={self.size!r})"

    def rtamt(self) -> str:
        cx, cy = self.center
        dx, dy = f"(x - ({cx!r}))", f"(y - ({cy!r}))"
        if self.kind == "box":
            w, h = self.size
            return f"((abs{dx} <= {w / 2!r}) and (abs{dy} <= {h / 2!r}))"
        if self.kind == "diamond":
            return f"((abs{dx} + abs{dy}) <= {self.size!r})"
        return f"(sqrt(({dx}*{dx}) + ({dy}*{dy})) <= {self.size!r})"


@dataclass(frozen=True)
class Case:
    """One random formula: a complete mastl spec file and the same formula for rtamt."""

    spec_text: str
    rtamt_text: str
    header: str  # the spec file without its `spec =` line
    regions: tuple[Region, ...]
    has_constant: bool
    has_unbounded: bool


_OPERATORS = ("not", "and", "or", "implies", "eventually", "always", "until")


class FormulaGenerator:
    """Random formulas of depth <= max_depth over random box / ball / diamond regions."""

    def __init__(self, seed: int, max_depth: int = 4, constants: bool = True,
                 unbounded: bool = True, lowers=None, widths=None):
        """lowers / widths: the window lower bounds and widths (upper - lower) to draw from.

        Left None they are drawn from 0..8 and 0..12 with occasional large values (windows
        that start past the end of the trace or outlast it). Naming a few fixed values keeps
        the number of distinct array shapes small, which keeps eager JAX evaluation fast.
        """
        self.rng = np.random.default_rng(seed)
        self.max_depth = max_depth
        self.constants = constants
        self.unbounded = unbounded
        self.lowers = lowers
        self.widths = widths

    # ------------------------------------------------------------------ numbers
    def _grid(self, low: float, high: float, step: float = 0.25) -> float:
        """A multiple of step in [low, high]: exact in binary and in decimal text."""
        return float(self.rng.integers(round(low / step), round(high / step) + 1) * step)

    def regions(self) -> tuple[Region, ...]:
        kinds = ["box", "ball", "diamond"] + list(self.rng.choice(["box", "ball", "diamond"], 2))
        out = []
        for i, kind in enumerate(kinds):
            center = (self._grid(-1.0, 3.0), self._grid(-1.0, 3.0))
            if kind == "box":
                w = self._grid(0.25, 2.0)
                h = w if self.rng.random() < 0.4 else self._grid(0.25, 2.0)
                size = (w, h)
            else:
                size = self._grid(0.25, 1.5)
            out.append(Region(f"R{i}", str(kind), center, size))
        return tuple(out)

    # ------------------------------------------------------------------ predicates
    def _linear(self) -> tuple[str, str]:
        """A sum of 1-3 terms: mastl text written in varied ways, rtamt text spelled out."""
        count = int(self.rng.integers(1, 4))
        mastl_parts: list[str] = []
        rtamt_terms: list[str] = []
        for k in range(count):
            var = str(self.rng.choice(["x", "y", "1"]))
            coef = self._grid(-2.0, 2.0, 0.5)
            if coef == 0.0:
                coef = 1.0
            style = int(self.rng.integers(0, 4))
            magnitude = abs(coef)
            if var == "1":
                body = repr(magnitude) if style != 3 else f"{magnitude * 2!r}/2"
            elif magnitude == 1.0 and style < 2:
                body = var
            elif style == 3:
                body = f"{var}/{1 / magnitude!r}" if magnitude in (0.5, 1.0, 2.0) else \
                    f"{magnitude!r}*{var}"
            elif style == 2:
                body = f"{var}*{magnitude!r}"
            else:
                body = f"{magnitude!r}*{var}"
            sign = "-" if coef < 0 else "+"
            if k == 0:
                mastl_parts.append(f"-{body}" if coef < 0 else body)
            else:
                mastl_parts.append(f"{sign} {body}")
            rtamt_terms.append(f"({coef!r}*{var})" if var != "1" else f"({coef!r})")
        rtamt_text = rtamt_terms[0]
        for term in rtamt_terms[1:]:  # rtamt's + and - group to the right: nest explicitly
            rtamt_text = f"({rtamt_text} + {term})"
        return " ".join(mastl_parts), rtamt_text

    def comparison(self) -> tuple[str, str]:
        op = str(self.rng.choice([">=", ">", "<=", "<"]))
        left_m, left_r = self._linear()
        if self.rng.random() < 0.5:
            right_m = right_r = repr(self._grid(-1.5, 3.5))
        else:
            right_m, right_r = self._linear()
        if self.rng.random() < 0.3:  # constant side first
            left_m, left_r, right_m, right_r = right_m, right_r, left_m, left_r
        return f"{left_m} {op} {right_m}", f"(({left_r}) {op} ({right_r}))"

    def leaf(self, regions, flags) -> tuple[str, str]:
        roll = self.rng.random()
        if self.constants and roll < 0.06:
            flags["constant"] = True
            if self.rng.random() < 0.5:
                return "true", f"(always[{FAR},{FAR}](x >= 0))"
            return "false", f"(eventually[{FAR},{FAR}](x >= 0))"
        if roll < 0.55:
            region = regions[int(self.rng.integers(len(regions)))]
            return f"in({region.name})", region.rtamt()
        return self.comparison()

    # ------------------------------------------------------------------ temporal bounds
    def bounds(self, flags) -> tuple[str, str]:
        """(mastl interval text, rtamt interval text); empty for an unbounded operator."""
        roll = self.rng.random()
        if self.lowers is not None:
            lower = int(self.rng.choice(self.lowers))
        elif roll < 0.1:
            lower = int(self.rng.integers(0, 30))  # often past the end of the trace
        else:
            lower = int(self.rng.integers(0, 9))
        if self.unbounded and roll > 0.85:
            flags["unbounded"] = True
            if lower == 0 and self.rng.random() < 0.5:
                return "", ""  # rtamt's own unbounded operators
            return f"[{lower}, inf]", f"[{lower},{FAR}]"
        if self.widths is not None:
            width = int(self.rng.choice(self.widths))
        elif self.rng.random() < 0.1:
            width = int(self.rng.integers(20, 40))  # longer than any trace
        else:
            width = int(self.rng.integers(0, 13))
        upper = lower + width
        lower_text = str(lower)
        if lower >= 2 and self.rng.random() < 0.15:
            lower_text = f"{lower - 1} + 1"  # bounds are constant expressions
        return f"[{lower_text}, {upper}]", f"[{lower},{upper}]"

    # ------------------------------------------------------------------ formulas
    def formula(self, depth: int, regions, flags) -> tuple[str, str]:
        if depth == 0 or self.rng.random() < 0.2:
            return self.leaf(regions, flags)
        op = _OPERATORS[int(self.rng.integers(len(_OPERATORS)))]
        sub = lambda: self.formula(depth - 1, regions, flags)
        if op == "not":
            m, r = sub()
            return f"not ({m})", f"(not {r})"
        if op in ("and", "or"):
            parts = [sub() for _ in range(int(self.rng.integers(2, 4)))]
            return (f" {op} ".join(f"({m})" for m, _ in parts),
                    "(" + f" {op} ".join(r for _, r in parts) + ")")
        if op == "implies":
            (lm, lr), (rm, rr) = sub(), sub()
            return f"({lm}) -> ({rm})", f"({lr} -> {rr})"
        if op in ("eventually", "always"):
            interval_m, interval_r = self.bounds(flags)
            m, r = sub()
            return f"{op}{interval_m} ({m})", f"({op}{interval_r}({r}))"
        interval_m, interval_r = self.bounds(flags)
        (lm, lr), (rm, rr) = sub(), sub()
        return f"({lm}) until{interval_m} ({rm})", f"({lr} until{interval_r} {rr})"

    def case(self) -> Case:
        regions = self.regions()
        flags = {"constant": False, "unbounded": False}
        depth = int(self.rng.integers(1, self.max_depth + 1))
        mastl_text, rtamt_text = self.formula(depth, regions, flags)
        length = int(self.rng.integers(2, 40))
        header = (f"plan length = {length}, interval = 1\n"
                  + "".join(region.mastl() + "\n" for region in regions))
        return Case(header + f"spec = {mastl_text}\n", rtamt_text, header, regions,
                    flags["constant"], flags["unbounded"])

    # ------------------------------------------------------------------ traces
    def trace(self, length: int, regions=()) -> np.ndarray:
        """[length, 2] positions; some kinds are full of ties and repeated values."""
        kind = self.rng.random()
        if kind < 0.55:
            return self.rng.uniform(-1.5, 3.5, size=(length, 2))
        if kind < 0.7:  # a coarse grid: many exact ties between steps and with region edges
            return self.rng.integers(-3, 8, size=(length, 2)) * 0.5
        if kind < 0.8:  # constant trace
            return np.broadcast_to(self.rng.uniform(-1.5, 3.5, size=(1, 2)), (length, 2)).copy()
        if kind < 0.9:  # repeated values
            steps = self.rng.uniform(-1.5, 3.5, size=(-(-length // 3), 2))
            return np.repeat(steps, 3, axis=0)[:length].copy()
        # sits exactly on region centres
        out = self.rng.uniform(-1.5, 3.5, size=(length, 2))
        for t in range(length):
            if regions and self.rng.random() < 0.6:
                out[t] = regions[int(self.rng.integers(len(regions)))].center
        return out


# ------------------------------------------------------------------ tiny trained models
# Trained once per test session (per xdist worker: the modules that use them share one
# xdist group, so they run on one worker) and shared read-only by the CLI tests.
# the paper's five specs (specs/ also holds crews.stl, a team file with named specs)
PAPER_SPEC_PATHS = [Path(__file__).resolve().parent.parent / "specs" / f"{name}.stl"
                    for name in ("branch", "cover", "loop", "seq", "signal")]

TINY_SPEC = """
const T = 4
plan length = T, interval = 5
region A = box(center=(0, 0), size=1.0)
region B = box(center=(2, 2), size=1.0)
spec = eventually[0, 2] in(A) and eventually[2, T] in(B)
"""
TINY_MODELS = pytest.mark.xdist_group("tiny-models")


def invoke(*args):
    """`mastl ARGS...` through typer's CliRunner (arguments may be paths or numbers)."""
    return CliRunner().invoke(app, [str(a) for a in args])


@dataclass(frozen=True)
class TinyModels:
    spec: Path  # TINY_SPEC as root/tiny.stl
    controller: Path  # a GCBF+ checkpoint for si
    planner_root: Path  # planner_root/tiny/si/{gnn-ode,ode}

    def planner(self, kind: str) -> Path:
        return self.planner_root / "tiny" / "si" / kind


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory) -> TinyModels:
    """A GCBF+ controller for si (2 iterations, width 8, 3 agents, 1 obstacle; a recipe file
    and options that override it) and, through
    it, a GNN-ODE planner for TINY_SPEC trained with every recipe option (3 steps) and an ODE
    planner (2 steps), all through `mastl train-controller` and `mastl train`."""
    root = tmp_path_factory.mktemp("tiny-models")
    spec = root / "tiny.stl"
    spec.write_text(TINY_SPEC)
    models = TinyModels(spec, root / "controller" / "si", root / "planners")
    models.controller.parent.mkdir()
    recipe = root / "controller.yaml"
    recipe.write_text("env: si\nnetwork: {cone_reach: 3.5, gnn: {layers: 1}}\n"
                      "training: {n_agents: 3, crowded_envs: 1, iterations: 50}\n")
    result = invoke("train-controller", "--env", "si", "--recipe", recipe, "--steps", "2",
                    "--width", "8", "--obstacles", "1", "--out", models.controller)
    assert result.exit_code == 0, result.output
    assert "finished at iteration 2/2" in result.stdout
    models.planner("gnn-ode").parent.mkdir(parents=True)
    planner_recipe = root / "planner.yaml"
    planner_recipe.write_text("network: {gnn: {width: 8}}\n"
                              "training: {robustness_trace: reach, lambda_stl: 2, steps: 50}\n")
    result = invoke("train", spec, "--env", "si", "--recipe", planner_recipe, "--steps", "3",
                    "--n", "3", "--separation-ramp", "0.5", "0.8", "--set", "goal_radius=0.4",
                    "--set", "training.also_n_agents=[6]", "--set",
                    "plan_robustness_target=0.35", "--set", "lambda_length=0.05",
                    "--controller-checkpoint", models.controller,
                    "--out", models.planner("gnn-ode"))
    assert result.exit_code == 0, result.output
    assert "finished at step 3/3" in result.stdout
    result = invoke("train", spec, "--env", "si", "--planner", "ode", "--steps", "2",
                    "--set", "network.gnn.width=8", "--n", "2", "--controller-checkpoint",
                    models.controller, "--out", models.planner("ode"))
    assert result.exit_code == 0, result.output
    return models


@pytest.fixture
def x64():
    """Run the test with jax float64 enabled."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="session")
def formula_generator():
    return FormulaGenerator


# The longest groups (about 1-2.5 min each on two busy cores), started first so that the two
# workers finish together.
LONGEST_FIRST = ("tiny-models", "tests.test_planning", "tests.test_stl_robustness",
                 "tests.test_control_gcbf", "tests.test_stl_smooth")


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist's --dist loadgroup, each module runs on one worker, so module- and
    session-scoped fixtures are built once; the modules that share the tiny trained models
    share one group. The longest groups go first; the order within a module is kept."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    group = lambda item: item.get_closest_marker("xdist_group").args[0]
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(group(item), len(rank)))
