"""The emulated firmware through a plain pyserial port (``emu://``) on the virtual clock.

No aria_link client here: every test talks bytes to the robot with pyserial and the codec, exactly as
any ARCOS client would, and checks what a user of the robot would notice (replies, SIP stream, where
the robot goes, when it stops).
"""
from __future__ import annotations

import math

import pytest
import serial

from aria_link.clock import VirtualClock
from aria_link.emulator import NOISELESS, Emulator, FirmwareSettings, MotionNoise, RobotSpec, rectangle
from aria_link.emulator.camera import CeilingCamera
from aria_link.profiles import load_profile
from aria_link.protocol import (
    Command, ConfigRecord, EncoderRecord, IoRecord, MotorSip, OdometryTracker, PacketParser, decode,
    encode_command, encode_packet,
)

C = Command


class Raw:
    """A bare client: a pyserial port, the codec's parser and nothing else."""

    def __init__(self, url: str, profile: str = "p3dx-sh") -> None:
        self.port = serial.serial_for_url(url, timeout=0)
        self.parser = PacketParser()
        self.profile = load_profile(profile)
        self.sent: list[bytes] = []

    def send(self, cmd, arg=None) -> None:
        frame = encode_command(cmd, arg)
        self.sent.append(frame)
        self.port.write(frame)

    def packets(self):
        data = self.port.read(self.port.in_waiting)
        return [decode(p, self.profile) for p in self.parser.feed(data)]

    def sips(self) -> list[MotorSip]:
        return [r for r in self.packets() if isinstance(r, MotorSip)]

    def handshake(self) -> None:
        for step in (0, 1, 2):
            self.send(step)
            assert [getattr(r, "step", None) for r in self.packets()] == [step]
        self.send(C.OPEN, 1)

    def close(self) -> None:
        self.port.close()


@pytest.fixture
def emu():
    clock = VirtualClock()
    e = Emulator([RobotSpec("p3dx-sh", name="emu-test")], clock=clock)
    yield e
    e.close()


@pytest.fixture
def raw(emu):
    r = Raw("emu://emu-test")
    yield r
    r.close()


def run(emu, raw, seconds, pulse=True):
    """Advance virtual time, sending a PULSE every 0.5 s as a client's heartbeat does (unless
    ``pulse`` is False); return the SIPs the client received meanwhile."""
    sips = []
    left = seconds
    while left > 1e-9:
        step = min(0.5, left)
        emu.advance(step)
        left -= step
        sips += raw.sips()
        if pulse and left > 1e-9:
            raw.send(C.PULSE)
    return sips


def open_enabled(emu, raw):
    raw.handshake()
    raw.send(C.ENABLE, 1)
    emu.advance(0.1)
    raw.packets()


# --------------------------------------------------------------------------------------------- handshake


def test_handshake_byte_by_byte_after_garbage(emu):
    port = serial.serial_for_url("emu://emu-test", timeout=0)
    for b in bytes.fromhex("574D53320D"):  # ARIA's "WMS2\r" for old radio modems
        port.write(bytes([b]))
    replies = []
    for request, reply in ((b"\xfa\xfb\x03\x00\x00\x00", b"\xfa\xfb\x03\x00\x00\x00"),
                           (b"\xfa\xfb\x03\x01\x00\x01", b"\xfa\xfb\x03\x01\x00\x01")):
        for b in request:
            port.write(bytes([b]))
        replies.append(port.read(100))
        assert replies[-1] == reply
    for b in b"\xfa\xfb\x03\x02\x00\x02":
        port.write(bytes([b]))
    sync2 = port.read(100)
    # the three strings: robot name, type, subtype
    assert sync2[3] == 0x02 and sync2[4:-2] == b"emu-test\x00Pioneer\x00p3dx-sh\x00"
    assert PacketParser().feed(sync2)[0].frame == sync2  # a valid frame
    port.write(bytes.fromhex("FAFB06013B0100023B"))  # OPEN as ARIA sends it (int 1)
    emu.advance(0.1)
    assert PacketParser().feed(port.read(1000))[0].type == 0x32
    port.close()


