"""Metrics, scenarios, the simulator and the ``rhlf simulate`` command."""
import json
import math
from dataclasses import astuple

import numpy as np
import pytest

from aria_tools.rhlf_cli import main
from rhlf.formation.graph import FormationError
from rhlf.sim.metrics import NEVER, NOT_REACHED, RUN_ENDED, SETTLED, Phase, follower_metrics, settling, settling_time
from rhlf.formation.scenario import builtin_names, load_scenario, scenario_from_dict
from rhlf.sim.simulator import simulate


def test_settling_time_definition():
    t = np.arange(0, 10, 0.1)
    x = np.where(t < 3.05, 1.0, 0.0)
    assert settling_time(t, x, 0.5, 0.0, 10.0) == pytest.approx(3.1)
    assert settling_time(t, x, 0.5, 2.0, 10.0) == pytest.approx(1.1)
    assert settling_time(t, np.zeros_like(t), 0.5, 0.0, 10.0) == 0.0
    late = np.where(t < 8.5, 1.0, 0.0)                 # holds for less than 2 s before the end
    assert settling_time(t, late, 0.5, 0.0, 10.0) is None
    assert settling_time(t, np.ones_like(t), 0.5, 0.0, 10.0) is None


def test_settling_says_why_there_is_no_time():
    t = np.round(np.arange(0, 10.05, 0.1), 10)           # a run from 0 to 10 s
    x = np.where(t < 3.05, 1.0, 0.0)                     # below the threshold from 3.1 s on
    assert astuple(settling(t, x, 0.5, 0.0, 10.0)) == (pytest.approx(3.1), SETTLED)
    assert settling(t, x, 0.5, 4.0, 12.0).t == 0.0       # ended inside [4, 12) after 6 s below: that counts
    assert settling(t, x, 0.5, 0.0, 20.0).t == pytest.approx(3.1)
    late = np.where(t < 8.55, 1.0, 0.0)                  # below only for the last 1.4 s
    assert astuple(settling(t, late, 0.5, 0.0, 10.0)) == (None, NEVER)          # the phase ended: never
    assert astuple(settling(t, late, 0.5, 0.0, 30.0)) == (None, RUN_ENDED)      # the run ended inside the phase
    assert astuple(settling(t, np.ones_like(t), 0.5, 0.0, 30.0)) == (None, RUN_ENDED)
    assert astuple(settling(t, np.ones_like(t), 0.5, 0.0, 10.0)) == (None, NEVER)
    assert astuple(settling(t, x, 0.5, 12.0, 20.0)) == (None, NOT_REACHED)      # the run ended before the phase
    runtime_log = t[t < 9.95]                            # a log whose last sample is one cycle before the end
    assert settling(runtime_log, late[t < 9.95], 0.5, 0.0, 10.0).status == NEVER


