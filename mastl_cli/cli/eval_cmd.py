"""`mastl eval`: the paper's planner comparison on this machine, and `mastl eval-merge`."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from mastl_cli.cli.options import (
    controller_option,
    detour_agents_option,
    detour_option,
    max_rows_option,
    refine_option,
    refine_steps,
    separate_planners_option,
    team_option,
)
from mastl_cli.errors import MastlError

SPECS_DIR = Path(__file__).resolve().parents[2] / "specs"
PAPER_SPECS = ("seq", "cover", "loop", "branch", "signal")
SEPARATE = "-separate"  # the planner column's suffix for --separate-planners rows
PAPER_PLANNERS = ("gnn-ode", "ode", "milp", "milp-shared")
METRICS = (("success_rate", "success (%)"), ("finish_rate", "finish (%)"),
           ("safety_rate", "safety (%)"), ("ttr", "ttr (steps)"),
           ("planning_time_s", "planning time (s)"))


def eval_command(
    env_name: str = typer.Option("dubins", "--env", metavar="ENV", help="si, di or dubins."),
    spec_paths: Optional[List[Path]] = typer.Option(
        None, "--spec", metavar="SPEC", help="Spec files (repeat; default the paper's five: "
                                             "seq, cover, loop, branch, signal)."),
    n_values: Optional[List[int]] = typer.Option(
        None, "--n", metavar="N", help="Team sizes (repeat; default 8, 16, 32)."),
    planners: Optional[List[str]] = typer.Option(
        None, "--planner", metavar="KIND",
        help="Planners (repeat; default gnn-ode, ode, milp, milp-shared; also ce, the "
             "paper's centralized counterexample-guided planner)."),
    seeds: int = typer.Option(30, "--seeds", metavar="S", help="Episodes per cell: seeds "
                                                               "0..S-1, the same for every "
                                                               "planner."),
    obstacles: int = typer.Option(0, "--obstacles", metavar="M", help="Obstacles."),
    out: Path = typer.Option(Path("results"), "--out", metavar="DIR",
                             help="Folder for episodes.csv, summary.csv and the charts."),
    resume: bool = typer.Option(False, "--resume",
                                help="Keep the rows already in DIR/episodes.csv and run the "
                                     "rest."),
    shard: Optional[str] = typer.Option(
        None, "--shard", metavar="I/K",
        help="Run only part I of K (1-based) of the episodes; join parts with eval-merge."),
    time_limit: float = typer.Option(10.0, "--time-limit", metavar="SECONDS",
                                     help="MILP time limit per agent."),
    threads: int = typer.Option(1, "--threads", metavar="T", help="MILP solver threads."),
    controller_name: Optional[str] = controller_option("plans"),
    controller_checkpoint: Optional[Path] = typer.Option(
        None, "--controller-checkpoint", metavar="DIR",
        help="GCBF+ controller (default: the one shipped for ENV)."),
    detour: Optional[bool] = detour_option(),
    detour_agents: Optional[bool] = detour_agents_option(),
    finished_agents: str = typer.Option(
        "yield", "--finished-agents", metavar="MODE",
        help="What an agent does once it has finished its plan: yield (the default, as the "
             "paper's code does: the controller holds it at its last waypoint, so it gives "
             "way to the others) or stop (it stands where it is)."),
    planner_root: Optional[Path] = typer.Option(
        None, "--planner-root", metavar="DIR",
        help="Learned planners from DIR/SPEC/ENV/PLANNER (default: the shipped "
             "checkpoints/planner)."),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Draw the bar charts."),
    refine: Optional[int] = refine_option(),
    max_rows: int = max_rows_option(),
    team: Optional[str] = team_option(),
    separate: bool = separate_planners_option(),
):
    """Run every combination of spec, N and planner over the same seeds with the GCBF+
    controller behind a shield (gcbf+shield, or --controller), write
    DIR/episodes.csv (a row per episode and planner) and
    DIR/summary.csv (mean, median and std per cell), print the comparison beside the paper's
    published numbers, and draw bar charts with error bars.

    Planning time: learned planners warm (block_until_ready), the MILP as the sum of its
    cold per-agent solves, ce one warm run per episode. Each episode also records its plans
    before any robot moves: plan_satisfied_rate (the share of agents whose waypoints satisfy
    the spec, exact robustness > 0), plan_length_m (the agents' mean waypoint path length)
    and outside_rate (the share of waypoints beyond the area grown by 0.5 m). Ctrl-C keeps
    the finished cells; --resume skips the rows already written.

    A spec file with named specs (a team with different tasks) is split as --team says
    (default: each --n evenly, in the file's order); each agent is scored on its own spec,
    and every episode has a row for the whole team (subteam all) and one per named spec,
    with the composition in the team column. A learned planner of the file is told each
    agent's spec, the milp planners solve each agent for its own, ce the team jointly.
    """
    if seeds < 1 or obstacles < 0 or not time_limit > 0 or threads < 1 or (refine or 0) < 0 \
            or max_rows < 1:
        raise MastlError("--seeds, --threads and --max-rows must be >= 1, --obstacles and "
                         "--refine >= 0 "
                         "and --time-limit > 0")
    from mastl_cli.cli.interrupts import stop_on_signals
    from mastl_cli.cli.progress import progress_bar
    from mastl_cli.control import DEFAULT_LEARNED, detour_words, resolve_controller
    from mastl_cli.dsl import load_spec
    from mastl_cli.dsl.team import agent_specs, team_text
    from mastl_cli.envs import get_env
    from mastl_cli.io.eval_csv import (
        EpisodeRow,
        done_keys,
        parse_shard,
        read_episodes,
        run_settings,
        select_shard,
        summarize_cells,
        write_episodes,
        write_summary,
    )
    from mastl_cli.planning.episodes import planning_params
    from mastl_cli.planning.evaluate import (
        ALL_PLANNERS,
        LEARNED_PLANNERS,
        evaluate_cell,
        milp_solves,
        spec_name,
    )
    from mastl_cli.sim import FollowConfig

    follow = FollowConfig(finished_agents=finished_agents)

    env = get_env(env_name)
    specs = [load_spec(path) for path in
             (spec_paths or [SPECS_DIR / f"{name}.stl" for name in PAPER_SPECS])]
    names = [spec_name(spec) for spec in specs]
    if len(set(names)) != len(names):
        raise MastlError("two --spec files share a name; rows are keyed by the file's stem")
    planners = list(dict.fromkeys(planners or PAPER_PLANNERS))
    for planner in planners:
        if planner not in ALL_PLANNERS:
            raise MastlError(f"unknown planner '{planner}'; choose from "
                             f"{', '.join(ALL_PLANNERS)}")
    n_values = list(dict.fromkeys(n_values or [8, 16, 32]))
    if min(n_values) < 1:
        raise MastlError("--n must be at least 1")
    if separate and (not all(spec.is_team for spec in specs)
                     or any(planner not in LEARNED_PLANNERS for planner in planners)):
        raise MastlError("--separate-planners is for spec files with named specs and the "
                         "learned planners (gnn-ode, ode)")

    def label(planner: str) -> str:
        """The planner column: separately planned specs are their own planner."""
        return planner + SEPARATE if separate else planner

    # each agent's named spec per (spec, N), for files with named specs (None otherwise)
    compositions = {(names[i], n): agent_specs(spec, n, team)
                    for i, spec in enumerate(specs) for n in n_values}
    team_texts = {key: team_text(assigned) for key, assigned in compositions.items()}
    part, parts = parse_shard(shard) if shard else (1, 1)
    controller, weights, controller_kind = resolve_controller(
        controller_name or DEFAULT_LEARNED, env, controller_checkpoint, detour, detour_agents)
    detour_settings = detour_words(env, controller_kind, detour, detour_agents)
    episodes_path, summary_path = out / "episodes.csv", out / "summary.csv"
    if episodes_path.exists() and not resume:
        raise MastlError(f"{episodes_path} exists; pass --resume to continue it, or choose "
                         "another --out")
    out.mkdir(parents=True, exist_ok=True)
    rows = read_episodes(episodes_path) if resume and episodes_path.exists() else []
    def settings(planner: str, composition: str) -> str:
        return run_settings(obstacles, controller_kind, finished_agents,
                            refine_steps(refine, planner), composition, detour_settings)

    for row in rows:
        expected = settings(row.planner.removesuffix(SEPARATE),
                            team_texts.get((row.spec, row.n), row.team))
        if not row.detour:
            raise MastlError(f"{episodes_path} was written before mastl recorded the detour, "
                             "so its episodes cannot be matched to this run's; choose another "
                             "--out")
        if row.settings != expected:
            raise MastlError(f"{episodes_path} holds episodes run with {row.settings}, not "
                             f"{expected}; resume with those options or choose another --out")
    done = done_keys(rows)
    jobs = select_shard([(i, n, planner, seed) for i in range(len(specs)) for n in n_values
                         for planner in planners for seed in range(seeds)], part, parts)
    jobs = [job for job in jobs
            if (names[job[0]], env.name, job[1], label(job[2]), job[3]) not in done]
    cells: dict[tuple, list[int]] = {}
    for i, n, planner, seed in jobs:
        cells.setdefault((i, n, planner), []).append(seed)

    from mastl_cli.planning.milp import MilpConfig

    params = planning_params(env, obstacles)
    milp_config = MilpConfig(time_limit_s=time_limit, threads=threads,
                             area_size=params.area_size, max_rows=max_rows)
    solves = {planner: sum(milp_solves(planner, n, len(cell_seeds))
                           for (_, n, kind), cell_seeds in cells.items() if kind == planner)
              for planner in planners}
    _announce(cells, names, solves, time_limit)
    with stop_on_signals() as stop_requested, progress_bar(
            f"eval: {len(jobs)} episodes in {len(cells)} cells", total=len(jobs)) as on_progress:
        finished = 0
        for (i, n, planner), cell_seeds in cells.items():
            if stop_requested():
                break
            checkpoint = (None if planner_root is None
                          else planner_root / names[i] / env.name / planner)
            refined = refine_steps(refine, planner)
            scores = evaluate_cell(specs[i], env, params, planner, n, cell_seeds, controller,
                                   weights, checkpoint=checkpoint, milp_config=milp_config,
                                   follow=follow, refine=refined,
                                   agent_specs=compositions[(names[i], n)],
                                   separate=separate, planner_root=planner_root)
            rows += [EpisodeRow(names[i], env.name, n, s.seed, label(planner),
                                s.planning_time_s,
                                s.finish_rate, s.safety_rate, s.success_rate, s.ttr,
                                obstacles, controller_kind, finished_agents,
                                s.plan_satisfied_rate, s.plan_length_m, s.outside_rate,
                                refined, detour_settings, s.subteam,
                                team_texts[(names[i], n)])
                     for s in scores]
            write_episodes(episodes_path, rows)
            finished += len(cell_seeds)
            on_progress(finished, len(jobs))
    summaries = summarize_cells(rows)
    write_summary(summary_path, summaries)
    _report(summaries, specs, out, plots, obstacles)
    if finished < len(jobs):
        typer.echo(f"stopped: {finished} of {len(jobs)} episodes done; continue with "
                   "--resume", err=True)


def _announce(cells: dict, names: list[str], solves: dict[str, int], time_limit: float) -> None:
    """Before a long run, on stderr: the cells it will run, and the MILP's worst case (every
    solve taking the whole time limit), so the user can narrow the run first."""
    from rich.table import Table

    from mastl_cli.cli.progress import format_duration
    from mastl_cli.cli.render import stderr_console

    if not cells:
        return
    grouped: dict[tuple[str, int], dict[str, int]] = {}
    for (i, n, planner), cell_seeds in cells.items():
        grouped.setdefault((names[i], n), {})[planner] = len(cell_seeds)
    table = Table(title="cells to run (episodes per planner)")
    for column in ("spec", "N", "planners"):
        table.add_column(column)
    for (name, n), by_planner in grouped.items():
        table.add_row(name, str(n), ", ".join(f"{p} {k}" for p, k in by_planner.items()))
    console = stderr_console()
    console.print(table)
    for planner, count in solves.items():
        if count:
            console.print(f"{planner}: {count} solves x {time_limit:g} s limit: at most "
                          f"{format_duration(count * time_limit)} of solving (narrow with "
                          "--spec, --n, --seeds or --time-limit)", highlight=False)


def eval_merge_command(
    out: Path = typer.Argument(..., metavar="OUT", help="Folder for the merged files."),
    parts: List[Path] = typer.Argument(..., metavar="DIR...",
                                       help="Folders of mastl eval runs (e.g. its shards)."),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Draw the bar charts."),
):
    """Join the episodes.csv of several mastl eval runs (e.g. --shard parts) into
    OUT/episodes.csv and OUT/summary.csv; the result equals a single run's files."""
    from mastl_cli.io.eval_csv import (
        merge_episode_files,
        summarize_cells,
        write_episodes,
        write_summary,
    )

    rows = merge_episode_files([part / "episodes.csv" for part in parts])
    out.mkdir(parents=True, exist_ok=True)
    write_episodes(out / "episodes.csv", rows)
    summaries = summarize_cells(rows)
    write_summary(out / "summary.csv", summaries)
    counts = {row.obstacles for row in rows}
    _report(summaries, None, out, plots, counts.pop() if len(counts) == 1 else None)


def _report(summaries, specs, out: Path, plots: bool, obstacles: int | None) -> None:
    """The comparison table on stdout (ours beside the paper's runs with as many obstacles;
    none where the runs differ in it) and the charts."""
    from rich.table import Table

    from mastl_cli.cli.render import stdout_console
    from mastl_cli.dsl import load_spec
    from mastl_cli.dsl.team import WHOLE_TEAM
    from mastl_cli.io.paper_tables import load_paper_results
    from mastl_cli.planning.evaluate import spec_name

    paper = {} if obstacles is None else load_paper_results(obstacles=obstacles)
    if specs is None:  # merged files name their specs by stem: the shipped ones, if so named
        names = {s.spec for s in summaries}
        specs = [load_spec(SPECS_DIR / f"{name}.stl") for name in sorted(names)
                 if (SPECS_DIR / f"{name}.stl").is_file()]
    # the paper's evaluation horizon is ours, 5 k T: a ttr beyond it cannot be compared
    horizons = {spec_name(spec): 5 * spec.plan.interval * spec.plan.length for spec in specs}
    console = stdout_console()
    planners = list(dict.fromkeys(s.planner for s in summaries))
    subteams = any(s.subteam != WHOLE_TEAM for s in summaries)
    for metric, title in METRICS:
        table = Table(title=f"{title}: ours / paper")
        table.add_column("env")
        table.add_column("spec")
        table.add_column("N", justify="right")
        if subteams:
            table.add_column("subteam")
        for planner in planners:
            table.add_column(planner, justify="right")
        by_cell = {(s.env, s.spec, s.n, s.subteam): {} for s in summaries}
        for s in summaries:
            by_cell[(s.env, s.spec, s.n, s.subteam)][s.planner] = s
        for (env, spec, n, subteam), cell in by_cell.items():
            texts = []
            for planner in planners:
                summary = cell.get(planner)
                ours = None if summary is None else summary.mean(metric)
                # the paper's specs are one task for every agent: only the whole team compares
                published = (paper.get((spec, env, n, planner, metric))
                             if subteam == WHOLE_TEAM else None)
                texts.append(_pair(metric, ours, published, horizons.get(spec)))
            table.add_row(env, spec, str(n), *([subteam] if subteams else []), *texts)
        console.print(table)
    if plots:
        from mastl_cli.io.eval_plots import plot_summary

        written = plot_summary([s for s in summaries if s.subteam == WHOLE_TEAM], out, paper)
        typer.echo(f"charts: {', '.join(str(p) for p in written)}", err=True)


def _pair(metric: str, ours, published, horizon) -> str:
    def show(value) -> str:
        if value is None:
            return "-"
        if metric.endswith("_rate"):
            return f"{100 * value:.1f}"
        if metric == "ttr":
            return f"{value:.0f}"
        return f"{value:.3g}"

    text = show(ours)
    if published is not None:
        paper_text = show(published.mean)
        if metric == "ttr" and horizon is not None and published.mean > horizon:
            paper_text += " (n/c: > our horizon)"
        text += f" / {paper_text}"
    return text
