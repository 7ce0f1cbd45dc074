"""The client's handshake against the emulator over a pty and over TCP: fresh robot, robot still open
(idle and moving), silent robot, wrong baud, baud switching, profile selection."""
from __future__ import annotations

import dataclasses
import math

import pytest
import serial

from aria_link.client import ConnectError, HandshakeError, HandshakeOptions, LinkState, Robot
from aria_link.emulator import FirmwareSettings
from aria_link.profiles import load_profile
from aria_link.protocol import Command, encode_command

from test_client_helpers import TRANSPORTS, BaudProxy, emulated, raw_open, silent_pty, silent_tcp, wait_until

FAST = HandshakeOptions(sync_timeout=0.25, max_sync_timeouts=3)


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_fresh_robot_connects_and_reads_config(kind):
    with emulated(kind) as (emu, er, _):
        with Robot.connect(er.url, handle_signals=False) as robot:
            assert robot.link_state is LinkState.CONNECTED
            assert robot.identity.subtype == "p3dx-sh" and robot.identity.robot_type == "Pioneer"
            assert robot.profile.subtype == "p3dx-sh"
            assert robot.config is not None and robot.config.watchdog_ms == 2000
            assert robot.limits.v_max == pytest.approx(robot.config.trans_vel_max / 1000)
            state = robot.state
            assert state is not None and state.battery == pytest.approx(12.5)
            assert len(state.sonar) == 16
            assert [c.number for c in er.commands[:4]] == [0, 1, 2, 1]  # SYNC0, SYNC1, SYNC2, OPEN
            assert er.firmware.stats.opens == 1
        assert robot.link_state is LinkState.CLOSED
        assert wait_until(lambda: er.firmware.state == "closed", 5)
        last = [c.name for c in er.commands][-4:]
        assert last == ["VEL", "RVEL", "ENABLE", "CLOSE"]


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_still_open_robot_is_closed_and_reconnected(kind):
    with emulated(kind) as (emu, er, _):
        raw_open(er.url)
        assert er.firmware.state == "open"
        with Robot.connect(er.url, handle_signals=False) as robot:
            assert robot.link_state is LinkState.CONNECTED
            assert er.firmware.stats.closes >= 1 and er.firmware.stats.opens == 2
            robot.wait_for_sip(2.0)


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_still_open_moving_robot_is_stopped_first(kind):
    with emulated(kind) as (emu, er, _):
        raw_open(er.url, drive_mm_s=300)
        assert wait_until(lambda: er.body.v > 0.1, 5)
        with Robot.connect(er.url, handle_signals=False) as robot:
            assert not robot.state.motors_enabled
            assert wait_until(lambda: er.body.v == 0.0, 5)
            assert robot.wait_for_sip(2.0).v == 0.0


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_silent_robot_fails_with_a_clear_message(kind):
    ctx = silent_pty() if kind == "pty" else silent_tcp()
    with ctx as url:
        with pytest.raises(HandshakeError, match="silent.*SYNC packets went unanswered"):
            Robot.connect(url, handshake=FAST, handle_signals=False)


def test_unopenable_port_is_a_connect_error(tmp_path):
    with pytest.raises(ConnectError, match="cannot open"):
        Robot.connect(str(tmp_path / "ttyNONE"), handle_signals=False)


def test_wrong_baud_fails_and_autobaud_finds_the_rate():
    with emulated("tcp") as (emu, er, _):
        proxy = BaudProxy(er.url, robot_baud=38400)
        try:
            with pytest.raises(HandshakeError, match="at 9600 baud"):
                Robot.connect(proxy.url, baud=9600, handshake=FAST, handle_signals=False)
            opts = dataclasses.replace(FAST, baud_probe_timeout=0.15)
            with Robot.connect(proxy.url, baud=9600, autobaud=True, handshake=opts, handle_signals=False) as robot:
                assert robot.baud == 38400
                robot.wait_for_sip(2.0)
        finally:
            proxy.close()


def test_hostbaud_switch_and_restore_on_close():
    settings = FirmwareSettings(reset_baud=2)
    with emulated("pty", settings=settings) as (emu, er, _):
        robot = Robot.connect(er.url, handle_signals=False)
        try:
            assert robot.baud == 38400  # the profile's SwitchToBaudRate, confirmed by a packet
            assert er.firmware.baud == 38400
            assert any(c.name == "HOSTBAUD" and c.arg == 2 for c in er.commands)
            robot.wait_for_sip(2.0)
            link = robot._link
        finally:
            robot.close()
        assert link.baud == 9600  # restored before the port was closed
        assert wait_until(lambda: er.firmware.baud == 9600, 5)  # the robot's default again after CLOSE


def test_hostbaud_not_on_tcp():
    settings = FirmwareSettings(reset_baud=2)
    with emulated("tcp", settings=settings) as (emu, er, _):
        with Robot.connect(er.url, handle_signals=False) as robot:
            assert not any(c.name == "HOSTBAUD" for c in er.commands)
            assert robot.baud == 9600


