"""Formation schedules as the plain tables the group server sends in ``formation`` messages.

The tables are those of the scenario TOML format (``rhlf/formation/scenarios/*.toml``): ``robots`` (ordered names),
``group_leader``, ``formations`` ({name: {follower: relation table}}) and ``schedule`` ([{t, formation,
transition_s}]). Angles travel in radians (keys ``psi``, ``beta``), lengths in metres, times in seconds.
Building a schedule from received tables goes through :mod:`rhlf.formation.graph`, which validates it
(:class:`~rhlf.formation.graph.FormationError` for anything inconsistent).
"""
from __future__ import annotations

from typing import Any, Mapping

from rhlf.formation.graph import Formation, FormationError, Relation, Sbos, Schedule, ScheduleEntry, formation_from_dict


def relation_to_dict(rel: Relation) -> dict[str, Any]:
    """A relation as a TOML/JSON table (radians)."""
    if isinstance(rel, Sbos):
        return {"kind": "sbos", "leader": rel.leader, "l": rel.l, "psi": rel.psi, "beta": rel.beta}
    return {"kind": "ssos", "leaders": list(rel.leaders), "l": list(rel.l), "side": rel.side.value, "beta": rel.beta}


def schedule_to_dict(schedule: Schedule) -> dict[str, Any]:
    """The schedule as tables (see the module docstring); formations are named by their own names."""
    forms: dict[str, Formation] = {}
    for e in schedule.entries:
        forms.setdefault(e.formation.name, e.formation)
    return {"robots": list(schedule.robots), "group_leader": schedule.group_leader,
            "formations": {n: {f: relation_to_dict(r) for f, r in fm.relations.items()} for n, fm in forms.items()},
            "schedule": [{"t": e.t, "formation": e.formation.name, "transition_s": e.transition_s}
                         for e in schedule.entries]}


def schedule_from_dict(d: Mapping[str, Any]) -> Schedule:
    """Build and validate a schedule from tables; raises FormationError naming the problem."""
    try:
        robots = tuple(str(r) for r in d["robots"])
        leader = str(d["group_leader"])
        forms = {str(n): formation_from_dict(str(n), t, robots, leader) for n, t in d["formations"].items()}
        entries = []
        for s in d["schedule"]:
            name = str(s["formation"])
            if name not in forms:
                raise FormationError(f"schedule names unknown formation {name!r}")
            entries.append(ScheduleEntry(float(s["t"]), forms[name], float(s.get("transition_s", 0.0))))
        return Schedule(tuple(entries))
    except (KeyError, TypeError, AttributeError) as exc:
        raise FormationError(f"schedule tables malformed: {exc!r}") from None


def schedule_entries(schedule: Schedule) -> list[list]:
    """The schedule's entries as an agent reports them in its ``status``: [[t s, formation name, transition s]]."""
    return [[e.t, e.formation.name, e.transition_s] for e in schedule.entries]


def schedule_from_entries(entries: list, formations: Mapping[str, Formation]) -> Schedule:
    """A schedule of reported entries (:func:`schedule_entries`) over known ``formations`` (name -> formation);
    raises FormationError naming an unknown formation or entries out of order."""
    out = []
    for t, name, transition_s in entries:
        if name not in formations:
            raise FormationError(f"schedule names unknown formation {name!r}")
        out.append(ScheduleEntry(float(t), formations[name], float(transition_s)))
    return Schedule(tuple(out))
