"""The emulator's public API for lock-step harnesses, on the virtual clock.

What a harness that runs clients over the real protocol in virtual time needs (the formation runtime is one):
the next SIP instant, unplugging by name, byte counters both ways, the true velocity, a bounded
:meth:`Emulator.step_cycle` that reports instead of raising, and advancing time while clients connect.
Bare pyserial clients (the codec, no aria_link client) except where the client's handshake is the point.
"""
from __future__ import annotations

import math
import threading

import pytest
import serial

from aria_link.clock import VirtualClock
from aria_link.emulator import CycleResult, Emulator, RobotSpec
from aria_link.profiles import load_profile
from aria_link.protocol import Command, MotorSip, PacketParser, decode, encode_command

C = Command
PULSE = encode_command(C.PULSE)
BAD_CHECKSUM = b"\xfa\xfb\x03\x00\x00\x01"     # a PULSE whose checksum was hit: 6 bytes, no valid packet


class Raw:
    """A bare client: a pyserial port and the codec's parser; counts the bytes it read and wrote."""

    def __init__(self, url: str, timeout: float = 0) -> None:
        self.port = serial.serial_for_url(url, timeout=timeout)
        self.parser = PacketParser()
        self.profile = load_profile("p3dx-sh")
        self.read_bytes = self.written = 0

    def send(self, cmd, arg=None) -> None:
        self.write(encode_command(cmd, arg))

    def write(self, frame: bytes) -> None:
        self.port.write(frame)
        self.written += len(frame)

    def packets(self, size: int | None = None):
        data = self.port.read(self.port.in_waiting if size is None else size)
        self.read_bytes += len(data)
        return [decode(p, self.profile) for p in self.parser.feed(data)]

    def sips(self) -> list[MotorSip]:
        return [r for r in self.packets() if isinstance(r, MotorSip)]

    def handshake(self, tries: int = 20) -> None:
        """SYNC0/1/2 (each repeated until answered: an up-link fault may destroy one), then OPEN."""
        for step in (0, 1, 2):
            for _ in range(tries):
                self.send(step)
                if step in [getattr(r, "step", None) for r in self.packets()]:
                    break
            else:
                raise AssertionError(f"SYNC{step} never answered")
        self.send(C.OPEN, 1)

    def close(self) -> None:
        self.port.close()


class Responder(threading.Thread):
    """Answers every SIP it reads with ``reply`` (the client's half of a lock-step cycle)."""

    def __init__(self, raw: Raw, reply: bytes) -> None:
        super().__init__(daemon=True)
        self.raw, self.reply = raw, reply
        self.raw.port.timeout = 0.01
        self.stop = threading.Event()
        self.answered = 0

    def run(self) -> None:
        while not self.stop.is_set():
            for p in self.raw.packets(256):
                if isinstance(p, MotorSip):
                    self.raw.write(self.reply)
                    self.answered += 1

    def __enter__(self) -> "Responder":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.join(5.0)


def test_next_sip_time_and_advancing_exactly_onto_it():
    with Emulator([RobotSpec("p3dx-sh", name="a"), RobotSpec("p3dx-sh", name="b")], clock=VirtualClock()) as emu:
        assert emu["a"].next_sip_s == math.inf and emu.next_sip_time() == math.inf   # closed: no stream
        assert emu.advance_to_next_sip() == pytest.approx(emu.cycle_s)  # nobody streams: one cycle
        emu.advance(0.03)                                                # off the SIP grid: t = 0.13 s
        raw = Raw("emu://a")
        raw.handshake()
        due = emu["a"].next_sip_s
        assert due == pytest.approx(0.2) and emu.next_sip_time() == due and emu.next_sip_time(["b"]) == math.inf
        assert emu.advance_to_next_sip() == due                          # lands exactly on the SIP instant
        assert len(raw.sips()) == 1
        assert emu["a"].next_sip_s == pytest.approx(due + emu.cycle_s)
        t = emu.advance_to_next_sip(until=due + 0.04)                    # capped: no SIP on the way
        assert t == pytest.approx(due + 0.04) and raw.sips() == []
        assert emu.advance_to_next_sip() == pytest.approx(due + emu.cycle_s) and len(raw.sips()) == 1
        raw.close()


