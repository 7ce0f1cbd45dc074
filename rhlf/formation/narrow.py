"""The group's switch to a column where the formation cannot keep its shape (pure logic, SI units).

Every robot reports its room each cycle (:class:`RoomReport`: the free width its sonar sees around it, and
whether its safety layer is holding it back). The group decides, not one robot: :class:`NarrowWatch` switches
the whole team to the column formation once some robot has reported a width below what the scheduled formation
needs (its nominal lateral span plus ``clearance_m``), or being blocked, for ``enter_s`` without a break; it
switches back to the scheduled formation once every robot has reported room enough (the need plus
``hysteresis_m``) and none blocked for ``leave_s``. Each switch is a smooth transition (``transition_s`` into
the column, ``back_transition_s`` out of it).
The group server runs it on the agents' reports; the simulator runs the same on its robots'. A restarted
server continues from the schedule the agents report they run (:meth:`NarrowWatch.adopt`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from rhlf.formation.graph import Formation, Schedule, ScheduleEntry


@dataclass(frozen=True)
class NarrowSwitch:
    """The scenario's settings: the column formation's name, ``enter_s`` and ``leave_s`` (s) a narrow or a
    clear report must hold before a switch, and the transition to the column (s)."""

    formation: str
    enter_s: float = 0.5
    leave_s: float = 5.0
    transition_s: float = 6.0
    back_transition_s: float | None = None
    """The transition (s) back from the column (None: ``transition_s``): catching up forward is quicker than
    dropping back into a column."""
    clearance_m: float = 0.8
    """Width (m) a formation needs beyond its robots' lateral span: a robot's width and room to steer."""
    hysteresis_m: float = 0.3


@dataclass(frozen=True)
class RoomReport:
    """A robot's room: free width (m, inf: open on a side) and whether its safety layer holds it back."""

    width_m: float = math.inf
    blocked: bool = False


def room_reports(postures: Mapping[str, Mapping]) -> dict[str, RoomReport]:
    """The room reports in the robots' latest posture bodies (``room``: [free width m or None, blocked]);
    robots that send none are left out."""
    out = {}
    for robot, body in postures.items():
        room = body.get("room")
        if room is not None:
            out[robot] = RoomReport(math.inf if room[0] is None else float(room[0]), bool(room[1]))
    return out


def lateral_span(f: Formation) -> float:
    """Spread (m) of the formation's robots across the group leader's heading, in its nominal shape."""
    ys = [p.y for p in f.nominal_shape().values()]
    return max(ys) - min(ys)


class NarrowWatch:
    """Decides the team's schedule from the robots' room reports (see the module docstring)."""

    def __init__(self, switch: NarrowSwitch, schedule: Schedule, column: Formation) -> None:
        self.switch = switch
        self.base = schedule
        self.column = column
        self.schedule = schedule
        """The schedule in force: the base one with the switches made so far."""
        self.in_column = False
        self.switches: list[tuple[float, str]] = []
        """(schedule time s, formation name) of every switch made."""
        self._since: float | None = None

    def need(self, t: float) -> float:
        """Width (m) the scheduled formation at schedule time t needs."""
        return lateral_span(self.base.formation_at(t)) + self.switch.clearance_m

    def update(self, t: float, reports: Mapping[str, RoomReport]) -> Schedule | None:
        """Feed the reports at schedule time t (s); the new schedule when the team switches, else None."""
        need = self.need(t)
        if not self.in_column:
            if self.base.formation_at(t) == self.column:
                self._since = None
                return None
            hold = any(r.blocked or r.width_m < need for r in reports.values())
            limit = self.switch.enter_s
        else:
            hold = all(not r.blocked and r.width_m >= need + self.switch.hysteresis_m for r in reports.values())
            limit = self.switch.leave_s
        if not hold:
            self._since = None
            return None
        if self._since is None:
            self._since = t
        if t - self._since < limit - 1e-9:
            return None
        self._since = None
        return self._switch(t)

    def explains(self, schedule: Schedule) -> bool:
        """True when ``schedule`` is the base one with switches to and from the column as this watch makes them
        (every entry is the base's, a column entry, or a return to the base's formation of its time)."""
        if schedule.robots != self.base.robots or schedule.group_leader != self.base.group_leader:
            return False
        return all(e in self.base.entries or e.formation == self.column
                   or e.formation == self.base.formation_at(e.t) for e in schedule.entries)

    def adopt(self, schedule: Schedule) -> None:
        """Continue from ``schedule`` (the one the team runs, after a restart of the group server; it must be one
        :meth:`explains`): the switches it holds are this watch's, and it is in the column when its last
        switch went there."""
        if not self.explains(schedule):
            raise ValueError("the schedule is not the base schedule with switches to and from the column")
        made = [e for e in schedule.entries if e not in self.base.entries]
        self.schedule = schedule
        self.switches = [(e.t, e.formation.name) for e in made]
        self.in_column = bool(made) and made[-1].formation == self.column
        self._since = None

    def _switch(self, t: float) -> Schedule:
        kept = tuple(e for e in self.schedule.entries if e.t <= t)
        if not self.in_column:
            entries = kept + (ScheduleEntry(t, self.column, self.switch.transition_s),)
            name = self.column.name
        else:
            future = tuple(e for e in self.base.entries if e.t > t)
            back = self.switch.back_transition_s
            back = self.switch.transition_s if back is None else back
            entries = kept + (ScheduleEntry(t, self.base.formation_at(t), back),) + future
            name = self.base.formation_at(t).name
        self.in_column = not self.in_column
        self.schedule = Schedule(entries)
        self.switches.append((t, name))
        return self.schedule


__all__ = ["NarrowSwitch", "NarrowWatch", "RoomReport", "lateral_span", "room_reports"]
