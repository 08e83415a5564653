#!/usr/bin/env python3
"""Random specs of the kinds users write, to validate planning and training changes on specs
nobody tuned for (the paper's five are only our benchmark).

    python bench/specgen.py --seed 0 --count 20 --out bench/specs/held-out

Each spec draws 2-4 goal regions (boxes, some of them rectangles, and diamonds) inside the 4 m
area, apart from each other, a plan length T from 10 to 30 and an interval of 10 or 20 steps,
then a task: visit, sequence, cover, avoid, until, or-branches, reach-and-stay, patrol, often
with an obstacle region to avoid or a linear bound to respect as well. A draw is kept only if
the MILP planner (regions at their own size, robustness >= 0.1) finds a plan from each corner
of the area and from its centre (within 3 s each); otherwise the next draw of the same stream
is tried. Spec i of a run is the first satisfiable draw of numpy's default_rng((seed, i)), so
a set is reproducible from its seed alone. bench/specs/held-out is seed 0: report on it, tune
on other seeds. --out gets one FILE.stl per spec and index.csv (name, kind,
seed, draws).

With --crews K (2 or 3) each file is a team file instead (issue L): K named specs, one per
crew, sharing the file's T, interval and obstacle region; each crew draws its own kind and
its own goal regions (at most two, so that the file's regions still fit the area), and every
crew's spec must be satisfiable alone. Team file i of a set is drawn from
default_rng((seed, i, K)), a stream apart from the single specs'. bench/specs/held-out-teams
is seed 0 with --crews 2.

    python bench/specgen.py --seed 0 --count 5 --crews 2 --out bench/specs/held-out-teams
"""

from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mastl_cli.dsl import parse_spec
from mastl_cli.planning.milp import FEASIBLE_AT_LIMIT, OPTIMAL, MilpConfig, plan_milp

AREA = 4.0
KINDS = ("visit", "sequence", "cover", "avoid", "until", "branch", "reach-and-stay", "patrol")
MAX_DRAWS = 50
STARTS = np.array([[0.0, 0.0], [AREA, 0.0], [0.0, AREA], [AREA, AREA], [AREA / 2, AREA / 2]])


@dataclass(frozen=True)
class Region:
    name: str
    shape: str  # "box" or "diamond"
    center: tuple[float, float]
    size: tuple[float, float] | float  # box sides, or a diamond's radius

    @property
    def reach(self) -> float:
        """Half the widest extent, for keeping regions apart."""
        if self.shape == "diamond":
            return float(self.size)
        return 0.5 * float(np.hypot(*self.size))

    def statement(self) -> str:
        cx, cy = (f"{c:.2f}" for c in self.center)
        if self.shape == "diamond":
            return f"region {self.name} = diamond(center=({cx}, {cy}), radius={self.size:.2f})"
        w, h = self.size
        size = f"{w:.2f}" if w == h else f"({w:.2f}, {h:.2f})"
        return f"region {self.name} = box(center=({cx}, {cy}), size={size})"


def _regions(rng: np.random.Generator, count: int, names: str) -> list[Region]:
    """`count` regions inside [0.3, 3.7]^2, their extents at least 0.3 m apart."""
    placed: list[Region] = []
    while len(placed) < count:
        if rng.random() < 0.35:
            shape, size = "diamond", round(float(rng.uniform(0.35, 0.6)), 2)
        else:
            side = round(float(rng.uniform(0.5, 1.1)), 2)
            other = side if rng.random() < 0.6 else round(float(rng.uniform(0.4, 1.2)), 2)
            shape, size = "box", (side, other)
        candidate = Region(names[len(placed)], shape, (0.0, 0.0), size)
        margin = 0.3 + candidate.reach
        center = tuple(round(float(c), 2) for c in rng.uniform(margin, AREA - margin, 2))
        candidate = Region(candidate.name, shape, center, size)
        if all(np.hypot(*np.subtract(center, r.center)) > candidate.reach + r.reach + 0.3
               for r in placed):
            placed.append(candidate)
    return placed


