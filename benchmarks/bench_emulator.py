"""Emulator speed figures (run by hand; never by the tests).

1. **CPU share, real time**: ``aria-emulator`` with three robots (an AmigoBot and two P3-DX) on
   pseudo-terminals, in its own process, each robot opened and driven by a plain pyserial client in
   this process (handshake, OPEN, ENABLE, a VEL/RVEL pair every 0.5 s, reading every SIP). The figure
   is the emulator process's CPU time (user + system, from /proc) over the measurement window as a
   share of one core. Goal: at most 5 %.
2. **Virtual-clock speed-up, in process**: the same three robots on ``emu://`` ports and a
   :class:`~aria_link.clock.VirtualClock`, stepped one SIP cycle at a time; after every cycle each
   client reads its bytes and sends one VEL and one RVEL (the lock-step pattern of the formation
   demo, without control computation). The figure is virtual seconds per wall second. Goal: at least
   200x.

Usage: ``python benchmarks/bench_emulator.py [--seconds 20] [--virtual-seconds 600]``.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import serial

from aria_link.clock import VirtualClock
from aria_link.emulator import Emulator, RobotSpec
from aria_link.protocol import Command, PacketParser, encode_command

C = Command
ROBOTS = [("amigo-sh", "leader"), ("p3dx-sh", "f1"), ("p3dx-sh", "f2")]


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime, stime


def _handshake(port, parser) -> None:
    for step in (0, 1, 2):
        port.write(encode_command(step))
        deadline = time.monotonic() + 5
        while not [p for p in parser.feed(port.read(256)) if p.type == step]:
            if time.monotonic() > deadline:
                raise RuntimeError("no SYNC reply")
    port.write(encode_command(C.OPEN, 1))
    port.write(encode_command(C.ENABLE, 1))


def cpu_share_real_time(seconds: float) -> tuple[float, int]:
    """(CPU share of one core, SIPs received) for three robots in real time on ptys."""
    args = [sys.executable, "-m", "aria_tools.emulate", "--pty"]
    for profile, name in ROBOTS:
        args += ["--robot", f"{profile}:{name}"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
    try:
        paths = [proc.stdout.readline().split()[1] for _ in ROBOTS]
        ports = [serial.Serial(p, 9600, timeout=0) for p in paths]
        parsers = [PacketParser() for _ in ports]
        for port, parser in zip(ports, parsers):
            port.timeout = 0.05
            _handshake(port, parser)
            port.timeout = 0
        time.sleep(0.5)  # let the start-up settle before measuring
        cpu0, t0 = _cpu_seconds(proc.pid), time.monotonic()
        sips = 0
        next_cmd = t0
        k = 0
        while time.monotonic() - t0 < seconds:
            now = time.monotonic()
            if now >= next_cmd:
                for i, port in enumerate(ports):
                    port.write(encode_command(C.VEL, 200 + 10 * ((k + i) % 5)))
                    port.write(encode_command(C.RVEL, (k % 7) - 3))
                next_cmd += 0.5
                k += 1
            for port, parser in zip(ports, parsers):
                sips += sum(1 for p in parser.feed(port.read(4096)) if p.type in (0x32, 0x33))
            time.sleep(0.01)
        cpu1, t1 = _cpu_seconds(proc.pid), time.monotonic()
        for port in ports:
            port.write(encode_command(C.CLOSE, 1))
            port.close()
        return (cpu1 - cpu0) / (t1 - t0), sips
    finally:
        proc.terminate()
        proc.wait(10)


def virtual_speedup(virtual_seconds: float) -> tuple[float, int]:
    """(virtual s per wall s, SIPs received) for three robots in process on the virtual clock."""
    clock = VirtualClock()
    specs = [RobotSpec(profile, name=f"bench-{name}") for profile, name in ROBOTS]
    with Emulator(specs, clock=clock) as emu:
        ports = [serial.serial_for_url(url, timeout=0) for url in emu.urls.values()]
        parsers = [PacketParser() for _ in ports]
        for port, parser in zip(ports, parsers):
            _handshake(port, parser)
        cycles = round(virtual_seconds / emu.cycle_s)
        sips = 0
        t0 = time.perf_counter()
        v0 = clock.now()
        for k in range(cycles):
            emu.advance(emu.cycle_s)
            for i, (port, parser) in enumerate(zip(ports, parsers)):
                sips += sum(1 for p in parser.feed(port.read(port.in_waiting)) if p.type in (0x32, 0x33))
                port.write(encode_command(C.VEL, 200 + 10 * ((k + i) % 5)))
                port.write(encode_command(C.RVEL, (k % 7) - 3))
        wall = time.perf_counter() - t0
        for port in ports:
            port.close()
        return (clock.now() - v0) / wall, sips


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="real-time measurement window (s)")
    ap.add_argument("--virtual-seconds", type=float, default=600.0, help="virtual time to run (s)")
    args = ap.parse_args()
    share, sips = cpu_share_real_time(args.seconds)
    print(f"real time, 3 robots on ptys: emulator CPU {100 * share:.2f} % of one core "
          f"({sips} SIPs in {args.seconds:.0f} s; goal <= 5 %)")
    speed, sips = virtual_speedup(args.virtual_seconds)
    print(f"virtual clock, 3 robots in process: {speed:.0f}x real time "
          f"({sips} SIPs in {args.virtual_seconds:.0f} virtual s; goal >= 200x)")


if __name__ == "__main__":
    main()