def test_a_shortened_simulation_reads_run_ended_and_not_reached(capsys):
    assert main(["simulate", "switch", "--gains", "constant", "--duration", "61", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["settle_time_from"] == "phase start"
    for f in doc["followers"].values():
        first, second = f["phases"]
        assert first["t_e_status"] == "settled" and first["t_e"] == round(first["t_e"], 1)
        assert second["t_e"] is None and second["t_e_status"] == "not settled (run ended)"
        assert f["ie2"] == round(f["ie2"], 4)
    assert main(["simulate", "switch", "--gains", "constant", "--duration", "30"]) == 0
    out = capsys.readouterr().out
    assert "settling times: s after the start of each phase" in out
    assert "|e|<0.05: not reached" in out and "never" not in out


def test_follower_metrics_integral_and_ranges():
    t = np.linspace(0, 2, 21)
    e = np.column_stack([np.ones_like(t), np.zeros_like(t), np.zeros_like(t)])
    g = np.column_stack([np.linspace(0.1, 0.5, 21), np.full(21, 0.3), np.ones(21)])
    m = follower_metrics(t, e, g, [Phase("all", 0, 2)])
    assert m.ie2 == pytest.approx(2.0)
    assert m.k_x == pytest.approx((0.1, 0.5)) and m.k_theta == (0.3, 0.3) and m.k_y is None


def test_builtin_scenarios_load_with_the_notes_values():
    assert {"switch", "backwards", "stop"} <= set(builtin_names())
    s = load_scenario("switch")
    assert list(s.robots) == ["R1", "R2", "R3"]
    assert s.robots["R2"].theta == pytest.approx(-math.pi / 2)
    assert [p.name for p in s.phases] == ["collateral", "sequential"]
    assert s.schedule.switch_times() == (60.0,)
    assert s.leader.command(140.0) == (0.15, 0.05)
    b = load_scenario("backwards")
    assert b.leader.command(10.0) == (-0.15, 0.0)


def test_scenario_errors_are_clear():
    with pytest.raises(FileNotFoundError, match="switch"):
        load_scenario("no-such-scenario")
    doc = {"robots": {"R1": {"x": 0, "y": 0}, "R2": {"x": 1, "y": 0}},
           "formations": {"f": {"R2": {"kind": "sbos", "leader": "R1", "l": 1.0}}},
           "schedule": [{"t": 0, "formation": "g"}]}
    with pytest.raises(FormationError, match="unknown formation 'g'"):
        scenario_from_dict(doc)


def test_scenario_file_by_path(tmp_path):
    p = tmp_path / "pair.toml"
    p.write_text('name = "pair"\nduration = 3.0\n[robots]\nA = { x = 0, y = 0 }\nB = { x = -1, y = 0.2 }\n'
                 '[[leader]]\nt0 = 0\nt1 = 3\nv = 0.1\n[formations.f]\nB = { kind = "sbos", leader = "A", l = 1.0, '
                 'psi_deg = 180 }\n[[schedule]]\nt = 0\nformation = "f"\n')
    res = simulate(load_scenario(p), "constant")
    assert len(res.logs["B"].t) == 31


def test_simulation_is_deterministic_and_keeps_phases():
    a = simulate(load_scenario("backwards"), "paper", duration=5.0).document()
    b = simulate(load_scenario("backwards"), "paper", duration=5.0).document()
    a.pop("decision_time_s"), b.pop("decision_time_s")
    assert a == b


def test_cli_json_document_shape(capsys):
    assert main(["simulate", "stop", "--gains", "fast", "--json"]) == 0
    out = capsys.readouterr().out
    doc = json.loads(out)
    assert set(doc) == {"scenario", "gains", "bearing", "settle_time_from", "followers", "decision_time_s", "plans"}
    assert doc["plans"] == "none"
    assert doc["scenario"] == "stop" and doc["gains"] == "fast" and doc["bearing"] == "leader"
    r2 = doc["followers"]["R2"]
    assert {"phases", "ie2", "k_x", "k_theta"} <= set(r2)
    assert [p["name"] for p in r2["phases"]] == ["moving", "stopped"]
    assert set(r2["phases"][0]) == {"name", "t0", "t1", "t_ey", "t_ey_status", "t_e", "t_e_status"}
    assert set(doc["decision_time_s"]) == {"median", "max"}


def test_cli_table_and_bad_scenario(capsys):
    assert main(["simulate", "switch", "--gains", "constant", "--bearing", "world", "--duration", "10"]) == 0
    out = capsys.readouterr().out
    assert "R2" in out and "R3" in out and "collateral" in out and "bearing world" in out
    assert main(["simulate", "nowhere"]) == 2


def test_cli_plans_and_teleop(capsys):
    assert main(["simulate", "backwards", "--plans", "--teleop", "--duration", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["plans"] == "current command"
    assert main(["simulate", "backwards", "--plans", "--duration", "3"]) == 0
    assert "plans program" in capsys.readouterr().out
    assert main(["simulate", "backwards", "--teleop"]) == 2
    assert "--teleop needs --plans" in capsys.readouterr().err


def test_smooth_switch_keeps_errors_small_where_instant_switch_jumps():
    import dataclasses
    from rhlf.formation.graph import Schedule, ScheduleEntry
    base = load_scenario("switch")
    e0, e1 = base.schedule.entries
    smooth = dataclasses.replace(base, schedule=Schedule((e0, ScheduleEntry(e1.t, e1.formation, transition_s=8.0))))
    jump = {}
    for name, s in (("instant", base), ("smooth", smooth)):
        res = simulate(s, "fast", duration=64.0)
        a = res.logs["R2"].arrays()
        k = int(np.searchsorted(a["t"], 60.0))
        jump[name] = np.linalg.norm(a["e"][k + 1]) - np.linalg.norm(a["e"][k - 1])
    assert jump["instant"] > 0.5          # R2's desired posture leaps from 1 m left to 1 m behind
    assert abs(jump["smooth"]) < 0.05     # the smooth transition spreads it over 8 s


def test_leader_frame_bearing_leaves_a_bounded_residual_in_turns_world_frame_none():
    """docs/control.md, section 1: with the bearing in the leader frame the desired point slides sideways in a turn."""
    import dataclasses
    from rhlf.formation.leader import LeaderProgram, Segment
    s = load_scenario("backwards")
    s = dataclasses.replace(s, leader=LeaderProgram((Segment(0.0, 60.0, -0.15, 0.05),)))
    tail = {}
    for frame in ("leader", "world"):
        res = simulate(s, "fast", bearing=frame, duration=60.0)
        a = res.logs["R2"].arrays()
        tail[frame] = float(np.abs(a["e"][a["t"] > 40.0]).max())
    assert tail["world"] < 0.01
    assert 0.005 < tail["leader"] < 0.2


def test_control_math_never_imports_aria_link_nor_does_io():
    import ast
    import pathlib
    import rhlf
    root = pathlib.Path(rhlf.__file__).parent
    for path in sorted(root.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                assert not any(a.name.startswith("aria_link") for a in node.names), path.name
            elif isinstance(node, ast.ImportFrom):
                assert not (node.module or "").startswith("aria_link"), path.name
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("open", "print"):
                assert path.name == "scenario.py", f"{path.name} does I/O"