def test_unexpected_packet_resets_the_sync_step(emu, raw):
    raw.send(0)
    assert raw.packets()[0].step == 0
    raw.send(2)  # SYNC2 before SYNC1: not answered, back to step 0
    assert raw.packets() == []
    raw.send(1)  # SYNC1 now is unexpected too
    assert raw.packets() == []
    raw.handshake()  # a fresh handshake works
    emu.advance(0.1)
    assert len(raw.sips()) == 1


def test_sips_stream_at_the_profile_cycle_and_config_reply(emu, raw):
    raw.handshake()
    raw.send(C.CONFIG, 1)
    config = [r for r in raw.packets() if isinstance(r, ConfigRecord)]
    assert len(config) == 1
    cfg = config[0]
    assert cfg.trans_vel_top > 0 and cfg.rot_vel_top > 0 and cfg.trans_vel_max > 0 and cfg.rot_vel_max > 0
    assert cfg.trans_accel > 0 and cfg.trans_decel > 0 and cfg.rot_accel > 0 and cfg.rot_decel > 0
    assert (cfg.sip_cycle_ms, cfg.watchdog_ms, cfg.reset_baud) == (100, 2000, 0)
    assert (cfg.subtype, cfg.name) == ("p3dx-sh", "emu-test")
    sips = run(emu, raw, 2.0)
    assert len(sips) == 20  # one every 100 ms of virtual time
    assert all(not s.moving for s in sips)  # 0x32: stopped
    assert not sips[-1].motors_enabled
    assert sips[-1].battery_v == pytest.approx(12.5)
    assert sips[-1].rotvel_x10 == 0 and sips[-1].fault_flags == 0  # tail through the fault flags


def test_reset_baud_is_configurable_and_hostbaud_accepted():
    with Emulator([RobotSpec("amigo-sh", name="baud", settings=FirmwareSettings(reset_baud=2))],
                  clock=VirtualClock()) as emu:
        raw = Raw("emu://baud", "amigo-sh")
        raw.handshake()
        raw.send(C.CONFIG, 1)
        assert [r for r in raw.packets() if isinstance(r, ConfigRecord)][0].reset_baud == 2
        raw.send(C.HOSTBAUD, 2)
        raw.send(0)
        assert emu["baud"].firmware.baud == 38400
        assert len(run(emu, raw, 0.5)) == 5  # still streaming after the switch
        raw.send(C.CLOSE, 1)
        assert emu["baud"].firmware.baud == 9600  # back to the default after CLOSE
        raw.close()


# --------------------------------------------------------------------------------------------- motion


def exact_arc(pose, v, w, t):
    x, y, th = pose
    if abs(w) < 1e-12:
        return x + v * t * math.cos(th), y + v * t * math.sin(th), th
    return (x + v / w * (math.sin(th + w * t) - math.sin(th)),
            y - v / w * (math.cos(th + w * t) - math.cos(th)), th + w * t)


def test_reported_pose_follows_the_commanded_arc(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.VEL, 300)
    raw.send(C.RVEL, 20)
    sips = run(emu, raw, 3.0)  # ramps: 1 s to 300 mm/s, 0.2 s to 20 deg/s
    assert sips[-1].moving and sips[-1].v_mps == pytest.approx(0.3, abs=0.001)
    assert math.degrees(sips[-1].w_radps) == pytest.approx(20.0, abs=0.1)
    odo = OdometryTracker(raw.profile)
    start = odo.update_sip(sips[-1])
    sips = run(emu, raw, 5.0)
    for k, sip in enumerate(sips, 1):
        x, y, th = odo.update_sip(sip)
        ex, ey, eth = exact_arc(start, 0.3, math.radians(20), 0.1 * k)
        assert math.hypot(x - ex, y - ey) < 0.0015  # whole-mm wire resolution
        assert abs(th - eth) < math.radians(0.1)


