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


class _Rows:
    """A run log that keeps its rows in memory."""

    def __init__(self) -> None:
        self.rows: list[dict] = []

    def write(self, row) -> None:
        self.rows.append(dict(row))


WALL_AHEAD = """
name = "wall_ahead"
dt = 0.1
duration = 20.0
group_leader = "R1"
walls = [[2.5, -2.0, 2.5, 2.0]]
[robots]
R1 = { x = 0.0, y = 0.0, theta_deg = 0.0, profile = "amigo-sh" }
R2 = { x = -0.9, y = 0.0, theta_deg = 0.0, profile = "p3dx-sh" }
[[leader]]
t0 = 0.0
t1 = 20.0
v = 0.3
w = 0.0
[formations.column]
R2 = { kind = "sbos", leader = "R1", l = 0.9, psi_deg = 180.0 }
[[schedule]]
t = 0.0
formation = "column"
[[phases]]
name = "run"
t0 = 0.0
t1 = 20.0
"""


def test_the_run_log_keeps_the_command_the_safety_layer_sent(tmp_path):
    path = tmp_path / "wall_ahead.toml"
    path.write_text(WALL_AHEAD)
    log = _Rows()
    with EmulatedTeam(load_scenario(path), TeamSettings(gains="fast"), log) as team:
        robot = team.robots["R1"]
        sent = []
        drive = robot.set_velocity

        def recorded(v, w=0.0):
            out = drive(v, w)
            sent.append(out[0])
            return out

        robot.set_velocity = recorded
        team.run(12.0)
        x_end = team.emulator.true_poses()["R1"][0]
    logged = [r["v_cmd"] for r in log.rows if r["robot"] == "R1"]
    assert 2.5 - 0.18 - 0.2 < x_end < 2.5 - 0.18            # the leader's program drove on; the layer stopped it
    assert logged[-1] == pytest.approx(0.0, abs=0.002) and max(logged) > 0.25
    # one row per command after the start, each the command the robot was sent (rounded to whole mm/s there)
    assert len(logged) > 100 and sent[-len(logged):] == pytest.approx(logged, abs=0.0015)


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


def _run_until(team: EmulatedTeam, cond, max_s: float) -> None:
    """Step the lock-step until cond() (virtual time)."""
    t_end = team.clock.now() + max_s
    while not cond():
        assert team.clock.now() <= t_end, f"condition not met within {max_s} s"
        team.step()


def test_a_server_restarted_mid_valley_continues_the_teams_column():
    with EmulatedTeam(load_scenario("valley"), TeamSettings(gains="fast")) as team:
        _run_until(team, lambda: team.server.narrow.in_column, 60.0)
        t_column = team.server.narrow.switches[-1][0]
        team.run(12.0)      # in the valley's funnel, in the column
        team.kill_server()
        _run_until(team, lambda: all(a.state == "holding" for a in team.agents.values()), 3.0)
        new = team.restart_server(epoch="d" * 16)
        assert new.schedule != team.agents["R2"].core.schedule      # it starts from the scenario's schedule
        _run_until(team, lambda: not new.preflight_problems() and new.paused_at() is not None, 5.0)
        assert new.narrow.in_column and new.narrow.switches == [(t_column, "column")]
        assert any("formation column continued from the agents' reports" in x for _, _, x in new.lost_events)
        assert new.resume() == []
        _run_until(team, lambda: all(a.state == "running" for a in team.agents.values()), 2.0)
        for _ in range(50):
            team.step()
        t = new.schedule_time()
        assert all(a.core.schedule == new.schedule for n, a in team.agents.items() if n != "R1")
        assert new.schedule.formation_at(t).name == "column" and new.narrow.switches == [(t_column, "column")]
        assert team.emulator.world.contacts == 0, team.emulator.world.contact_log


def _long_column(n: int) -> str:
    robots = "".join(f'R{k} = {{ x = {-(k - 1) * 1.0}, y = 0.0, theta_deg = 0.0, profile = "p3dx-sh" }}\n'
                     for k in range(1, n + 1))
    relations = "".join(f'R{k} = {{ kind = "sbos", leader = "R{k - 1}", l = 1.0, psi_deg = 180.0 }}\n'
                        for k in range(2, n + 1))
    return (f'name = "long_column"\ndt = 0.1\nduration = 20.0\ngroup_leader = "R1"\n'
            f'walls = [[-10.0, 0.6, 10.0, 0.6], [-10.0, -0.6, 10.0, -0.6]]\n[robots]\n{robots}'
            f'[[leader]]\nt0 = 0.0\nt1 = 20.0\nv = 0.1\nw = 0.0\n[formations.column]\n{relations}'
            f'[[schedule]]\nt = 0.0\nformation = "column"\n[[phases]]\nname = "run"\nt0 = 0.0\nt1 = 20.0\n')


def test_a_guarded_agent_hears_its_leaders_and_the_teammates_its_sonar_can_reach_only(tmp_path):
    path = tmp_path / "long_column.toml"
    path.write_text(_long_column(8))                      # 8 robots 1 m apart in a corridor
    with EmulatedTeam(load_scenario(path), TeamSettings(gains="constant")) as team:
        heard = []
        team.agents["R8"].bus.subscribe(None, lambda m: heard.append((m.kind, m.sender)))
        team.run(3.0)
        rear = team.agents["R8"]
        assert rear.guard is not None and rear.team.robots() == ["R7"]          # its leader's postures only
        assert sorted(rear.nearby.robots()) == ["R3", "R4", "R5", "R6"]      # within 5.5 m, but its leader
        assert {s for k, s in heard if k == "posture"} == {"R7"}
        assert {k for k, _ in heard} <= {"posture", "status", "plan", "heartbeat", "formation", "command", "fix",
                                          "neighbours"}
        mid = team.agents["R4"]
        assert sorted(mid.nearby.robots()) == ["R1", "R2", "R5", "R6", "R7", "R8"]
