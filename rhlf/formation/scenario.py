"""Scenarios: initial poses, the group leader's program, the formation schedule and the metric phases.

Loaded from TOML (stdlib ``tomllib``; ``tomli`` on Python 3.10). The built-in scenarios of docs/control.md
(``switch``, ``backwards``, ``stop``) ship as ``rhlf/formation/scenarios/*.toml`` and are documented examples of
the format. This module does file I/O; the math modules do not.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from rhlf.formation.graph import Formation, FormationError, Schedule, ScheduleEntry, formation_from_dict
from rhlf.control.geometry import BearingFrame, Pose
from rhlf.formation.leader import LeaderProgram
from rhlf.formation.narrow import NarrowSwitch


@dataclass(frozen=True)
class Phase:
    """A named time window [t0, t1) (s) over which settling times are measured."""

    name: str
    t0: float
    t1: float


#: A wall of the scenario's world: a segment (x0, y0, x1, y1), world frame, m.
Wall = tuple[float, float, float, float]


@dataclass(frozen=True)
class Scenario:
    """A complete run: robots (ordered, initial poses), leader program, schedule, phases, dt and duration (s);
    optionally the world's walls (segments, m), each robot's profile name and the switch to a column in
    narrow passages."""

    name: str
    robots: Mapping[str, Pose]
    group_leader: str
    leader: LeaderProgram
    schedule: Schedule
    phases: tuple[Phase, ...]
    dt: float = 0.1
    duration: float = 60.0
    bearing: BearingFrame = BearingFrame.LEADER
    description: str = ""
    walls: tuple[Wall, ...] = ()
    profiles: Mapping[str, str] = field(default_factory=dict)
    """Robot name -> robot profile (``amigo-sh``, ``p3dx-sh``...); robots not named take the runtime's default."""
    narrow: NarrowSwitch | None = None
    formations: Mapping[str, Formation] = field(default_factory=dict)
    """Every formation of the file by name (the schedule's and the narrow-passage column)."""

    @property
    def followers(self) -> tuple[str, ...]:
        return self.schedule.followers


def builtin_names() -> tuple[str, ...]:
    """Names of the scenarios shipped with the package."""
    files = resources.files(__package__).joinpath("scenarios").iterdir()
    return tuple(sorted(f.name[:-5] for f in files if f.name.endswith(".toml")))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return scenario_from_dict(tomllib.loads(p.read_text(encoding="utf-8")))
    if str(name_or_path) not in builtin_names():
        raise FileNotFoundError(f"no scenario {name_or_path!r}: give a .toml path or one of {builtin_names()}")
    text = resources.files(__package__).joinpath("scenarios", f"{name_or_path}.toml").read_text(encoding="utf-8")
    return scenario_from_dict(tomllib.loads(text))


def _robots_from_dict(d: Mapping) -> dict[str, Pose]:
    robots = {}
    for name, r in d["robots"].items():
        th = math.radians(float(r["theta_deg"])) if "theta_deg" in r else float(r.get("theta", 0.0))
        robots[name] = Pose(float(r.get("x", 0.0)), float(r.get("y", 0.0)), th)
    return robots


def _profiles_from_dict(d: Mapping) -> dict[str, str]:
    return {name: str(r["profile"]) for name, r in d["robots"].items() if "profile" in r}


def walls_from_list(items) -> tuple[Wall, ...]:
    """Walls from a TOML list of ``[x0, y0, x1, y1]`` (m, world frame); a clear error names a bad one."""
    walls = []
    for i, w in enumerate(items):
        try:
            seg = tuple(float(v) for v in w)
        except (TypeError, ValueError):
            seg = ()
        if len(seg) != 4 or not all(math.isfinite(v) for v in seg):
            raise FormationError(f"walls[{i}] must be [x0, y0, x1, y1] in m, got {w!r}")
        if seg[:2] == seg[2:]:
            raise FormationError(f"walls[{i}] has no length: both ends at ({seg[0]}, {seg[1]})")
        walls.append(seg)
    return tuple(walls)