def _task(kind: str, goals: list[str], T: int, rng: np.random.Generator) -> str:
    visit = lambda name, lo=0, hi=T: f"eventually[{lo}, {hi}] in({name})"
    if kind == "visit":
        return visit(goals[0], 0, int(rng.integers(T // 2, T + 1)))
    if kind == "sequence":
        cuts = np.linspace(0, T, len(goals) + 1).round().astype(int)
        return " and ".join(visit(g, cuts[i], cuts[i + 1]) for i, g in enumerate(goals))
    if kind in ("cover", "avoid"):
        return " and ".join(visit(g) for g in goals)
    if kind == "until":
        first, then = goals[0], goals[1]
        return f"(not in({then})) until[0, {T}] in({first}) and {visit(then)}"
    if kind == "branch":
        half = max(1, len(goals) // 2)
        left = " and ".join(visit(g) for g in goals[:half])
        right = " and ".join(visit(g) for g in goals[half:]) or visit(goals[0])
        return f"({left}) or ({right})"
    if kind == "reach-and-stay":
        stay = int(rng.integers(2, T // 3 + 1))
        return f"eventually[0, {T - stay}] always[0, {stay}] in({goals[0]})"
    if kind == "patrol":
        period = T // 2
        return f"always[0, {T - period}] ({' and '.join(visit(g, 0, period) for g in goals)})"
    raise ValueError(kind)


def draw_spec(rng: np.random.Generator) -> tuple[str, str]:
    """(kind, spec text) of one random draw."""
    kind = KINDS[int(rng.integers(len(KINDS)))]
    T = int(rng.integers(10, 31))
    interval = int(rng.choice([10, 20]))
    n_goals = {"visit": 1, "reach-and-stay": 1, "until": 2, "branch": 4}.get(
        kind, int(rng.integers(2, 4)))
    with_obstacle = kind == "avoid" or rng.random() < 0.3
    regions = _regions(rng, n_goals + with_obstacle, "ABCDO")
    goals = [r.name for r in regions[:n_goals]]
    clauses = [_task(kind, goals, T, rng)]
    if with_obstacle:
        obstacle = regions[-1]
        regions[-1] = Region("O", obstacle.shape, obstacle.center, obstacle.size)
        clauses.append(f"always[0, {T}] not in(O)")
    if rng.random() < 0.25:  # a wall the goals all lie on one side of
        axis = "x" if rng.random() < 0.5 else "y"
        index = 0 if axis == "x" else 1
        edge = max(r.center[index] + r.reach for r in regions[:n_goals])
        clauses.append(f"always[0, {T}] {axis} <= {min(edge + 0.3, AREA):.2f}")
    return kind, _file_text(kind, T, interval, regions, {None: clauses})


def _conjunction(clauses: list[str]) -> str:
    return " and ".join(f"({c})" if " or " in c else c for c in clauses)


def _file_text(title: str, T: int, interval: int, regions: list[Region],
               specs: dict[str | None, list[str]]) -> str:
    """A spec file: `specs` maps each spec's name (None: the one unnamed spec) to the clauses
    its formula conjoins."""
    statements = [f"spec = {_conjunction(c)}" if name is None
                  else f"spec {name} = {_conjunction(c)}" for name, c in specs.items()]
    lines = [f"# generated by bench/specgen.py: {title}", f"const T = {T}",
             f"plan length = T, interval = {interval}",
             *(r.statement() for r in regions), "", *statements, ""]
    return "\n".join(lines).replace(f"[0, {T}]", "[0, T]")


def draw_team(rng: np.random.Generator, crews: int) -> tuple[str, str]:
    """(kinds joined by '+', team file text) of one random draw with `crews` named specs."""
    T = int(rng.integers(10, 31))
    interval = int(rng.choice([10, 20]))
    kinds = [KINDS[int(rng.integers(len(KINDS)))] for _ in range(crews)]
    goal_counts = [{"visit": 1, "reach-and-stay": 1}.get(kind, 2) for kind in kinds]
    with_obstacle = "avoid" in kinds or rng.random() < 0.3
    letters = "ABCDEFGH"[:sum(goal_counts)]
    regions = _regions(rng, len(letters) + with_obstacle, letters + "O")
    shared = [f"always[0, {T}] not in(O)"] if with_obstacle else []
    specs: dict[str | None, list[str]] = {}
    first = 0
    for kind, count in zip(kinds, goal_counts):
        goals = [r.name for r in regions[first:first + count]]
        first += count
        base = kind.replace("-", "_")
        name = base if base not in specs else f"{base}{sum(k.startswith(base) for k in specs)}"
        specs[name] = [_task(kind, goals, T, rng), *shared]
    return "+".join(kinds), _file_text("team " + " + ".join(kinds), T, interval, regions, specs)


def satisfiable(text: str) -> bool:
    """A plan found from every start proves it (rho >= rho_min); the solver may stop at its
    time limit before it has also minimised the path length. A team file: each named spec."""
    config = MilpConfig(region_scale=1.0, time_limit_s=3.0, area_size=AREA)
    spec = parse_spec(text)
    members = [spec.member(name) for name in spec.names] if spec.is_team else [spec]
    return all(status in (OPTIMAL, FEASIBLE_AT_LIMIT)
               for member in members for status in plan_milp(member, STARTS, config).status)


def generate(seed: int, index: int, crews: int = 1) -> tuple[str, str, int]:
    """(kind, text, draws) of spec `index` of the set `seed` (a team file of `crews` named
    specs where crews > 1)."""
    if crews == 1:
        rng, draw = np.random.default_rng((seed, index)), draw_spec
    else:
        rng, draw = np.random.default_rng((seed, index, crews)), lambda r: draw_team(r, crews)
    for draws in range(1, MAX_DRAWS + 1):
        kind, text = draw(rng)
        if satisfiable(text):
            return kind, text, draws
    raise RuntimeError(f"no satisfiable draw in {MAX_DRAWS} for spec {index} of seed {seed}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--count", type=int, default=20)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--crews", type=int, default=1, choices=(1, 2, 3),
                        help="named specs per file (1: one unnamed spec)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for index in range(args.count):
        kind, text, draws = generate(args.seed, index, args.crews)
        prefix = "gen" if args.crews == 1 else "team"
        name = f"{prefix}{args.seed}-{index:02d}-{kind.replace('+', '-')}"
        (args.out / f"{name}.stl").write_text(text)
        rows.append([name, kind, args.seed, index, draws])
        print(f"{name}: {draws} draw(s)", file=sys.stderr, flush=True)
    with open(args.out / "index.csv", "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(["name", "kind", "seed", "index", "draws"])
        writer.writerows(rows)


if __name__ == "__main__":
    main()