def test_ten_seconds_of_constant_commands_land_on_the_exact_arc(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.VEL, 400)
    raw.send(C.RVEL, -15)
    run(emu, raw, 3.0)
    robot = emu["emu-test"]
    start = robot.true_pose
    run(emu, raw, 10.0)
    x, y, th = robot.true_pose
    ex, ey, eth = exact_arc(start, 0.4, math.radians(-15), 10.0)
    assert math.hypot(x - ex, y - ey) < 0.001
    assert abs(math.remainder(th - eth, 2 * math.pi)) < math.radians(0.1)


def test_ramps_match_an_independent_fine_integration(emu, raw):
    """Accelerating from rest: the model agrees with a 0.1 ms Euler integration of the same servo."""
    open_enabled(emu, raw)
    start = emu["emu-test"].true_pose
    raw.send(C.VEL, 500)
    raw.send(C.RVEL, 30)
    run(emu, raw, 10.0)
    a, alpha = 0.3, math.radians(100)  # profile accelerations (mm/s^2, deg/s^2 in the CONFIG)
    x, y, th = start
    v = w = 0.0
    h = 1e-4
    for _ in range(100_000):
        v2, w2 = min(0.5, v + a * h), min(math.radians(30), w + alpha * h)
        vm, wm = 0.5 * (v + v2), 0.5 * (w + w2)
        x += vm * h * math.cos(th + 0.5 * wm * h)
        y += vm * h * math.sin(th + 0.5 * wm * h)
        th += wm * h
        v, w = v2, w2
    rx, ry, rth = emu["emu-test"].true_pose
    assert math.hypot(rx - x, ry - y) < 0.001
    assert abs(math.remainder(rth - th, 2 * math.pi)) < math.radians(0.1)


def test_velocity_limits_and_accelerations_are_honoured(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.VEL, 3000)  # beyond the working maximum (750 mm/s)
    sips = run(emu, raw, 0.5)
    assert sips[-1].v_mps == pytest.approx(0.3 * 0.5, abs=0.002)  # 300 mm/s^2 ramp
    sips = run(emu, raw, 4.0)
    assert sips[-1].v_mps == pytest.approx(0.75, abs=0.001)
    raw.send(C.SETV, 400)
    raw.send(C.SETA, -600)  # faster deceleration
    raw.send(C.VEL, 3000)
    sips = run(emu, raw, 0.3)
    assert sips[-1].v_mps == pytest.approx(0.75 - 0.6 * 0.3, abs=0.002)  # slowing at 600 mm/s^2
    sips = run(emu, raw, 0.5)
    assert sips[-1].v_mps == pytest.approx(0.4, abs=0.001)  # down to the new maximum
    raw.send(C.SETA, 5000)  # above the top (1000): clamped to it
    assert emu["emu-test"].body.limits.trans_accel_mps2 == pytest.approx(1.0)
    raw.send(C.SETRV, 45)
    raw.send(C.RVEL, -200)
    sips = run(emu, raw, 2.0)
    assert math.degrees(sips[-1].w_radps) == pytest.approx(-45.0, abs=0.1)
    raw.send(C.SETRV, 1000)  # beyond the top rotational speed (360)
    assert math.degrees(emu["emu-test"].body.limits.rot_vel_max_radps) == pytest.approx(360)


def test_vel2_drives_the_wheels(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.VEL2, (10, 20))  # 200 and 400 mm/s
    sips = run(emu, raw, 3.0)
    assert (sips[-1].left_vel_raw, sips[-1].right_vel_raw) == (200, 400)


