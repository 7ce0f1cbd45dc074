"""The safety layer under the formation controller: stop distance, time to collision, teammates, deflection."""
from __future__ import annotations

import math

import pytest

from rhlf.avoidance.ring import Body, Transducer
from rhlf.avoidance.safety import SafetyLayer, SafetySettings, avoid, free_width

S = SafetySettings()                                    # a = 0.3 m/s², reaction 0.25 s, margin 0.05 m
# a P3-DX-like front ring: 90, 50, 30, 10, -10, -30, -50, -90 deg, on a 0.17 m circle
RING = tuple(Transducer(0.17 * math.cos(math.radians(a)), 0.17 * math.sin(math.radians(a)), math.radians(a))
             for a in (90, 50, 30, 10, -10, -30, -50, -90))
BODY = Body(0.25, RING)


def test_stop_distance_follows_the_deceleration_limit():
    assert S.stop_distance(0.3) == pytest.approx(0.3 ** 2 / 0.6 + 0.3 * 0.25 + 0.05)
    assert S.stop_distance(-0.3) == S.stop_distance(0.3)
    for v in (0.05, 0.2, 0.75):
        assert S.speed_for_gap(S.stop_distance(v)) == pytest.approx(v)
    assert S.speed_for_gap(S.margin_m) == 0.0
    assert SafetySettings(decel_mps2=0.6).stop_distance(0.5) < S.stop_distance(0.5)


def test_speed_is_scaled_by_the_time_to_collision():
    wall = [(0.85, 0.0)]                                # 0.6 m in front of the body's front (radius 0.25)
    a = avoid(0.5, 0.0, wall, [], BODY, S)
    assert a.gap_m == pytest.approx(0.6)
    assert a.scale == pytest.approx(0.6 / S.ttc_s / 0.5)  # 2 s to collision at most: 0.3 m/s
    assert a.v == pytest.approx(0.3) and a.acted
    far = avoid(0.15, 0.0, wall, [], BODY, S)
    assert far.scale == 1.0 and not far.acted           # 4 s away: left alone
    assert avoid(-0.5, 0.0, wall, [], BODY, S).scale == 1.0   # backing away from it: free


def drive_at_a_wall(v_cmd: float, wall_x: float, dt: float = 0.1, steps: int = 300):
    """A robot on the x axis commanded at v_cmd towards a wall at x = wall_x under the layer; velocities change
    at most by the deceleration limit per step. Returns (gaps, speeds) per step."""
    layer = SafetyLayer(BODY, S)
    x, v = 0.0, 0.0
    gaps, speeds = [], []
    for k in range(steps):
        readings = [(wall_x - x - tr.x) / math.cos(tr.th) if abs(tr.th) < math.radians(20) else None for tr in RING]
        a = layer.apply(k * dt, v_cmd, 0.0, readings, [])
        v = max(min(a.v, v + S.decel_mps2 * dt), v - S.decel_mps2 * dt)
        x += v * dt
        gaps.append(wall_x - x - BODY.radius_m)
        speeds.append(v)
    return gaps, speeds, layer


def test_a_robot_driving_at_a_wall_never_gets_closer_than_its_stop_distance_and_stops():
    gaps, speeds, layer = drive_at_a_wall(0.5, 6.0)
    assert min(gaps) > 0.0
    assert all(g >= S.stop_distance(v) - 0.02 for g, v in zip(gaps, speeds))
    assert speeds[-1] == pytest.approx(0.0, abs=1e-6)
    assert S.margin_m - 0.01 < gaps[-1] < S.margin_m + 0.05
    layer.close_episode()
    assert len(layer.episodes) == 1 and layer.episodes[0].min_scale == pytest.approx(0.0, abs=1e-9)
    assert "speed down to 0 %" in layer.episodes[0].describe()


