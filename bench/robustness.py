#!/usr/bin/env python3
"""Robustness evaluation speed: mastl (exact, smooth; jitted, warm) vs rtamt and stljax.

    python bench/robustness.py [--sizes 1000 10000 100000] [--repeats 5] [--csv OUT.csv]

Prints a table of median wall times (seconds) per call on one trace of each length. mastl is
timed warm (compiled once, then `block_until_ready`), the others as their users call them.
rtamt is pure Python: at long traces it runs once. stljax builds T x T masks; it is skipped
where that needs more than --stljax-max-gib of memory. rtamt and stljax come with the
`bench` extra: pip install -e '.[bench]'.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tables import markdown, write_csv

from mastl_cli.dsl import load_spec, parse_spec
from mastl_cli.stl import compile_spec

ROOT = Path(__file__).resolve().parent.parent
REGIONS = "".join(f"region {n} = box(center=({x}, {y}), size=1.0)\n"
                  for n, x, y in (("A", 0, 0), ("B", 2, 2), ("C", 2, 0), ("D", 0, 2)))
UNTIL = parse_spec("plan length = 100, interval = 1\n" + REGIONS +
                   "spec = not in(D) until[0, 100] (in(A) and eventually[0, 10] in(B))\n",
                   "until.stl")

# the same formulas in rtamt's syntax; boxes of side 1 as two abs() comparisons
def _box(cx, cy):
    return f"((abs(x - {cx}) <= 0.5) and (abs(y - {cy}) <= 0.5))"


A, B, C, D = _box(0, 0), _box(2, 2), _box(2, 0), _box(0, 2)
RTAMT = {
    "seq": f"eventually[0,5]({A}) and eventually[5,10]({B}) and eventually[10,15]({C})",
    "loop": f"always[0,15](eventually[0,15]({A}) and eventually[0,15]({B}) and "
            f"eventually[0,15]({C}))",
    "until": f"(not {D}) until[0,100] ({A} and eventually[0,10]({B}))",
}


def _median_time(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def time_mastl(spec, trajectory, repeats, temperature=None):
    compiled = compile_spec(spec)
    if temperature is None:
        run = jax.jit(lambda t: compiled.robustness(t))
    else:
        run = jax.jit(lambda t: compiled.robustness(t, temperature))
    run(trajectory).block_until_ready()
    return _median_time(lambda: run(trajectory).block_until_ready(), repeats), float(
        run(trajectory))


def time_rtamt(text, trajectory, repeats):
    import rtamt

    spec = rtamt.StlDiscreteTimeSpecification()
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = text
    spec.parse()
    data = {"time": list(range(len(trajectory))), "x": trajectory[:, 0].tolist(),
            "y": trajectory[:, 1].tolist()}
    start = time.perf_counter()
    value = spec.evaluate(data)[0][1]
    first = time.perf_counter() - start
    if first > 2.0 or repeats == 1:
        return first, value
    return min(first, _median_time(lambda: spec.evaluate(data), repeats - 1)), value


def _stljax_formula(name):
    from stljax.formula import Always, And, Eventually, GreaterThan, Negation, Predicate, Until

    def inside(cx, cy):
        center = jnp.array([cx, cy])
        return GreaterThan(Predicate("in", lambda s: 0.5 - jnp.max(jnp.abs(s - center), -1)),
                           0.0)

    a, b, c, d = inside(0, 0), inside(2, 2), inside(2, 0), inside(0, 2)
    if name == "seq":
        return And(And(Eventually(a, [0, 5]), Eventually(b, [5, 10])), Eventually(c, [10, 15]))
    if name == "loop":
        inner = And(And(Eventually(a, [0, 15]), Eventually(b, [0, 15])), Eventually(c, [0, 15]))
        return Always(inner, [0, 15])
    return Until(Negation(d), And(a, Eventually(b, [0, 10])), [0, 100])


def time_stljax(name, trajectory, repeats):
    formula = _stljax_formula(name)
    run = jax.jit(lambda t: formula.robustness(t))
    run(trajectory).block_until_ready()
    return _median_time(lambda: run(trajectory).block_until_ready(), repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stljax-max-gib", type=float, default=2.0)
    parser.add_argument("--csv", metavar="OUT.csv", help="also write the table as CSV")
    args = parser.parse_args()
    missing = [name for name in ("rtamt", "stljax") if importlib.util.find_spec(name) is None]
    if missing:
        raise SystemExit(f"{' and '.join(missing)} missing: pip install -e '.[bench]'")
    specs = {"seq": load_spec(ROOT / "specs" / "seq.stl"),
             "loop": load_spec(ROOT / "specs" / "loop.stl"), "until": UNTIL}
    rng = np.random.default_rng(0)
    header = ["formula", "T", "mastl exact (s)", "mastl smooth (s)", "rtamt (s)",
              "stljax (s)", "rtamt / mastl exact", "exact - rtamt"]
    rows = []
    for name, spec in specs.items():
        for size in args.sizes:
            # a random walk through the four regions, so the formulas are neither trivially
            # true nor false
            steps = rng.normal(scale=0.15, size=(size, 2))
            trajectory = np.clip(np.cumsum(steps, axis=0) + 1.0, -0.5, 2.5).astype(np.float32)
            exact, exact_value = time_mastl(spec, jnp.asarray(trajectory), args.repeats)
            smooth, _ = time_mastl(spec, jnp.asarray(trajectory), args.repeats, 10.0)
            reference, reference_value = time_rtamt(RTAMT[name], trajectory, args.repeats)
            # stljax's windows are T x T masks; its until adds a window axis
            mask_gib = 4 * size * size * (101 if name == "until" else 3) / 2**30
            if mask_gib <= args.stljax_max_gib:
                stljax = f"{time_stljax(name, jnp.asarray(trajectory), args.repeats):.2e}"
            else:
                stljax = f"skipped (masks ~{mask_gib:.0f} GiB)"
            rows.append([name, str(size), f"{exact:.2e}", f"{smooth:.2e}", f"{reference:.2e}",
                         stljax, f"{reference / exact:.0f}x",
                         f"{abs(exact_value - reference_value):.1e}"])
            print(f"{name} T = {size}: done", file=sys.stderr, flush=True)
    print(markdown(header, rows), end="")
    if args.csv:
        write_csv(args.csv, header, rows)


if __name__ == "__main__":
    main()
