"""The safety layer and the narrow-passage switch over the real protocol: agents on emulated robots in walls."""
from __future__ import annotations

from pathlib import Path

import pytest

from rhlf.formation.scenario import load_scenario
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings

DATA = Path(__file__).resolve().parent / "data"


def test_a_leader_e_stopped_mid_column_causes_no_rear_contact():
    scenario = load_scenario(DATA / "column_estop.toml")
    stopped = {}

    def estop(team: EmulatedTeam, t: float) -> None:
        if t >= 10.0 and not stopped:
            robot = team.emulator["R1"]
            with team.emulator.world.lock:       # the red button: the motors lose power at once
                robot.body.emergency_stop()
                robot.body.enable(False)
            stopped["t"] = t

    with EmulatedTeam(scenario, TeamSettings(gains="fast")) as team:
        assert all(a.guard is not None for a in team.agents.values())      # walls: every agent guarded
        team.run(16.0, lambda t, d: estop(team, t))
        world = team.emulator.world
        poses = team.emulator.true_poses()
        speeds = {n: team.emulator[n].true_velocity[0] for n in poses}
    assert stopped and world.contacts == 0, world.contact_log
    xs = [poses[f"R{i}"][0] for i in range(1, 7)]
    assert xs == sorted(xs, reverse=True)                                  # still a column, in order
    gaps = [xs[i] - xs[i + 1] - (0.18 if i == 0 else 0.25) - 0.25 for i in range(5)]
    assert min(gaps) > 0.05                                                 # each stopped short of the one ahead
    assert all(abs(v) < 0.02 for v in speeds.values()), speeds


def test_agents_report_the_room_their_sonar_sees():
    scenario = load_scenario(DATA / "column_estop.toml")
    with EmulatedTeam(scenario, TeamSettings(gains="fast")) as team:
        team.run(4.0)
        rooms = {r: b.get("room") for r, b in team.server.postures.items()}
    for r, room in rooms.items():     # the corridor's walls, seen by the sonars across it (a cone's echo
        assert room is not None and room[0] is not None and 0.9 <= room[0] <= 1.3, (r, room)   # is on its axis)
        assert room[1] is False


@pytest.mark.slow
def test_demo_d_switches_the_emulated_team_to_its_column_from_the_robots_sonar(tmp_path):
    from rhlf.runtime.demo import run_demo
    [result] = run_demo(tmp_path, keys="D", duration_s=60.0, plots=False)
    doc = result.document
    assert doc["experiment"] == "D" and doc["scenario"] == "valley" and len(doc["followers"]) == 5
    assert [name for _, name in doc["switches"]] == ["column"]
    assert 30.0 < doc["switches"][0][0] < 50.0
    assert doc["contacts"] == []
    assert any("formation column from the robots' room reports" in text for _, _, text in doc["events"])


def test_the_default_demo_leaves_experiment_d_out(monkeypatch, tmp_path):
    from rhlf.runtime import demo
    ran = []
    monkeypatch.setattr(demo, "run_experiment", lambda exp, *a, **k: ran.append(exp.key) or _Done(exp))
    monkeypatch.setattr(demo, "write_summary", lambda *a: None)
    demo.run_demo(tmp_path)
    assert ran == ["A", "B", "C"]
    ran.clear()
    demo.run_demo(tmp_path, keys="ABCD")
    assert ran == ["A", "B", "C", "D"]


class _Done:
    def __init__(self, exp):
        self.experiment = exp
        self.document = {"interrupted": False}
