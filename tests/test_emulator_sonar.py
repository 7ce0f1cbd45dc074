"""The emulator's sonar as it really is (cones, grazing incidence, noise, other robots) and robot-robot contact."""
from __future__ import annotations

import math
import random
import statistics

import pytest

from aria_link.clock import VirtualClock
from aria_link.emulator import NOISELESS, Emulator, RobotSpec, Segment, SonarModel, sonar_range
from aria_link.emulator.walls import SONAR_MAX_RANGE_M
from aria_link.protocol import Command as C

from test_emulator import Raw, open_enabled, run

WALL_AHEAD = [Segment(2.0, -3.0, 2.0, 3.0)]          # the line x = 2, facing a transducer at the origin
CORRIDOR = [Segment(-5.0, 0.6, 20.0, 0.6), Segment(-5.0, -0.6, 20.0, -0.6)]


def test_the_nearest_echo_inside_the_cone_is_the_perpendicular():
    # 10 deg off the wall's normal: a single ray would read 2/cos(10 deg) = 2.031 m; the cone holds the normal
    assert sonar_range(NOISELESS, 0.0, 0.0, math.radians(10.0), WALL_AHEAD) == pytest.approx(2.0)
    # 25 deg off: the normal is outside the 15 deg half-cone; the nearest ray (10 deg off the normal) echoes
    assert sonar_range(NOISELESS, 0.0, 0.0, math.radians(25.0), WALL_AHEAD) == pytest.approx(
        2.0 / math.cos(math.radians(10.0)), rel=1e-3)


def test_a_wall_at_grazing_incidence_sends_no_echo():
    # 70 deg off the normal: every ray of the cone meets the wall at 55 deg or more: the echo goes elsewhere
    assert sonar_range(NOISELESS, 0.0, 0.0, math.radians(70.0), WALL_AHEAD) == SONAR_MAX_RANGE_M
    # a corridor 1.2 m wide: looking along it the walls vanish, looking across it they are 0.6 m away
    assert sonar_range(NOISELESS, 0.0, 0.0, 0.0, CORRIDOR) == SONAR_MAX_RANGE_M
    assert sonar_range(NOISELESS, 0.0, 0.0, math.radians(10.0), CORRIDOR) == SONAR_MAX_RANGE_M
    assert sonar_range(NOISELESS, 0.0, 0.0, math.radians(90.0), CORRIDOR) == pytest.approx(0.6)
    assert sonar_range(NOISELESS, 0.0, 0.0, math.radians(-50.0), CORRIDOR) < 1.0


def test_other_robots_bodies_echo_and_the_wall_behind_them_is_hidden():
    body = [(1.0, 0.1, 0.25)]
    assert sonar_range(NOISELESS, 0.0, 0.0, 0.0, WALL_AHEAD, body) == pytest.approx(math.hypot(1.0, 0.1) - 0.25)
    # a body just outside the cone is not seen; its flank at the cone's edge is
    assert sonar_range(NOISELESS, 0.0, 0.0, 0.0, [], [(1.0, 0.7, 0.25)]) == SONAR_MAX_RANGE_M
    flank = sonar_range(NOISELESS, 0.0, 0.0, 0.0, [], [(1.0, 0.45, 0.25)])
    assert math.hypot(1.0, 0.45) - 0.25 < flank < 1.2


def test_range_noise_is_seeded_and_of_the_model_s_size():
    model = SonarModel(noise_std_m=0.01, noise_fraction=0.0)
    a = [sonar_range(model, 0.0, 0.0, 0.0, WALL_AHEAD, rng=random.Random(7)) for _ in range(3)]
    b = [sonar_range(model, 0.0, 0.0, 0.0, WALL_AHEAD, rng=random.Random(7)) for _ in range(3)]
    assert a == b
    rng = random.Random(3)
    samples = [sonar_range(model, 0.0, 0.0, 0.0, WALL_AHEAD, rng=rng) for _ in range(2000)]
    assert statistics.mean(samples) == pytest.approx(2.0, abs=0.002)
    assert statistics.stdev(samples) == pytest.approx(0.01, rel=0.1)


def test_a_robot_ahead_shows_in_the_sips_sonar():
    specs = [RobotSpec("p3dx-sh", name="back", pose=(0.0, 0.0, 0.0)),
             RobotSpec("amigo-sh", name="front", pose=(1.5, 0.0, 0.0))]
    with Emulator(specs, clock=VirtualClock(), sonar=NOISELESS) as emu:
        raw = Raw("emu://back")
        raw.handshake()
        readings: dict[int, int] = {}
        for sip in run(emu, raw, 1.0):
            readings.update(dict(sip.sonar))
        p = raw.profile.sonars
        # discs 3 and 4 look 10 deg either side of ahead: the AmigoBot's back (radius 0.18 m) is inside both cones
        for k in (3, 4):
            expected = math.hypot(1.5 - p[k].x, p[k].y) - 0.18
            assert readings[k] == pytest.approx(expected * 1000, abs=2)
        assert readings[0] == 5000           # looking left: nothing
        raw.close()


def test_robots_that_touch_stop_with_their_stall_bits_and_the_contact_is_counted():
    specs = [RobotSpec("p3dx-sh", name="a", pose=(0.0, 0.0, 0.0)),
             RobotSpec("p3dx-sh", name="b", pose=(1.2, 0.0, 0.0))]
    with Emulator(specs, clock=VirtualClock()) as emu:
        ra, rb = Raw("emu://a"), Raw("emu://b")
        open_enabled(emu, ra)
        open_enabled(emu, rb)
        ra.send(C.VEL, 300)               # a drives into b, which stands
        sips_a, sips_b = both(emu, ra, rb, 6.0)
        ax, bx = emu["a"].true_pose[0], emu["b"].true_pose[0]
        assert bx - ax == pytest.approx(0.5, abs=0.01)       # two radii of 0.25 m: they touch, no overlap
        assert emu.world.contacts == 1
        assert [(c.robot, c.other) for c in emu.world.contact_log] == [("a", "b")]
        assert sips_b[-1].stalled                             # the robot that was hit shows it too
        assert sips_a[-1].stalled and sips_a[-1].left_vel_raw == sips_a[-1].right_vel_raw == 0   # wheels blocked
        ra.send(C.VEL, -200)              # backing off ends the contact; the stall bits clear
        sips_a, sips_b = both(emu, ra, rb, 2.0)
        assert not sips_a[-1].stalled and not sips_b[-1].stalled
        assert emu.world.contacts == 1
        ra.close()
        rb.close()


def both(emu, ra, rb, seconds):
    """Advance with both clients' heartbeats; their SIPs meanwhile."""
    sips_a, sips_b = [], []
    for _ in range(int(seconds / 0.5)):
        emu.advance(0.5)
        sips_a += ra.sips()
        sips_b += rb.sips()
        ra.send(C.PULSE)
        rb.send(C.PULSE)
    return sips_a, sips_b


def test_a_robot_hitting_a_wall_is_a_contact():
    with Emulator([RobotSpec("amigo-sh", name="w")], clock=VirtualClock(), walls=[(1.0, -5.0, 1.0, 5.0)]) as emu:
        raw = Raw("emu://w", "amigo-sh")
        open_enabled(emu, raw)
        raw.send(C.VEL, 300)
        run(emu, raw, 5.0)
        assert [(c.robot, c.other) for c in emu.world.contact_log] == [("w", "wall")]
        raw.close()