def test_move_and_heading_modes(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.MOVE, 1000)
    sips = run(emu, raw, 8.0)
    odo = OdometryTracker(raw.profile)
    x, y, th = odo.update_sip(sips[-1])
    assert x == pytest.approx(1.0, abs=0.002) and not sips[-1].moving
    raw.send(C.HEAD, 90)
    sips = run(emu, raw, 5.0)
    assert math.degrees(sips[-1].th_rad) == pytest.approx(90, abs=0.2) and not sips[-1].moving
    raw.send(C.DHEAD, -45)
    sips = run(emu, raw, 5.0)
    assert math.degrees(sips[-1].th_rad) == pytest.approx(45, abs=0.2)
    raw.send(C.MOVE, -500)
    sips = run(emu, raw, 6.0)
    assert emu["emu-test"].true_pose[0] == pytest.approx(1.0 - 0.5 * math.cos(math.radians(45)), abs=0.003)
    raw.send(C.SETO)
    sips = run(emu, raw, 0.2)
    assert (sips[-1].x_raw, sips[-1].y_raw, sips[-1].th_raw) == (0, 0, 0)


def test_stop_and_estop(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.VEL, 500)
    run(emu, raw, 2.0)
    raw.send(C.STOP)
    sips = run(emu, raw, 0.5)
    assert 0.0 < sips[-1].v_mps < 0.5  # decelerating at 300 mm/s^2
    raw.send(C.VEL, 500)
    run(emu, raw, 2.0)
    raw.send(C.ESTOP)
    sips = run(emu, raw, 0.1)
    assert sips[-1].v_mps == 0.0 and not sips[-1].moving


def test_motion_commands_need_enabled_motors(emu, raw):
    raw.handshake()
    raw.send(C.VEL, 300)
    sips = run(emu, raw, 1.0)
    assert sips[-1].v_mps == 0.0 and emu["emu-test"].firmware.stats.ignored_disabled == 1
    raw.send(C.ENABLE, 1)
    sips = run(emu, raw, 0.2)
    assert sips[-1].motors_enabled and sips[-1].v_mps == 0.0  # enabling never lurches


def test_odometry_wraps_at_15_bits_and_heading_at_4096(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.SETA, 1000)
    raw.send(C.SETV, 2200)
    raw.send(C.VEL, 2200)
    odo = OdometryTracker(raw.profile)
    xs = []
    for _ in range(17):
        for sip in run(emu, raw, 1.0):
            xs.append(sip.x_raw)
            odo.update_sip(sip)
    assert max(xs) > 32000 and any(b < a for a, b in zip(xs, xs[1:]))  # wrapped past 32767
    true_x = emu["emu-test"].true_pose[0]
    assert true_x > 33.0 and odo.x == pytest.approx(true_x, abs=0.002)
    raw.send(C.VEL, 0)
    raw.send(C.RVEL, 100)
    ths = [s.th_raw for s in run(emu, raw, 8.0)]
    assert all(0 <= t < 4096 for t in ths) and any(b < a for a, b in zip(ths, ths[1:]))


# --------------------------------------------------------------------------------------------- watchdog


def test_watchdog_stops_a_silent_client_and_the_next_command_rearms(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.VEL, 300)
    sips = run(emu, raw, 1.9, pulse=False)
    assert sips[-1].v_mps == pytest.approx(0.3, abs=0.001)  # still going just before 2 s
    sips = run(emu, raw, 1.5, pulse=False)
    assert sips[-1].v_mps == 0.0 and not sips[-1].moving  # braked (300 mm/s at 300 mm/s^2 takes 1 s)
    assert len(sips) == 15  # SIPs kept coming
    assert emu["emu-test"].firmware.stats.watchdog_trips == 1
    raw.send(C.VEL, 200)
    sips = run(emu, raw, 1.5)
    assert sips[-1].v_mps == pytest.approx(0.2, abs=0.001)