def test_hostbaud_falls_back_when_unconfirmed():
    settings = FirmwareSettings(reset_baud=2)
    with emulated("tcp", settings=settings) as (emu, er, _):
        # the robot follows HOSTBAUD, the proxy does not let 38400 through: no packet confirms it
        proxy = BaudProxy(er.url, robot_baud=9600)
        try:
            opts = dataclasses.replace(FAST, baud_confirm_timeout=0.3)
            with Robot.connect(proxy.url, handshake=opts, handle_signals=False) as robot:
                assert robot.baud == 9600
                robot.wait_for_sip(2.0)
        finally:
            proxy.close()


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_profile_chosen_from_subtype(kind):
    with emulated(kind, profile="amigo-sh") as (emu, er, _):
        with Robot.connect(er.url, handle_signals=False) as robot:
            assert robot.identity.subtype == "amigo-sh"
            assert robot.profile.subtype == "amigo-sh"
            assert len(robot.state.sonar) == 8
            assert robot.limits.v_top <= 1.0 + 1e-9  # AmigoBot's absolute limit


def test_profile_override():
    with emulated("tcp", profile="amigo-sh") as (emu, er, _):
        with Robot.connect(er.url, profile="p3dx-sh", handle_signals=False) as robot:
            assert robot.identity.subtype == "amigo-sh"
            assert robot.profile.subtype == "p3dx-sh"


def test_unknown_subtype_is_refused_unless_overridden():
    weird = dataclasses.replace(load_profile("p3dx-sh"), subtype="weird-bot")
    with emulated("tcp", profile=weird) as (emu, er, _):
        with pytest.raises(ConnectError, match="weird-bot.*no built-in profile"):
            Robot.connect(er.url, handle_signals=False)
        assert er.firmware.state == "closed"
        with Robot.connect(er.url, profile=load_profile("p3dx-sh"), handle_signals=False) as robot:
            assert robot.identity.subtype == "weird-bot"
            assert math.isfinite(robot.state.battery)


def test_params_dir_overrides_by_robot_name(tmp_path):
    (tmp_path / "bob.p").write_text("MaxVelocity 400\n")
    with emulated("tcp", name="bob") as (emu, er, _):
        with Robot.connect(er.url, params_dir=tmp_path, handle_signals=False) as robot:
            assert robot.identity.name == "bob"
            assert robot.profile.max_velocity == 400
            assert robot.limits.v_top == pytest.approx(0.4)


def _raw_open_then_switch(url: str) -> None:
    """A client that OPENs, switches the robot to 38400 with HOSTBAUD and dies without CLOSE."""
    raw_open(url)
    port = serial.serial_for_url(url, timeout=0.05)
    try:
        port.write(encode_command(Command.HOSTBAUD, 2))
        port.flush()
    finally:
        port.close()


@pytest.mark.parametrize("kind", ["pty", "inproc"])
def test_baud_sensitive_link_switch_and_restore(kind):
    settings = FirmwareSettings(reset_baud=2)
    with emulated(kind, settings=settings, baud_sensitive=True) as (emu, er, _):
        with Robot.connect(er.url, handle_signals=False) as robot:
            assert robot.baud == 38400 and er.firmware.baud == 38400
            for _ in range(5):
                robot.wait_for_sip(2.0)  # SIPs only arrive if both sides really run at 38400
            assert robot.stats.bad_checksum == 0
        assert wait_until(lambda: er.firmware.baud == 9600, 5)
        with Robot.connect(er.url, handle_signals=False, switch_baud=False) as robot:  # and again, at 9600
            assert robot.baud == 9600
            robot.wait_for_sip(2.0)


def test_robot_left_open_at_another_rate_is_recovered():
    with emulated("pty", baud_sensitive=True) as (emu, er, _):
        _raw_open_then_switch(er.url)
        assert wait_until(lambda: er.firmware.baud == 38400, 5)
        # plain connect at 9600: two unanswered SYNCs, CLOSE at every rate, then the handshake works
        with Robot.connect(er.url, baud=9600, handshake=FAST, handle_signals=False) as robot:
            assert robot.baud == 9600
            robot.wait_for_sip(2.0)
            assert er.firmware.stats.closes >= 1


def test_autobaud_on_a_baud_sensitive_link():
    with emulated("pty", baud_sensitive=True) as (emu, er, _):
        _raw_open_then_switch(er.url)
        assert wait_until(lambda: er.firmware.baud == 38400, 5)
        opts = dataclasses.replace(FAST, baud_probe_timeout=0.15)
        with Robot.connect(er.url, baud=9600, autobaud=True, handshake=opts, handle_signals=False) as robot:
            # found streaming at 38400, CLOSEd (the robot went back to 9600), found again at 9600
            assert robot.baud == 9600
            robot.wait_for_sip(2.0)


def test_late_config_is_asked_for_again_and_taken():
    with emulated("tcp") as (emu, er, _):
        fw = er.firmware
        real = fw._open_command
        dropped = []

        def deaf_to_config(cmd, now):  # the first CONFIG requests go unanswered
            if cmd.name == "CONFIG" and len(dropped) < 6:
                dropped.append(now)
                return
            real(cmd, now)

        fw._open_command = deaf_to_config
        opts = dataclasses.replace(FAST, config_timeout=0.3)
        with Robot.connect(er.url, handshake=opts, handle_signals=False) as robot:
            assert robot.config is None
            assert robot.limits.v_max == pytest.approx(2.2)  # the profile's maximum meanwhile
            robot.set_limits(v_max=0.5)
            assert wait_until(lambda: robot.config is not None, 15)
            assert robot.limits.v_max == pytest.approx(0.5)  # the application's own limit survives
            assert robot.config.trans_vel_max == 500  # the robot reports the SETV it got