def test_a_column_follower_does_not_brake_for_its_own_leader():
    leader_back = [(0.65, 0.0)]                          # its leader's back, 0.4 m ahead of its front
    leader = [(0.65 + 0.18, 0.0)]                        # the leader's broadcast position (an AmigoBot)
    alone = avoid(0.3, 0.0, leader_back, [], BODY, S)
    assert alone.scale < 0.7                             # an unknown obstacle 0.4 m ahead: slowed
    mate = avoid(0.3, 0.0, leader_back, leader, BODY, S)
    assert mate.scale == 1.0 and not mate.acted and mate.teammate_echoes == 1
    # the leader stopped short: 0.1 m ahead is inside the stop distance, teammate or not
    close = avoid(0.3, 0.0, [(0.35, 0.0)], [(0.35 + 0.18, 0.0)], BODY, S)
    assert close.scale < 0.5 and not close.blocked       # held back by a teammate, not by the walls
    # a teammate's body exactly the stop distance ahead by its broadcast position: its pose may be a few cm off
    at_stop = [(0.25 + S.stop_distance(0.3) + S.teammate_radius_m, 0.0)]
    held = avoid(0.3, 0.0, [], at_stop, BODY, S)
    assert held.gap_m == pytest.approx(S.stop_distance(0.3) - S.teammate_pose_margin_m) and held.v < 0.3
    assert S.stop_distance(held.v) == pytest.approx(held.gap_m)


def test_a_robot_turning_hard_still_brakes_for_a_teammate_straight_ahead():
    # a teammate 0.15 m ahead-left of the body; the robot spins right at 1.6 rad/s, so the path turned by half
    # its heading change over a second (0.8 rad) passes it, but a robot braking may not hold its turn
    mate = [(0.25 + 0.25 + 0.15, 0.25)]
    turning = avoid(0.35, -1.6, [], mate, BODY, S)
    assert turning.gap_m == pytest.approx(avoid(0.35, 0.0, [], mate, BODY, S).gap_m)
    assert S.stop_distance(turning.v) <= turning.gap_m + 1e-9 and turning.v < 0.3
    assert avoid(0.35, -1.6, [], [(0.7, 1.0)], BODY, S).scale == 1.0      # beside the path: left alone
    # an obstacle the same way: the straight corridor counts for walls too
    wall = avoid(0.35, -1.6, [(0.7, 0.2)], [], BODY, S)
    assert wall.gap_m == pytest.approx(0.7 - math.sqrt(0.25 ** 2 - 0.2 ** 2)) and wall.scale < 1.0


def test_deflection_turns_away_from_what_blocks_the_way():
    right_front = [(0.55, -0.2)]
    assert avoid(0.3, 0.0, right_front, [], BODY, S).deflect_radps > 0.0     # turns left
    left_front = [(0.55, 0.2)]
    assert avoid(0.3, 0.0, left_front, [], BODY, S).deflect_radps < 0.0
    dead_ahead = [(0.55, 0.0)]
    assert avoid(0.3, 0.0, dead_ahead, [], BODY, S, goal=(2.0, 1.0)).deflect_radps > 0.0   # towards the goal
    assert avoid(0.3, 0.0, dead_ahead, [], BODY, S, goal=(2.0, -1.0)).deflect_radps < 0.0
    assert abs(avoid(0.3, 0.0, right_front, [], BODY, S).deflect_radps) <= S.deflect_max_radps
    assert avoid(0.3, 0.0, [(2.0, -0.2)], [], BODY, S).deflect_radps == 0.0   # beyond its influence


def test_the_free_width_is_the_nearest_wall_on_each_side():
    corridor = [(0.0, 0.6), (0.3, 0.62), (0.0, -0.6), (3.0, -0.1)]   # the last one is beyond the window
    assert free_width(corridor, 0.25, S) == pytest.approx(1.2)
    assert free_width([(0.0, 0.6)], 0.25, S) == math.inf
    assert free_width([(0.8, 0.1), (0.8, -0.1)], 0.25, S) == math.inf      # a wall ahead is not a narrow passage
    assert avoid(0.2, 0.0, corridor[:3], [], BODY, S).width_m == pytest.approx(1.2)


def test_readings_at_the_sonar_cap_are_no_echo():
    readings = [5.0, None, 1.0] + [5.0] * 5
    assert BODY.echoes(readings) == [pytest.approx((RING[2].x + math.cos(RING[2].th), RING[2].y + math.sin(RING[2].th)))]