def test_robots_out_of_phase_send_their_sips_at_their_own_instants():
    """Real robots are switched on at different times: a robot's SIP phase puts its SIPs elsewhere in the cycle."""
    from aria_link.emulator.firmware import FirmwareSettings
    specs = [RobotSpec("p3dx-sh", name="a"), RobotSpec("p3dx-sh", name="b", settings=FirmwareSettings(sip_phase_s=0.04))]
    with Emulator(specs, clock=VirtualClock()) as emu:
        emu.advance(0.13)
        a, b = Raw("emu://a"), Raw("emu://b")
        a.handshake()
        b.handshake()
        assert emu["a"].next_sip_s == pytest.approx(0.2) and emu["b"].next_sip_s == pytest.approx(0.14)
        assert emu.advance_to_next_sip() == pytest.approx(0.14) and len(b.sips()) == 1 and a.sips() == []
        assert emu.advance_to_next_sip() == pytest.approx(0.2) and len(a.sips()) == 1 and b.sips() == []
        assert emu.advance_to_next_sip() == pytest.approx(0.24) and len(b.sips()) == 1
        a.close()
        b.close()
    with pytest.raises(ValueError, match=r"sip_phase_s must be in \[0, 0.1\) s"):
        Emulator([RobotSpec("p3dx-sh", settings=FirmwareSettings(sip_phase_s=0.1))], clock=VirtualClock())


def test_byte_counters_both_ways():
    with Emulator([RobotSpec("p3dx-sh", name="a")], clock=VirtualClock()) as emu:
        robot = emu["a"]
        assert robot.bytes_from_client == 0 and robot.bytes_to_client == 0
        raw = Raw("emu://a")
        raw.handshake()
        for _ in range(5):
            emu.advance_to_next_sip()
            raw.packets()
        raw.write(BAD_CHECKSUM)                    # bytes count even when they make no valid packet
        assert robot.bytes_from_client == raw.written
        assert robot.bytes_to_client == raw.read_bytes > 5 * 20   # the client has read everything sent
        mark = emu.byte_mark()
        raw.write(PULSE)
        assert emu.wait_bytes(len(PULSE), since=mark, timeout=1.0) == {}
        assert emu.wait_bytes({"a": len(PULSE) + 4}, since=mark, timeout=0.05) == {"a": 4}   # short: reported
        raw.close()


def test_unplug_and_replug_by_name():
    with Emulator([RobotSpec("p3dx-sh", name="a"), RobotSpec("p3dx-sh", name="b")], clock=VirtualClock()) as emu:
        clients = {n: Raw(f"emu://{n}") for n in ("a", "b")}
        for c in clients.values():
            c.handshake()
        emu.unplug("b")
        assert not emu["b"].plugged and emu["a"].plugged
        with pytest.raises(serial.SerialException):
            clients["b"].send(C.PULSE)
        with pytest.raises(serial.SerialException):
            serial.serial_for_url("emu://b")
        sent = emu["b"].bytes_to_client
        with Responder(clients["a"], PULSE):
            for _ in range(3):
                cycle = emu.step_cycle(expect=1, timeout=5.0)
                # nothing can come from an unplugged robot's client: not waited for, and no 5 s timeout
                assert cycle.complete and cycle.skipped == ("b",) and cycle.packets["a"] == 1
                assert cycle.sips == {"a": 1, "b": 1}       # b's firmware streams on, into a pulled cable
        assert emu["b"].bytes_to_client == sent
        emu.unplug("b")                                     # already unplugged: nothing happens
        emu.replug("b")
        assert emu["b"].plugged
        again = Raw("emu://b")
        emu.advance_to_next_sip()
        assert len(again.sips()) == 1                        # the still-open robot's standing SIP stream
        assert emu["b"].bytes_to_client == sent + again.read_bytes
        for c in (*clients.values(), again):
            c.close()


