"""Team composition: which of a file's named specs each agent plans for (`--team`)."""

from __future__ import annotations

import re

from mastl_cli.dsl.spec import Spec
from mastl_cli.errors import SpecTeamError

WHOLE_TEAM = "all"  # the sub-team of every agent, in results (so no spec may be named so)
_ENTRY = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*(\d+)\s*$")


def even_split(names: tuple[str, ...], n_agents: int) -> dict[str, int]:
    """`n_agents` split evenly over `names` in order, the remainder to the first names."""
    share, extra = divmod(n_agents, len(names))
    return {name: share + (index < extra) for index, name in enumerate(names)}


def parse_team(text: str, spec: Spec) -> dict[str, int]:
    """`NAME=COUNT[,NAME=COUNT...]` as {name: count} in the file's order of the names (a name
    left out gets 0 agents)."""
    if not spec.is_team:
        raise SpecTeamError(f"--team is for a file with named specs (spec NAME = ...); "
                            f"{spec.filename} has one spec for every agent")
    counts: dict[str, int] = {}
    for entry in text.split(","):
        match = _ENTRY.match(entry)
        if match is None:
            raise SpecTeamError(f"--team takes NAME=COUNT[,NAME=COUNT...], like "
                                f"{spec.names[0]}=4,{spec.names[-1]}=4; '{entry.strip()}' is "
                                "not of that form")
        name, count = match.group(1), int(match.group(2))
        if name not in spec.names:
            raise SpecTeamError(f"--team names '{name}', which {spec.filename} does not "
                                f"define (its named specs: {', '.join(spec.names)})")
        if name in counts:
            raise SpecTeamError(f"--team gives '{name}' twice")
        counts[name] = count
    return {name: counts.get(name, 0) for name in spec.names}


def agent_specs(spec: Spec, n_agents: int, team: str | None = None) -> tuple[str, ...] | None:
    """Each agent's spec name [n_agents] for a file with named specs (agents take the specs
    in order of their index: the first count of agents the first name, and so on), from
    `team` or, without it, the even split; None for a file with one spec for every agent."""
    if not spec.is_team:
        if team is not None:
            parse_team(team, spec)  # raises: --team without named specs
        return None
    counts = even_split(spec.names, n_agents) if team is None else parse_team(team, spec)
    total = sum(counts.values())
    if total != n_agents:
        raise SpecTeamError(f"--team counts add up to {total}, not to the {n_agents} agents of "
                            f"--n; make them add up")
    return tuple(name for name, count in counts.items() for _ in range(count))


def team_text(names: tuple[str, ...] | None) -> str:
    """A composition as --team writes it (each named spec's count, in first-seen order), from
    agent_specs `names`; "" for one spec for every agent."""
    if names is None:
        return ""
    return ",".join(f"{name}={names.count(name)}" for name in dict.fromkeys(names))


def subteams(names: tuple[str, ...] | None, n_agents: int) -> dict[str, list[int]]:
    """The agents' indices by sub-team: "all" (every agent), then, for a team (`names`, its
    agent_specs), each named spec's agents in the order the names first appear."""
    groups: dict[str, list[int]] = {WHOLE_TEAM: list(range(n_agents))}
    for index, name in enumerate(names or ()):
        groups.setdefault(name, []).append(index)
    return groups


__all__ = ["WHOLE_TEAM", "agent_specs", "even_split", "parse_team", "subteams", "team_text"]
