"""The client against the AMRISim simulator's own bytes: a TCP server that answers with the frames recorded from
AMRISim (``tests/data/amrisim_session.json``), in real time, with the simulator's habits: every SIP of type 0x32,
"AMRISim" as the robot's name, no ENCODER packets, the connection closed after CLOSE (in any state)."""
from __future__ import annotations

import json
import math
import socket
import threading
import time
from pathlib import Path

import pytest

from aria_link.client import LinkState, Robot
from aria_link.client.replay import replay_capture
from aria_link.protocol import Command, PacketParser, decode_command

from test_client_helpers import wait_until

pytestmark = pytest.mark.realtime  # real time is the point: a real clock, a real-time server

SESSION = json.loads((Path(__file__).parent / "data" / "amrisim_session.json").read_text())["exchanges"]


def _frames(label: str) -> list[bytes]:
    (exchange,) = [e for e in SESSION if e["label"].startswith(label)]
    return [bytes.fromhex(h) for h in exchange["received"] if not h.startswith("(")]


SYNC_REPLIES = [_frames(f"SYNC{i}")[0] for i in range(3)]
CONFIG = _frames("CONFIG")[1]
IDLE_SIP = _frames("OPEN")[0]
DRIVING_SIPS = _frames("ENABLE") + _frames("ENCODER") + _frames("STOP")  # in the order AMRISim sent them


class RecordedSimulator(threading.Thread):
    """One robot's TCP port, answering with AMRISim's recorded frames: the SYNC replies in turn, after OPEN a SIP
    every 100 ms (idle ones until a non-zero VEL, then the recorded drive, its last SIP repeated), CONFIG on request;
    CLOSE ends the connection. ``restart()`` drops the client as a simulator that restarts does. With ``pairs``
    its SIPs come two at a time, in one write every 200 ms, as a link that stalled and caught up delivers them."""

    def __init__(self, pairs: bool = False) -> None:
        super().__init__(daemon=True, name="recorded-amrisim")
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.url = f"socket://127.0.0.1:{self.listener.getsockname()[1]}"
        self.received: list[list[tuple]] = []  # (number, arg) of every command, per connection
        self.connections = 0
        self._conn: socket.socket | None = None
        self._done = threading.Event()
        self.pairs = pairs

    def run(self) -> None:
        self.listener.settimeout(0.05)
        while not self._done.is_set():
            try:
                conn, _ = self.listener.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            self.connections += 1
            self.received.append([])
            self._conn = conn
            self._serve(conn, self.received[-1])

    def _serve(self, conn: socket.socket, log: list) -> None:
        conn.settimeout(0.01)
        parser = PacketParser()
        step, streaming, driving, next_sip = 0, False, None, time.monotonic()
        try:
            while not self._done.is_set():
                if streaming and time.monotonic() >= next_sip:
                    sip = IDLE_SIP if driving is None else DRIVING_SIPS[min(driving, len(DRIVING_SIPS) - 1)]
                    conn.sendall(sip * 2 if self.pairs else sip)
                    driving = None if driving is None else driving + 1
                    next_sip += 0.2 if self.pairs else 0.1
                try:
                    data = conn.recv(4096)
                except socket.timeout:
                    continue
                if not data:
                    return
                for packet in parser.feed(data):
                    cmd = decode_command(packet)
                    log.append((cmd.number, cmd.arg))
                    if cmd.number == Command.CLOSE and (streaming or cmd.arg is not None):
                        return  # the simulator ends the connection on CLOSE
                    if not streaming and cmd.number == step and cmd.arg is None and step < 3:
                        conn.sendall(SYNC_REPLIES[step])
                        step += 1
                    elif not streaming and step == 3 and cmd.number == Command.OPEN:
                        streaming, next_sip = True, time.monotonic()
                    elif streaming and cmd.number == Command.CONFIG:
                        conn.sendall(CONFIG)
                    elif streaming and cmd.number == Command.VEL and cmd.arg and driving is None:
                        driving = 0
                    elif not streaming:
                        step = 0
        except OSError:
            return
        finally:
            conn.close()
            self._conn = None

    def restart(self) -> None:
        conn = self._conn
        if conn is not None:
            conn.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        self._done.set()
        self.join(5)
        self.listener.close()


