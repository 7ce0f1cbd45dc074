"""Fault injection on emulated links: the spec, its statistics, and reproducibility for a seed."""
from __future__ import annotations

import random

import pytest
import serial

from aria_link.clock import VirtualClock
from aria_link.emulator import Emulator, FaultSpec, FaultSpecError, RobotSpec
from aria_link.emulator.faults import ByteFaults, Schedule, direction_rng
from aria_link.protocol import Command, PacketParser, encode_command

C = Command


def test_spec_examples_parse_and_round_trip():
    spec = FaultSpec.parse("drop=0.01,corrupt=0.02,up.dup=0.001,down.delay=0.05~0.02,stall=2@5,"
                           "down.stall=0.5@3+10,stall=0.3@~20,unplug=1.5@10,seed=7")
    assert (spec.up.drop, spec.down.drop, spec.up.corrupt, spec.up.dup, spec.down.dup) == (0.01, 0.01, 0.02, 0.001, 0)
    assert (spec.down.delay_s, spec.down.jitter_s, spec.up.delay_s) == (0.05, 0.02, 0.0)
    assert spec.up.stalls == (Schedule(2, 5), Schedule(0.3, mean_interval_s=20))
    assert spec.down.stalls == (Schedule(2, 5), Schedule(0.5, 3, period_s=10), Schedule(0.3, mean_interval_s=20))
    assert spec.unplugs == (Schedule(1.5, 10),) and spec.seed == 7
    assert FaultSpec.parse(str(spec)) == spec
    assert not FaultSpec.parse("").active


@pytest.mark.parametrize("bad", ["drop=2", "drop", "nope=1", "sideways.drop=0.1", "stall=2", "stall=2@1+1",
                                 "up.unplug=1@2", "delay=-1", "seed=x", "stall=0@1"])
def test_bad_specs_are_refused_naming_the_item(bad):
    with pytest.raises(FaultSpecError, match=bad.split(",")[0].split("=")[0].split(".")[-1]):
        FaultSpec.parse(bad)


def stream(spec: str, seed: int, data: bytes, chunk: int) -> bytes:
    faults = ByteFaults(FaultSpec.parse(spec).down, direction_rng(seed, "r", "down"), 0.0)
    out = bytearray()
    for i in range(0, len(data), chunk):
        out += faults.push(data[i:i + chunk], 0.0) or b""
    return bytes(out)


def test_byte_faults_are_reproducible_for_a_seed_and_independent_of_chunking():
    data = bytes(random.Random(1).randrange(256) for _ in range(20000))
    spec = "drop=0.02,corrupt=0.02,dup=0.02"
    a = stream(spec, 5, data, 7)
    assert a == stream(spec, 5, data, 7) == stream(spec, 5, data, 1000)
    assert a != stream(spec, 6, data, 7)
    assert a != data


def test_byte_fault_rates():
    data = bytes(100000)
    faults = ByteFaults(FaultSpec.parse("drop=0.05,corrupt=0.03,dup=0.01").up, direction_rng(0, "r", "up"), 0.0)
    out = faults.push(data, 0.0)
    st = faults.stats
    assert st.dropped == pytest.approx(5000, rel=0.1)
    assert st.corrupted == pytest.approx(3000, rel=0.1) == sum(1 for b in out if b)
    assert st.duplicated == pytest.approx(1000, rel=0.15)
    assert len(out) == len(data) - st.dropped + st.duplicated


def open_robot(emu, name):
    port = serial.serial_for_url(f"emu://{name}", timeout=0)
    for k in (0, 1, 2):
        port.write(encode_command(k))
    port.write(encode_command(C.OPEN, 1))
    return port


def sip_times(emu, port, seconds, step=0.05):
    parser, times = PacketParser(), []
    for _ in range(round(seconds / step)):
        emu.advance(step)
        times += [round(emu.now(), 3) for p in parser.feed(port.read(port.in_waiting)) if p.type in (0x32, 0x33)]
    return times


