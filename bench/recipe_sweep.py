"""Train one planner recipe on many specs, evaluate every planner, print one table: how a
training change does on specs nobody tuned for (issue H).

    .venv/bin/python bench/recipe_sweep.py --out /tmp/sweep/default \
        --spec specs/seq.stl --spec bench/specs/held-out/gen0-01-until.stl ... \
        [--recipe FILE.yaml] [--set KEY=VALUE ...] [--refine STEPS] [--jobs 2]
        [--controller gcbf+qp] [--controller-checkpoint DIR] [--eval-out NAME]

Each spec's planner is trained by `mastl train SPEC --env ENV [--recipe] [--set]` into
OUT/planners/SPEC/ENV/gnn-ode (a finished one is kept, an unfinished one resumed), two at a
time by default (one per core); then `mastl eval` runs every spec at N = 8 and 32 over seeds
0..S-1 (episodes the planner never trained on) with the shipped controller (or the given
one, which the planners also train through), into OUT/eval (or OUT/NAME).
The table (and --csv): plan_satisfied_rate and success at each N, outside_rate and
plan_length_m (at the first N) and the training time; the last row is the mean. Pass --recipe
and --set exactly as to mastl train.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tables import markdown, write_csv

MASTL = str(Path(sys.executable).with_name("mastl"))


def train(spec: Path, planner_dir: Path, env: str, recipe: list[str], log: Path,
          controller: list[str]) -> str:
    metadata = planner_dir / "metadata.json"
    if metadata.is_file():
        recorded = json.loads(metadata.read_text())
        if recorded["iterations_done"] >= recorded["training"]["steps"]:
            return f"{spec.stem}: kept"
        command = [MASTL, "train", str(spec), "--env", env, "--resume", str(planner_dir)]
    else:
        planner_dir.parent.mkdir(parents=True, exist_ok=True)
        command = [MASTL, "train", str(spec), "--env", env, *recipe, *controller, "--out",
                   str(planner_dir)]
    with log.open("w") as stream:
        done = subprocess.run(command, stdout=stream, stderr=subprocess.STDOUT)
    return f"{spec.stem}: {'trained' if done.returncode == 0 else f'FAILED ({log})'}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--spec", type=Path, action="append", required=True)
    parser.add_argument("--env", default="dubins")
    parser.add_argument("--recipe", type=Path)
    parser.add_argument("--set", dest="settings", action="append", default=[])
    parser.add_argument("--refine", type=int, default=0, help="mastl eval --refine")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--n", type=int, action="append")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--csv", metavar="OUT.csv", help="also write the table as CSV")
    parser.add_argument("--eval-out", default="eval", help="OUT/NAME for the eval files")
    parser.add_argument("--controller", default="gcbf+qp",
                        help="mastl eval --controller (default: its default)")
    parser.add_argument("--controller-checkpoint", type=Path,
                        help="GCBF+ checkpoint to train and evaluate through (default: the "
                             "shipped one)")
    args = parser.parse_args()
    recipe = ([] if args.recipe is None else ["--recipe", str(args.recipe)]) + [
        word for setting in args.settings for word in ("--set", setting)]
    controller = ([] if args.controller_checkpoint is None else
                  ["--controller-checkpoint", str(args.controller_checkpoint)])
    root = args.out / "planners"
    (args.out / "logs").mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(args.jobs) as pool:
        for line in pool.map(lambda spec: train(
                spec, root / spec.stem / args.env / "gnn-ode", args.env, recipe,
                args.out / "logs" / f"{spec.stem}.log", controller), args.spec):
            print(line, file=sys.stderr, flush=True)
    eval_dir = args.out / args.eval_out
    command = [MASTL, "eval", "--env", args.env, "--planner", "gnn-ode", "--planner-root",
               str(root), "--seeds", str(args.seeds), "--out", str(eval_dir), "--no-plots",
               "--refine", str(args.refine), "--controller", args.controller, *controller]
    for spec in args.spec:
        command += ["--spec", str(spec)]
    for n in args.n or [8, 32]:
        command += ["--n", str(n)]
    if (eval_dir / "episodes.csv").exists():
        command.append("--resume")
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    header, rows = sweep_table(args.spec, root, args.env, eval_dir / "summary.csv",
                               args.n or [8, 32])
    print(markdown(header, rows), end="")
    if args.csv:
        write_csv(args.csv, header, rows)


def sweep_table(specs: list[Path], root: Path, env: str, summary: Path,
                ns: list[int]) -> tuple[list[str], list[list[str]]]:
    rows = {(row["spec"], int(row["n"])): row for row in csv.DictReader(summary.open())}
    header = ["spec"] + [f"{what} N={n}" for n in ns for what in ("plans ok", "success")] + [
        "outside", "length (m)", "train (s)"]
    values = []
    for spec in specs:
        metadata = json.loads((root / spec.stem / env / "gnn-ode" / "metadata.json")
                              .read_text())
        cells = []
        for n in ns:
            row = rows[(spec.stem, n)]
            cells += [float(row["plan_satisfied_rate_mean"]), float(row["success_rate_mean"])]
        first = rows[(spec.stem, ns[0])]
        cells += [float(first["outside_rate_mean"]), float(first["plan_length_m_mean"]),
                  float(metadata["training_time_s"])]
        values.append([spec.stem, *cells])
    values.append(["mean", *(sum(column) / len(column) for column in
                             zip(*(row[1:] for row in values)))])
    count = len(header) - 1
    return header, [[row[0], *(_format(c, i, count) for i, c in enumerate(row[1:]))]
                    for row in values]


def _format(value: float, index: int, count: int) -> str:
    if index >= count - 2:  # length and training time
        return f"{value:.1f}" if index == count - 2 else f"{value:.0f}"
    return f"{value:.3f}"


if __name__ == "__main__":
    main()