def test_step_cycle_never_raises_and_reports_what_arrived():
    with Emulator([RobotSpec("p3dx-sh", name="a")], clock=VirtualClock()) as emu:
        raw = Raw("emu://a")
        raw.handshake()
        t0 = emu.now()
        nobody = emu.step_cycle(expect=1, expect_bytes=1, timeout=0.05)      # the client does not answer
        assert isinstance(nobody, CycleResult) and not nobody.complete
        assert nobody.t == pytest.approx(t0 + emu.cycle_s) and nobody.sips == {"a": 1}
        assert "1 packets (got 0)" in nobody.missing["a"] and "1 bytes (got 0)" in nobody.missing["a"]
        raw.packets()
        with Responder(raw, BAD_CHECKSUM):                 # every reply destroyed on its way
            by_bytes = emu.step_cycle(expect_bytes=len(BAD_CHECKSUM), timeout=5.0)
            by_packets = emu.step_cycle(expect=1, timeout=0.05)
        assert by_bytes.complete and by_bytes.bytes == {"a": 6} and by_bytes.rejected == {"a": 1}
        assert by_bytes.packets == {"a": 0}
        assert not by_packets.complete and by_packets.packets == {"a": 0}
        assert emu.step_cycle().complete                  # nothing expected: nothing to wait for
        raw.close()


def test_step_cycle_in_bytes_keeps_lock_step_through_corrupted_replies():
    spec = RobotSpec("p3dx-sh", name="a", faults="up.corrupt=0.05")
    with Emulator([spec], clock=VirtualClock(), seed=2) as emu:
        raw = Raw("emu://a")
        raw.handshake()
        emu.advance_to_next_sip()
        while not raw.sips():                  # the OPEN itself may have been hit
            raw.send(C.OPEN, 1)
            emu.advance_to_next_sip()
        with Responder(raw, PULSE) as responder:
            cycles = [emu.step_cycle(expect_bytes=len(PULSE), timeout=5.0) for _ in range(100)]
        assert all(c.complete and c.bytes == {"a": len(PULSE)} for c in cycles)
        assert responder.answered == 100
        destroyed = sum(c.packets["a"] == 0 for c in cycles)
        assert destroyed > 0, "waiting for packets would have timed out on these cycles"
        assert sum(c.rejected["a"] for c in cycles) > 0
        raw.close()


def test_true_velocity():
    with Emulator([RobotSpec("p3dx-sh", name="a")], clock=VirtualClock()) as emu:
        raw = Raw("emu://a")
        raw.handshake()
        raw.send(C.ENABLE, 1)
        assert emu["a"].true_velocity == (0.0, 0.0)
        raw.send(C.VEL, 300)
        raw.send(C.RVEL, 20)
        emu.advance(1.5)
        v, w = emu["a"].true_velocity
        assert v == pytest.approx(0.3) and w == pytest.approx(math.radians(20))
        assert emu.true_velocities() == {"a": (v, w)}
        raw.close()


def test_advance_until_a_condition_or_a_wall_clock_timeout():
    with Emulator([RobotSpec("p3dx-sh", name="a")], clock=VirtualClock()) as emu:
        assert emu.advance_until(lambda: emu.now() >= 0.5 - 1e-9, step_s=0.1)
        assert emu.now() == pytest.approx(0.5)
        assert not emu.advance_until(lambda: False, step_s=0.1, timeout_s=0.05)   # gives up, never hangs
        assert emu.now() > 0.5
        with pytest.raises(ValueError):
            emu.advance_until(lambda: False, step_s=0.0)


def test_call_advancing_runs_clients_that_wait_on_virtual_time():
    from aria_link.client import Robot

    clock = VirtualClock()
    with Emulator([RobotSpec("p3dx-sh", name="lockstep-a"), RobotSpec("amigo-sh", name="lockstep-b")],
                  clock=clock) as emu:
        never = threading.Event()

        def fail():
            raise OSError("no such port")

        calls = {n: (lambda u=u: Robot.connect(u, clock=clock, handle_signals=False)) for n, u in emu.urls.items()}
        done = emu.call_advancing({**calls, "sleeper": lambda: clock.sleep(1.0) or "slept", "broken": fail})
        assert done.ok is False and done.unfinished == [] and list(done.errors) == ["broken"]
        assert isinstance(done.errors["broken"], OSError)
        assert list(done.results) == ["lockstep-a", "lockstep-b", "sleeper"]     # in the calls' order
        assert done.results["sleeper"] == "slept" and clock.now() >= 1.0
        for name in emu.urls:
            assert done.results[name].identity.subtype == emu[name].profile.subtype
            assert emu[name].firmware.state == "open"
        stuck = emu.call_advancing({"stuck": lambda: never.wait(10.0)}, timeout_s=0.1)
        assert stuck.unfinished == ["stuck"] and not stuck.ok
        never.set()
        for r in done.results.values():
            if isinstance(r, Robot):
                r.close()
