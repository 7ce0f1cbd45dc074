"""The group's switch to a column in narrow passages (rhlf.formation.narrow) and the built-in valley."""
from __future__ import annotations

import math

import pytest

from rhlf.formation.graph import Formation, Schedule, ScheduleEntry
from rhlf.formation.narrow import NarrowSwitch, NarrowWatch, RoomReport, lateral_span
from rhlf.formation.scenario import load_scenario

VALLEY = load_scenario("valley")
SW = NarrowSwitch("column", enter_s=0.5, leave_s=5.0, transition_s=20.0, back_transition_s=10.0)
WIDE, NARROW = RoomReport(), RoomReport(width_m=1.2)


def watch() -> NarrowWatch:
    return NarrowWatch(SW, VALLEY.schedule, VALLEY.formations["column"])


def feed(w: NarrowWatch, t0: float, t1: float, reports, dt: float = 0.1):
    out = []
    k = 0
    while t0 + k * dt < t1 - 1e-9:
        new = w.update(t0 + k * dt, reports)
        if new is not None:
            out.append((round(t0 + k * dt, 1), new))
        k += 1
    return out


def test_the_valley_has_six_robots_walls_1_2_m_apart_and_a_column():
    assert VALLEY.followers == ("R2", "R3", "R4", "R5", "R6")
    assert VALLEY.profiles == {"R1": "amigo-sh", **{f"R{i}": "p3dx-sh" for i in range(2, 7)}}
    assert lateral_span(VALLEY.formations["triangle"]) == pytest.approx(2.4, abs=1e-3)
    assert lateral_span(VALLEY.formations["column"]) == pytest.approx(0.0)
    # the straight part of the valley: the walls y = 0.5 and y = -0.7
    ys = sorted({w[1] for w in VALLEY.walls if w[1] == w[3]})
    assert ys[-1] - ys[0] == pytest.approx(1.2)
    assert VALLEY.narrow.formation == "column" and VALLEY.schedule.switch_times() == ()


def test_a_narrow_report_switches_the_team_to_the_column_after_enter_s():
    w = watch()
    assert feed(w, 0.0, 10.0, {"R1": WIDE, "R2": WIDE}) == []
    assert feed(w, 10.0, 10.3, {"R1": NARROW, "R2": WIDE}) == []           # 0.3 s: not yet
    assert feed(w, 10.3, 10.5, {"R1": WIDE}) == []                        # a break starts the count again
    [(t, sched)] = feed(w, 10.5, 12.0, {"R1": NARROW, "R2": WIDE})
    assert t == pytest.approx(11.0) and w.in_column
    last = sched.entries[-1]
    assert last.t == pytest.approx(11.0) and last.formation.name == "column" and last.transition_s == 20.0
    assert sched.formation_at(40.0).name == "column"
    # blocked robots count as narrow too; in the column nothing more happens while it is narrow
    assert feed(w, 12.0, 30.0, {"R1": NARROW, "R3": RoomReport(blocked=True)}) == []


def test_the_team_goes_back_only_once_every_robot_has_room_for_leave_s():
    w = watch()
    feed(w, 0.0, 1.0, {"R1": NARROW})
    assert w.in_column
    need = w.need(5.0)
    assert need == pytest.approx(2.4 + SW.clearance_m, abs=1e-3)
    between = RoomReport(width_m=need + 0.5 * SW.hysteresis_m)                # the hysteresis band: stays
    assert feed(w, 1.0, 20.0, {"R1": WIDE, "R6": between}) == []
    assert feed(w, 20.0, 24.0, {"R1": WIDE, "R6": WIDE}) == []                # 4 s of room: not yet
    assert feed(w, 24.0, 24.5, {"R1": WIDE, "R6": NARROW}) == []
    [(t, sched)] = feed(w, 24.5, 31.0, {"R1": WIDE, "R6": WIDE})
    assert t == pytest.approx(29.5) and not w.in_column
    assert sched.entries[-1].formation.name == "triangle" and sched.entries[-1].transition_s == 10.0
    assert [e.formation.name for e in sched.entries] == ["triangle", "column", "triangle"]
    assert w.switches == [(pytest.approx(0.5), "column"), (pytest.approx(29.5), "triangle")]


def test_a_new_watch_continues_from_the_schedule_the_team_runs():
    first = watch()
    feed(first, 0.0, 1.0, {"R1": NARROW})                                    # the column at 0.5 s
    later = watch()                                                          # a restarted server's
    assert later.explains(first.schedule) and not later.in_column
    later.adopt(first.schedule)
    assert later.in_column and later.switches == [(pytest.approx(0.5), "column")]
    assert feed(later, 1.0, 10.0, {"R1": NARROW}) == []                      # no second switch to the column
    [(t, sched)] = feed(later, 10.0, 16.0, {"R1": WIDE})                     # back after leave_s of room
    assert t == pytest.approx(15.0) and not later.in_column
    assert [e.formation.name for e in sched.entries] == ["triangle", "column", "triangle"]
    again = watch()
    again.adopt(sched)                                                       # out of the column again
    assert not again.in_column and [n for _, n in again.switches] == ["column", "triangle"]
    wedge = Formation("wedge", VALLEY.schedule.robots, "R1", dict(VALLEY.formations["column"].relations))
    foreign = Schedule((VALLEY.schedule.entries[0], ScheduleEntry(3.0, wedge, 5.0)))
    assert not again.explains(foreign)                                       # not this watch's switch
    with pytest.raises(ValueError, match="not the base schedule with switches"):
        again.adopt(foreign)


def test_a_narrow_table_naming_no_formation_is_refused():
    from rhlf.formation.graph import FormationError
    from rhlf.formation.scenario import scenario_from_dict
    import sys
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    from importlib import resources
    text = resources.files("rhlf.formation").joinpath("scenarios", "valley.toml").read_text(encoding="utf-8")
    d = tomllib.loads(text)
    d["narrow"]["formation"] = "file"
    with pytest.raises(FormationError, match="narrow.formation must name one of the formations"):
        scenario_from_dict(d)
    d["narrow"] = {"formation": "column", "enter_s": -1.0}
    with pytest.raises(FormationError, match="must be >= 0"):
        scenario_from_dict(d)
    assert math.isinf(RoomReport().width_m)
