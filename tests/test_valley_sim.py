"""The valley in simulation: six robots, walls, sonar, the safety layer and the team's switch to a column."""
from __future__ import annotations

import json

import numpy as np
import pytest

from aria_tools.rhlf_cli import main
from rhlf.formation.scenario import load_scenario
from rhlf.runtime.bodies import scenario_bodies
from rhlf.sim.simulator import simulate
from rhlf.sim.world import point_segment


@pytest.fixture(scope="module")
def valley():
    scenario = load_scenario("valley")
    return simulate(scenario, "fast", bodies=scenario_bodies(scenario))


@pytest.mark.slow
def test_the_team_switches_to_the_column_and_back_from_its_room_reports(valley):
    assert [name for _, name in valley.world.switches] == ["column", "triangle"]
    (t_in, _), (t_out, _) = valley.world.switches
    # the switch comes from the sonar: the leader sees the funnel narrow before it reaches the valley (x = 9 m)
    k = int(round(t_in / valley.scenario.dt))
    assert valley.poses["R1"][k, 0] < 9.0
    # and back once every robot is out of the valley (its walls 0.5 and 0.7 m from the leader's path)
    k = int(round(t_out / valley.scenario.dt))
    for r, p in valley.poses.items():
        assert min(point_segment(p[k, 0], p[k, 1], w) for w in valley.scenario.walls) > 1.0, r
    assert [e.formation.name for e in valley.schedule.entries] == ["triangle", "column", "triangle"]


@pytest.mark.slow
def test_no_contact_and_every_follower_back_in_formation_within_20_s_of_the_last_switch(valley):
    assert valley.world.contacts == []
    t_last = valley.world.switches[-1][0]
    for name in valley.logs:
        e = np.linalg.norm(valley.true_errors(name), axis=1)
        assert e[valley.t >= t_last + 20.0].max() < 0.05, name


@pytest.mark.slow
def test_no_robot_gets_closer_to_a_wall_or_a_teammate_ahead_than_its_stop_distance(valley):
    assert min(valley.world.stop_margin_m.values()) >= 0.0, valley.world.stop_margin_m
    # teammates too, while they reshape the team: a teammate could stop at once, so none is nearer than that
    assert min(valley.world.teammate_stop_margin_m.values()) >= -1e-9, valley.world.teammate_stop_margin_m
    assert min(valley.world.clearance_m.values()) > 0.0
    # the layer did work: the followers were deflected along the bend's walls, and say so
    assert any(valley.world.episodes[r] for r in valley.logs)


def test_rhlf_simulate_reports_the_world_of_a_scenario_with_walls(capsys):
    assert main(["simulate", "valley", "--duration", "5"]) == 0
    out = capsys.readouterr().out
    assert "contacts: none" in out and "switches from the robots' room reports: none" in out
    assert main(["simulate", "valley", "--duration", "5", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["world"]) >= {"contacts", "switches", "clearance_m", "stop_margin_m", "avoidance"}
    assert sorted(doc["world"]["clearance_m"]) == ["R1", "R2", "R3", "R4", "R5", "R6"]