def test_pulses_keep_the_watchdog_quiet(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.VEL, 300)
    for _ in range(10):
        emu.advance(0.5)
        raw.send(C.PULSE)
    assert emu["emu-test"].firmware.stats.watchdog_trips == 0
    assert emu["emu-test"].body.v == pytest.approx(0.3)


# --------------------------------------------------------------------------------------------- lifecycle


def test_close_stops_disables_and_silences(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.VEL, 400)
    run(emu, raw, 2.0)
    raw.send(C.CLOSE, 1)
    emu.advance(3.0)
    assert raw.sips() == []
    robot = emu["emu-test"]
    assert not robot.body.enabled and robot.body.v == 0.0
    before = robot.true_pose
    emu.advance(1.0)
    assert robot.true_pose == before
    raw.handshake()  # closed again: a new handshake works
    sips = run(emu, raw, 0.3)
    assert len(sips) == 3 and not sips[-1].motors_enabled


def test_reconnect_to_a_still_open_robot_sees_the_standing_sip_stream(emu, raw):
    open_enabled(emu, raw)
    raw.close()  # the client dies without CLOSE
    emu.advance(0.5)
    again = Raw("emu://emu-test")
    again.send(0)  # SYNC0 reads as PULSE on an open robot
    emu.advance(0.3)
    got = again.packets()
    assert got and all(isinstance(r, MotorSip) and not r.moving for r in got)  # 0x32 stream
    again.send(C.VEL, 300)  # while moving, the stream is 0x33
    assert all(s.moving for s in run(emu, again, 0.5))
    again.send(C.CLOSE, 1)
    emu.advance(0.3)
    again.packets()
    again.handshake()
    assert len(run(emu, again, 0.2)) == 2
    again.close()


def test_unknown_commands_and_bad_packets_are_counted_and_dropped(emu, raw):
    raw.handshake()
    raw.send(C.BATTERYINFO, 1)  # never "exit"
    raw.port.write(encode_packet(200, b""))  # no such command
    raw.port.write(b"\xfa\xfb\x06\x0b\x3b\xc8\x00\xd3\x3c")  # VEL 200 with a bad checksum
    raw.port.write(encode_packet(int(C.VEL), b"\x3b\x01"))  # truncated integer argument
    raw.port.write(encode_packet(int(C.VEL), b"\x77\x01\x00"))  # unknown argument type
    fw = emu["emu-test"].firmware
    assert (fw.stats.unknown, fw.stats.malformed, fw.parser.stats.bad_checksum) == (1, 2, 1)
    emu.advance(1.0)
    assert len(raw.sips()) == 10  # still open and streaming
    assert [c.name for c in emu["emu-test"].commands] == ["SYNC0", "SYNC1", "SYNC2", "OPEN", "BATTERYINFO",
                                                          "command 200"]


def test_command_log_holds_exactly_what_was_sent_with_times(emu, raw):
    open_enabled(emu, raw)
    emu.advance(0.25)
    raw.send(C.VEL, 100)
    raw.send(C.RVEL, -5)
    log = emu["emu-test"].commands
    assert [(c.number, c.arg) for c in log] == [(0, None), (1, None), (2, None), (1, 1), (4, 1), (11, 100), (21, -5)]
    assert log[-1].t_s == pytest.approx(0.35) and log[-1].state == "open"


# --------------------------------------------------------------------------------------------- packets


def test_encoder_and_io_packets(emu, raw):
    open_enabled(emu, raw)
    raw.send(C.ENCODER, 2)
    raw.send(C.VEL, 200)
    emu.advance(2.0)
    got = raw.packets()
    enc = [r for r in got if isinstance(r, EncoderRecord)]
    assert len(enc) == 20 and enc[-1].left > enc[0].left > 0  # one after every SIP, counting up
    raw.send(C.ENCODER, 0)
    raw.send(C.DIGOUT, 0xFF05)
    raw.send(C.IOREQUEST, 1)
    got = run_packets(emu, raw, 0.5)
    io = [r for r in got if isinstance(r, IoRecord)]
    assert len(io) == 1 and io[0].digital_out == b"\x05"
    assert not [r for r in got if isinstance(r, EncoderRecord)]
    raw.send(C.IOREQUEST, 2)
    assert len([r for r in run_packets(emu, raw, 0.5) if isinstance(r, IoRecord)]) == 5