def test_the_client_drives_the_recorded_simulator_and_reconnects_after_it_restarts():
    sim = RecordedSimulator()
    sim.start()
    try:
        robot = Robot.connect(sim.url, handle_signals=False, backoff=(0.1, 0.2))
        try:
            assert (robot.identity.name, robot.identity.robot_type, robot.identity.subtype) == \
                ("AMRISim", "Pioneer", "p3dx-sh")
            assert robot.profile.subtype == "p3dx-sh"
            assert robot.config.name == "AMRISim" and robot.config.watchdog_ms == 2000
            assert robot.heartbeat_interval <= 0.5  # a quarter of the watchdog CONFIG reports, or less
            assert robot.limits.w_max == math.radians(150)  # CONFIG's RotVelMax, below the profile's
            robot.enable_motors()
            robot.request_encoders(True)
            robot.set_velocity(0.2, math.radians(10))
            # SIPs of type 0x32 ("stopped") while the robot drives: the velocities come from the SIP's fields
            assert wait_until(lambda: robot.state.v > 0.19, 10)
            state = robot.state
            assert not state.moving and state.motors_enabled
            assert state.w == math.radians(10.0)  # the SIP tail's rotational velocity
            assert state.x > 0 and len([s for s in state.sonar if s is not None]) == 16
            assert state.encoders is None and robot.stats.malformed == 0  # no ENCODER packets, nothing amiss
            assert robot.link_state is LinkState.CONNECTED

            sim.restart()
            assert wait_until(lambda: robot.link_state is LinkState.LOST, 5)
            assert wait_until(lambda: robot.link_state is LinkState.CONNECTED, 10)
            assert robot.stats.reconnects == 1 and sim.connections == 2
            # the new connection begins with zero velocity and no CLOSE, which would end it again
            assert sim.received[1][:3] == [(Command.VEL, 0), (Command.RVEL, 0), (Command.SYNC0, None)]
            robot.wait_for_sip(2.0)
        finally:
            robot.close()
        # closing: zero velocity, motors off, CLOSE; the simulator hangs up and close() does not mind
        tail = sim.received[1][-4:]
        assert tail == [(Command.VEL, 0), (Command.RVEL, 0), (Command.ENABLE, 0), (Command.CLOSE, 1)]
        assert robot.link_state is LinkState.CLOSED
    finally:
        sim.close()


def test_sips_read_together_keep_a_cycle_apart_in_time(tmp_path):
    """Two SIPs that arrive in one read (a link that caught up) are stamped a SIP cycle apart, the newer at the
    read: stamped alike, the older one's pose would stand for the newer and the newer's odometry be dropped.
    The replay of the session's capture stamps them alike."""
    sim = RecordedSimulator(pairs=True)
    sim.start()
    heard: list = []
    cap = tmp_path / "pairs.cap"
    try:
        with Robot.connect(sim.url, handle_signals=False, capture=cap) as robot:
            robot.add_listener(heard.append)
            assert wait_until(lambda: len(heard) >= 12, 10)
            cycle = robot.sip_cycle_s
    finally:
        sim.close()
    assert cycle == 0.1  # AMRISim's CONFIG
    gaps = [b.t - a.t for a, b in zip(heard, heard[1:])]
    assert all(g > 0.05 for g in gaps), gaps  # no two SIPs share a time stamp
    together = [i for i, g in enumerate(gaps) if abs(g - cycle) < 1e-6
                and abs(heard[i + 1].read_monotonic - heard[i].read_monotonic - cycle) < 1e-6]
    assert together  # the pairs were read together, and placed a cycle apart
    replayed = replay_capture(cap).states
    assert all(replayed[s.sip_count - 1] == s for s in heard)


def test_sips_read_together_are_stamped_after_the_one_before():
    """SIPs that came closer than a cycle after the last one (which was read late) are spread between it and
    the read, never stamped before it: an estimator takes samples in time order only."""
    from aria_link.client.state import sip_ages
    from aria_link.protocol import Packet
    sip, io = Packet(0x32, b""), Packet(0xF0, b"")
    assert sip_ages([sip, io, sip], 0.1, 10.0, last_t=9.5) == pytest.approx([0.1, 0.0, 0.0])
    ages = sip_ages([sip, sip, sip], 0.1, 10.0, last_t=9.85)      # a cycle apart would start at 9.8
    stamps = [10.0 - a for a in ages]
    assert stamps == pytest.approx([9.9, 9.95, 10.0]) and stamps[0] > 9.85
    assert sip_ages([sip, sip], 0.1, 10.0, last_t=10.0) == [0.0, 0.0]   # no time to spread them in
    assert sip_ages([sip], 0.1, 10.0, last_t=9.99) == [0.0]
