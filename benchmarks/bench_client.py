"""Client latencies over a real pseudo-terminal (or TCP), against the emulator in real time.

1. SIP to callback: from the emulator's write of a SIP into the pty (stamped just before the write call,
   so an upper bound) to the moment the client's SIP listener runs (reader thread: read, parse, decode,
   state, listener).
2. set_velocity to bytes written: from the call to the moment the port's write returned (the packets
   are in the kernel), and to the moment the emulator read them from the pty.

The emulator runs in a child process by default (as a robot is another machine: no shared interpreter
lock); both processes stamp with ``time.perf_counter`` (CLOCK_MONOTONIC, common to all processes on
Linux). ``--same-process`` runs it in this process instead. The emulated robot's SIP cycle is shortened
to 20 ms to collect samples faster (the latency does not depend on it). Prints p50/p99/max in us.

    python benchmarks/bench_client.py [--seconds 20] [--samples 2000] [--transport pty|tcp] [--same-process]
"""
from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp
import statistics
import time

from aria_link.client import Robot
from aria_link.profiles import load_profile
from aria_link.protocol import PacketParser, decode_sip


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


def _report(name: str, values_s: list[float]) -> str:
    us = [v * 1e6 for v in values_s]
    if not us:
        return f"{name:48s} no samples"
    return (f"{name:48s} n={len(us):5d}  p50 {_pct(us, 0.5):8.1f} us  p99 {_pct(us, 0.99):8.1f} us  "
            f"max {max(us):8.1f} us  mean {statistics.fmean(us):8.1f} us")


def _key(s) -> tuple:
    return (s.x_raw, s.y_raw, s.th_raw, s.left_vel_raw, s.right_vel_raw, s.sonar)


class _Instrumented:
    """An emulator whose endpoint stamps every SIP it writes and every chunk it reads."""

    def __init__(self, transport: str) -> None:
        from aria_link.emulator import Emulator, RobotSpec

        profile = dataclasses.replace(load_profile("p3dx-sh"), firmware_sip_cycle_ms=20)
        self.emu = Emulator([RobotSpec(profile, name="bench")], endpoint=transport, tcp_port=0)
        ep = self.emu.robots[0].endpoint
        self.url = ep.url
        self.written: dict[tuple, float] = {}
        self.arrived: list[float] = []
        parser = PacketParser()
        write, from_client = ep.write, ep._from_client

        def timed_write(data: bytes) -> bool:
            keys = [_key(decode_sip(p.type, p.payload)) for p in parser.feed(data) if p.type in (0x32, 0x33)]
            t = time.perf_counter()
            ok = write(data)
            for k in keys:
                self.written[k] = t
            return ok

        def timed_from_client(data: bytes) -> None:
            self.arrived.append(time.perf_counter())
            from_client(data)

        ep.write = timed_write
        ep._from_client = timed_from_client

    def close(self) -> None:
        self.emu.close()


def _child(conn, transport: str) -> None:
    emu = _Instrumented(transport)
    conn.send(emu.url)
    while True:
        msg = conn.recv()
        if msg == "arrived":
            conn.send(list(emu.arrived))
            emu.arrived.clear()
        elif msg == "written":
            conn.send(dict(emu.written))
        else:
            break
    emu.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="how long to collect SIP latencies (s)")
    ap.add_argument("--samples", type=int, default=2000, help="set_velocity calls to time")
    ap.add_argument("--transport", choices=("pty", "tcp"), default="pty")
    ap.add_argument("--same-process", action="store_true", help="run the emulator in this process")
    args = ap.parse_args(argv)

    if args.same_process:
        local = _Instrumented(args.transport)
        url = local.url
        get_written = lambda: dict(local.written)  # noqa: E731
        get_arrived = lambda: list(local.arrived)  # noqa: E731
        clear_arrived = local.arrived.clear
    else:
        ctx = mp.get_context("fork")
        conn, child_conn = ctx.Pipe()
        proc = ctx.Process(target=_child, args=(child_conn, args.transport), daemon=True)
        proc.start()
        url = conn.recv()

        def get_written():
            conn.send("written")
            return conn.recv()

        def get_arrived():
            conn.send("arrived")
            return conn.recv()

        clear_arrived = get_arrived

    try:
        with Robot.connect(url, handle_signals=False, command_timeout=None) as robot:
            called: dict[tuple, float] = {}

            def listener(state) -> None:
                called[_key(state.sip)] = time.perf_counter()

            robot.enable_motors()
            robot.set_velocity(0.3, 0.3)  # moving, so that every SIP differs
            robot.add_listener(listener)
            end = time.monotonic() + args.seconds
            while time.monotonic() < end:
                robot.set_velocity(0.3, 0.3)
                robot.wait_for_sip(1.0)
            robot.remove_listener(listener)
            written = get_written()
            sip_lat = [called[k] - written[k] for k in called if k in written]

            port = robot._link.port
            port_write = port.write
            done: list[float] = []

            def timed_port_write(data):
                n = port_write(data)
                done.append(time.perf_counter())
                return n

            port.write = timed_port_write
            call_to_write: list[float] = []
            starts: list[float] = []
            clear_arrived()
            for i in range(args.samples):
                robot.wait_for_sip(1.0)  # between SIPs, as a control loop would
                done.clear()
                t0 = time.perf_counter()
                robot.set_velocity(0.3, 0.3 if i % 2 else 0.2)
                call_to_write.append(done[0] - t0)
                starts.append(t0)
            port.write = port_write
            time.sleep(0.2)
            arrived = sorted(get_arrived())
        # each call's bytes: the first chunk the emulator read after the call started
        call_to_robot = []
        j = 0
        for t0 in starts:
            while j < len(arrived) and arrived[j] < t0:
                j += 1
            if j < len(arrived):
                call_to_robot.append(arrived[j] - t0)
    finally:
        if args.same_process:
            local.close()
        else:
            conn.send("stop")
            proc.join(5)

    where = "same process" if args.same_process else "emulator in a child process"
    print(f"transport {args.transport}, {where}")
    print(_report("SIP written to the port -> listener called", sip_lat))
    print(_report("set_velocity call -> port write returned", call_to_write))
    print(_report("set_velocity call -> emulator read the bytes", call_to_robot))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