def run_packets(emu, raw, seconds):
    emu.advance(seconds)
    return raw.packets()


def test_sonar_ranges_to_walls():
    walls = rectangle(-2.0, -1.0, 3.0, 1.5)
    with Emulator([RobotSpec("p3dx-sh", name="sonar")], clock=VirtualClock(), walls=walls, sonar=NOISELESS) as emu:
        raw = Raw("emu://sonar")
        raw.handshake()
        readings: dict[int, int] = {}
        for sip in run(emu, raw, 1.0):
            assert sip.sonar_enabled
            readings.update(dict(sip.sonar))
        assert sorted(readings) == list(range(16))  # every disc fired within a second
        p = raw.profile.sonars
        # sonar 3 looks forward (10 deg) from (0.166, 0.027): the wall x = 3's nearest point, 2.834 m straight
        # ahead, is inside its 30 deg cone
        assert readings[3] == pytest.approx((3.0 - p[3].x) * 1000, abs=1.5)
        # sonar 0 looks left (90 deg) from y = 0.136 to the wall y = 1.5
        assert readings[0] == pytest.approx((1.5 - p[0].y) * 1000, abs=1.5)
        raw.send(C.SONAR, 0)
        run(emu, raw, 0.15)
        sips = run(emu, raw, 0.5)
        assert all(s.sonar == () and not s.sonar_enabled for s in sips)
        raw.close()


def test_a_wall_stops_the_robot_with_stall_bits():
    with Emulator([RobotSpec("amigo-sh", name="bump")], clock=VirtualClock(),
                  walls=[(1.0, -5.0, 1.0, 5.0)]) as emu:
        raw = Raw("emu://bump", "amigo-sh")
        open_enabled(emu, raw)
        raw.send(C.VEL, 300)
        sips = run(emu, raw, 5.0)
        x = emu["bump"].true_pose[0]
        assert x == pytest.approx(1.0 - 0.18, abs=0.01)  # radius 180 mm from the wall
        assert sips[-1].stalled and sips[-1].left_vel_raw == 0
        raw.send(C.VEL, -200)  # backing away works
        sips = run(emu, raw, 3.0)
        assert not sips[-1].stalled and emu["bump"].true_pose[0] < x
        raw.close()


# --------------------------------------------------------------------------------------------- world


def test_three_robots_each_on_its_own_url_with_ground_truth_for_the_camera():
    clock = VirtualClock()
    specs = [RobotSpec("amigo-sh", name="leader", pose=(0.0, 0.0, 0.0)),
             RobotSpec("p3dx-sh", name="f1", pose=(-1.0, 1.0, 0.0)),
             RobotSpec("p3dx-sh", name="f2", pose=(-1.0, -1.0, math.pi / 2))]
    with Emulator(specs, clock=clock) as emu:
        assert emu.urls == {"leader": "emu://leader", "f1": "emu://f1", "f2": "emu://f2"}
        clients = {n: Raw(u, emu[n].profile.subtype) for n, u in emu.urls.items()}
        for c in clients.values():
            open_enabled(emu, c)
            c.send(C.VEL, 200)
        camera = CeilingCamera(emu.true_poses, clock=emu.now, latency_s=0.0, noise_std_m=0.0, noise_std_rad=0.0)
        fixes = []
        for _ in range(20):
            emu.step_cycle()
            fixes += camera.poll()
        truth = emu.true_poses()
        assert truth["f2"][1] > -1.0 and truth["f2"][0] == pytest.approx(-1.0)  # f2 drove along +y
        assert truth["leader"][0] > 0.2 and truth["f1"][1] == pytest.approx(1.0)
        last = {f.robot: f for f in fixes}
        assert set(last) == {"leader", "f1", "f2"}
        for name, f in last.items():
            assert (f.x_m, f.y_m) == pytest.approx(truth[name][:2], abs=0.03)
        for c in clients.values():
            assert len(c.sips()) > 0
            c.close()


