"""Capture -> replay gives back the very states the live client had."""
from __future__ import annotations

import pytest

from aria_link.client import Robot, SipTimeout, replay_capture
from aria_link.emulator import FirmwareSettings
from aria_link.link import read_capture

from test_client_helpers import TRANSPORTS, emulated, wait_until


def _drive_and_record(robot, seconds: float) -> dict[int, object]:
    live = {robot.state.sip_count: robot.state}
    robot.add_listener(lambda s: live.__setitem__(s.sip_count, s))
    robot.enable_motors()
    robot.request_encoders(True)
    robot.request_io("continuous")
    t0 = robot.clock.now()
    k = 0
    while robot.clock.now() < t0 + seconds:
        k += 1
        robot.set_velocity(0.3, 0.4 if (k // 10) % 2 else -0.4)
        try:
            robot.wait_for_sip(0.3)
        except SipTimeout:
            pass
    return live


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_capture_replay_same_state_sequence(kind, tmp_path):
    cap = tmp_path / "run.cap"
    with emulated(kind, virtual=True, speed=10) as (emu, er, clock):
        with Robot.connect(er.url, clock=clock, capture=cap, handle_signals=False) as robot:
            live = _drive_and_record(robot, 4.0)
    result = replay_capture(cap)
    assert result.links == 1
    assert len(result.states) >= max(live)
    for count, state in live.items():
        assert result.states[count - 1] == state  # same time, pose, velocities, sonar, io, encoders
    assert result.states[-1].encoders is not None and result.states[-1].io is not None
    assert result.config is not None and result.config.subtype == "p3dx-sh"
    assert result.profile.subtype == "p3dx-sh"


def test_replay_through_reconnects_and_noise(tmp_path):
    cap = tmp_path / "noisy.cap"
    settings = FirmwareSettings(reset_baud=2)  # a HOSTBAUD switch on the way, too
    faults = "drop=0.005,corrupt=0.005,unplug=0.5@3,seed=5"
    with emulated("pty", virtual=True, speed=10, faults=faults, settings=settings, link_dir=str(tmp_path)) \
            as (emu, er, clock):
        with Robot.connect(er.url, clock=clock, capture=cap, backoff=(0.1, 0.2), handle_signals=False) as robot:
            live = _drive_and_record(robot, 3.5)
            assert wait_until(lambda: robot.stats.reconnects >= 1, 20)
            t = clock.now()
            while clock.now() < t + 1.0:
                try:
                    s = robot.wait_for_sip(0.3)
                    live[s.sip_count] = s
                except SipTimeout:
                    pass
    result = replay_capture(cap)
    assert result.links >= 2
    assert any(r.kind == "baud" for r in read_capture(cap))
    for count, state in live.items():
        assert result.states[count - 1] == state
    assert result.parser.bad_checksum > 0


def test_replay_profile_override_and_missing_marker(tmp_path):
    cap = tmp_path / "x.cap"
    with emulated("tcp", profile="amigo-sh") as (emu, er, _):
        with Robot.connect(er.url, capture=cap, handle_signals=False) as robot:
            robot.wait_for_sip(2.0)
    assert replay_capture(cap).states[0].sonar.__len__() == 8
    assert len(replay_capture(cap, profile="p3dx-sh").states[0].sonar) == 16