def test_delay_holds_bytes_and_keeps_their_order():
    with Emulator([RobotSpec("p3dx-sh", name="late")], clock=VirtualClock(), faults="down.delay=0.25") as emu:
        port = open_robot(emu, "late")
        assert port.read(100) == b""  # the SYNC0 reply is still on its way
        emu.advance(0.25)
        assert PacketParser().feed(port.read(1000))[0].type == 0  # SYNC replies arrive 0.25 s late, in order
        times = sip_times(emu, port, 1.0)
        assert times[0] == pytest.approx(0.35)  # the SIP of t = 0.1 s
        assert all(b - a == pytest.approx(0.1) for a, b in zip(times, times[1:]))
        port.close()


def test_a_stall_loses_everything_in_its_window():
    with Emulator([RobotSpec("p3dx-sh", name="stall")], clock=VirtualClock(), faults="stall=1@2") as emu:
        port = open_robot(emu, "stall")
        emu.advance(1.0)
        port.read(10000)
        port.write(encode_command(C.PULSE))
        times = sip_times(emu, port, 3.0)  # 1.0 .. 4.0 s
        assert [t for t in times if 2.0 <= t < 3.0] == []  # nothing came through the stall
        assert len([t for t in times if t < 2.0]) == 9 and len([t for t in times if t >= 3.0]) >= 9
        port.close()


def test_a_command_sent_during_a_stall_is_lost():
    with Emulator([RobotSpec("p3dx-sh", name="stall2")], clock=VirtualClock(), faults="up.stall=1@2") as emu:
        port = open_robot(emu, "stall2")
        emu.advance(2.5)
        port.write(encode_command(C.ENABLE, 1))
        emu.advance(1.0)
        port.write(encode_command(C.PULSE))
        names = [c.name for c in emu["stall2"].commands]
        assert names == ["SYNC0", "SYNC1", "SYNC2", "OPEN", "PULSE"]
        assert not emu["stall2"].body.enabled
        port.close()


def test_timed_unplug_makes_the_port_vanish_and_come_back():
    with Emulator([RobotSpec("p3dx-sh", name="plug")], clock=VirtualClock(), faults="unplug=0.5@1") as emu:
        port = open_robot(emu, "plug")
        emu.advance(1.2)
        with pytest.raises(serial.SerialException):
            while True:
                port.read(1000)  # what arrived before the unplug, then the error
        with pytest.raises(serial.SerialException):
            serial.serial_for_url("emu://plug")  # no such device while unplugged
        emu.advance(0.4)
        again = serial.serial_for_url("emu://plug", timeout=0)
        emu.advance(0.3)
        again.write(encode_command(C.PULSE))
        assert PacketParser().feed(again.read(1000))[0].type == 0x32  # the robot stayed open: standing SIPs
        assert emu["plug"].channel.stats.unplugs == 1 == emu["plug"].channel.stats.replugs
        again.close()


def run_noisy_session(seed: int):
    """A client sending a fixed command sequence over a link with faults in both directions."""
    spec = "drop=0.01,corrupt=0.01,dup=0.005,stall=0.3@2+3"
    with Emulator([RobotSpec("p3dx-sh", name="noisy")], clock=VirtualClock(), faults=spec, seed=seed) as emu:
        port = serial.serial_for_url("emu://noisy", timeout=0)
        received = bytearray()
        for i in range(400):
            cmd = (encode_command(k) for k in (0, 1, 2)) if i % 40 == 0 else ()
            for frame in list(cmd) + [encode_command(C.OPEN, 1), encode_command(C.ENABLE, 1),
                                      encode_command(C.VEL, 10 * (i % 30)), encode_command(C.RVEL, -(i % 17))]:
                port.write(frame)
            emu.advance(0.1)
            received += port.read(port.in_waiting)
        log = [c.frame for c in emu["noisy"].commands]
        port.close()
        return bytes(received), log


def test_a_faulty_session_is_reproducible_and_delivers_no_false_command():
    a_bytes, a_log = run_noisy_session(11)
    b_bytes, b_log = run_noisy_session(11)
    c_bytes, _ = run_noisy_session(12)
    assert a_bytes == b_bytes and a_log == b_log
    assert c_bytes != a_bytes
    allowed = {(0, None, None), (1, None, None), (2, None, None), (1, 1, None), (4, 1, None)}
    allowed |= {(11, 10 * i, None) for i in range(30)} | {(21, -i, None) for i in range(17)}
    assert len(a_log) > 1000 and set(a_log) <= allowed