def test_step_cycle_waits_for_a_named_command_despite_heartbeats():
    with Emulator([RobotSpec("p3dx-sh", name="named")], clock=VirtualClock()) as emu:
        c = Raw("emu://named")
        c.handshake()
        mark = emu.mark()
        c.send(C.PULSE)
        with pytest.raises(TimeoutError, match="VEL"):
            emu.wait_packets("VEL", since=mark, timeout=0.05)
        c.send(C.VEL, 0)
        emu.wait_packets({"named": "VEL"}, since=mark, timeout=0.05)
        cycle = emu.step_cycle(expect="VEL", timeout=0.05)  # the VEL before the mark does not count
        assert not cycle.complete and "VEL" in cycle.missing["named"]
        c.close()


def test_step_cycle_gives_one_sip_per_robot_and_waits_for_replies():
    clock = VirtualClock()
    with Emulator(["p3dx-sh", "p3dx-sh"], clock=clock) as emu:
        clients = [Raw(u) for u in emu.urls.values()]
        for c in clients:
            c.handshake()
        for _ in range(5):
            mark = emu.mark()
            emu.advance(emu.cycle_s)
            for c in clients:
                assert len(c.sips()) == 1
                c.send(C.PULSE)
            emu.wait_packets(1, since=mark, timeout=1.0)
        cycle = emu.step_cycle(expect=1, timeout=0.05)  # nobody replies this time: reported, not raised
        assert not cycle.complete and set(cycle.missing) == set(emu.urls)
        for c in clients:
            c.close()


def test_true_pose_and_odometry_part_with_seeded_slip_and_noise():
    def drive(seed):
        noise = MotionNoise(slip_std=0.02, slip_bias=(0.01, 0.0), encoder_std=0.01, seed=seed)
        with Emulator([RobotSpec("p3dx-sh", name="slip", noise=noise)], clock=VirtualClock()) as emu:
            raw = Raw("emu://slip")
            open_enabled(emu, raw)
            raw.send(C.VEL, 400)
            run(emu, raw, 10.0)
            r = emu["slip"]
            out = (r.true_pose, r.odometry)
            raw.close()
            return out

    (truth, odo), again, other = drive(3), drive(3), drive(4)
    assert (truth, odo) == again  # reproducible
    assert other != again
    assert math.hypot(truth[0] - odo[0], truth[1] - odo[1]) > 0.01  # the odometry drifted from the truth


def test_baud_sensitive_link_garbles_until_the_client_switches_too():
    settings = FirmwareSettings(reset_baud=2)
    with Emulator([RobotSpec("p3dx-sh", name="bauds", settings=settings)], clock=VirtualClock(),
                  baud_sensitive=True) as emu:
        wrong = Raw("emu://bauds")
        wrong.port.baudrate = 19200  # the robot starts at 9600: nothing understandable either way
        wrong.send(0)
        assert wrong.packets() == [] and emu["bauds"].firmware.stats.packets == 0
        wrong.close()
        raw = Raw("emu://bauds")  # 9600
        raw.handshake()
        raw.send(C.HOSTBAUD, 2)  # the robot moves to 38400; this client does not follow
        assert run(emu, raw, 0.5) == []
        raw.port.baudrate = 38400
        assert len(run(emu, raw, 0.5)) == 5
        raw.send(C.CLOSE, 1)  # back to 9600 after CLOSE
        raw.port.baudrate = 9600
        raw.handshake()
        assert len(run(emu, raw, 0.3)) == 3
        raw.close()