def _narrow_from_dict(d: Mapping, formations: Mapping[str, Formation]) -> NarrowSwitch | None:
    n = d.get("narrow")
    if n is None:
        return None
    keys = ("enter_s", "leave_s", "transition_s", "back_transition_s", "clearance_m", "hysteresis_m")
    unknown = set(n) - {"formation", *keys}
    if unknown:
        raise FormationError(f"narrow: unknown keys {sorted(unknown)}")
    name = str(n.get("formation", ""))
    if name not in formations:
        raise FormationError(f"narrow.formation must name one of the formations {sorted(formations)}, got {name!r}")
    given = {k: float(n[k]) for k in keys if k in n}
    sw = NarrowSwitch(name, **given)
    if min(given.values(), default=0.0) < 0.0:
        raise FormationError(f"narrow: times and widths must be >= 0, got {dict(n)}")
    return sw


def schedule_from_dict(d: Mapping) -> Schedule:
    """The formations and schedule of a parsed TOML document (keys ``robots``, ``group_leader``,
    ``formations``, ``schedule``; see ``rhlf/formation/scenarios/switch.toml``). Robot order is the ``robots`` order.
    Warns (:class:`rhlf.formation.graph.NearSingularWarning`) when the schedule drives an SSOS follower through
    near-singular geometry."""
    return _schedule(d, formations_from_dict(d))


def formations_from_dict(d: Mapping) -> dict[str, Formation]:
    """Every formation of a parsed TOML document by name, validated."""
    try:
        order = tuple(d["robots"])
        group_leader = str(d.get("group_leader", order[0]))
        return {fname: formation_from_dict(fname, table, order, group_leader)
                for fname, table in d["formations"].items()}
    except KeyError as exc:
        raise FormationError(f"formation file lacks key {exc}") from None


def _schedule(d: Mapping, formations: Mapping[str, Formation]) -> Schedule:
    try:
        entries = []
        for s in d["schedule"]:
            if s["formation"] not in formations:
                raise FormationError(f"schedule names unknown formation {s['formation']!r}; "
                                     f"known: {sorted(formations)}")
            entries.append(ScheduleEntry(float(s["t"]), formations[s["formation"]], float(s.get("transition_s", 0.0))))
        schedule = Schedule(tuple(entries))
        schedule.validate()
        return schedule
    except KeyError as exc:
        raise FormationError(f"formation file lacks key {exc}") from None


def load_schedule(path: str | Path) -> Schedule:
    """Formations and schedule from a TOML file (a scenario file works too)."""
    return schedule_from_dict(tomllib.loads(Path(path).read_text(encoding="utf-8")))


def scenario_from_dict(d: Mapping) -> Scenario:
    """Build a scenario from a parsed TOML document (see ``rhlf/formation/scenarios/switch.toml``)."""
    try:
        robots = _robots_from_dict(d)
        formations = formations_from_dict(d)
        schedule = _schedule(d, formations)
        duration = float(d.get("duration", 60.0))
        phases = tuple(Phase(str(p["name"]), float(p["t0"]), float(p["t1"])) for p in d.get("phases", ())) \
            or (Phase("run", 0.0, duration),)
        return Scenario(name=str(d.get("name", "scenario")), robots=robots, group_leader=schedule.group_leader,
                        leader=LeaderProgram.from_dicts(d.get("leader", ())), schedule=schedule,
                        phases=phases, dt=float(d.get("dt", 0.1)), duration=duration,
                        bearing=BearingFrame(d.get("bearing", "leader")), description=str(d.get("description", "")),
                        walls=walls_from_list(d.get("walls", ())), profiles=_profiles_from_dict(d),
                        narrow=_narrow_from_dict(d, formations), formations=formations)
    except KeyError as exc:
        raise FormationError(f"scenario lacks key {exc}") from None
