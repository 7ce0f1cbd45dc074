"""Codec speed: parser throughput on a realistic SIP stream, and decode + odometry cost per SIP.

The stream: motor SIPs with length byte 86 (16 sonar readings, tail through the state of charge, as
AMRISim sends them; 89 bytes on the wire), with 1 % of the bytes garbage inserted between packets. Goals: parse at least 400 times the
byte rate of a 115200-baud link (11520 B/s, 8N1 = 10 bits a byte), and decode + odometry update in at
most 8.7 us per SIP (a tenth of one byte's time on that link).

Run: python benchmarks/bench_codec.py [--seconds 2]
"""
from __future__ import annotations

import argparse
import random
import time

from aria_link.profiles import load_profile
from aria_link.protocol import MotorSip, OdometryTracker, PacketParser, decode

LINK_BYTES_PER_S = 115200 / 10


def make_stream(n_sips: int, garbage_share: float, seed: int = 1) -> tuple[bytes, int]:
    rng = random.Random(seed)
    out = bytearray()
    x = 0
    for i in range(n_sips):
        x = (x + 37) & 0x7FFF
        sip = MotorSip(
            moving=True, x_raw=x, y_raw=(i * 3) & 0x7FFF, th_raw=(i * 7) % 4096, left_vel_raw=300,
            right_vel_raw=320, battery_raw=125, stall_bumpers=0, control_raw=0, flags=1, compass_raw=0,
            sonar=tuple((s, 1000 + rng.randrange(4000)) for s in range(16)),
            gripper_port=0, analog=0, digital_in=0, digital_out=0, battery_x10=125, charge_state=0,
            rotvel_x10=20, fault_flags=0, lat_vel=0, temperature=25, state_of_charge=80,
        )
        frame = sip.encode()
        out += frame
        if rng.random() < garbage_share * len(frame):
            out.append(rng.randrange(256))
    return bytes(out), len(frame)


def bench_parser(stream: bytes, seconds: float) -> tuple[float, float]:
    chunk = 4096
    total_bytes = total_packets = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        parser = PacketParser()
        for i in range(0, len(stream), chunk):
            total_packets += len(parser.feed(stream[i:i + chunk]))
        total_bytes += len(stream)
    elapsed = time.perf_counter() - start
    return total_bytes / elapsed, total_packets / elapsed


def bench_decode(stream: bytes, seconds: float) -> float:
    profile = load_profile("p3dx-sh")
    packets = PacketParser().feed(stream)
    n = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        odo = OdometryTracker(profile)
        update = odo.update
        for pkt in packets:
            sip = decode(pkt, profile)
            update(sip.x_raw, sip.y_raw, sip.th_raw)
        n += len(packets)
    return (time.perf_counter() - start) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="time per measurement (s)")
    ap.add_argument("--sips", type=int, default=20000, help="SIPs in the test stream")
    args = ap.parse_args()
    stream, frame_len = make_stream(args.sips, 0.01)
    bps, pps = bench_parser(stream, args.seconds)
    us = bench_decode(stream, args.seconds)
    print(f"SIP frame: {frame_len} bytes; stream {len(stream)} bytes with 1% garbage")
    print(f"parser: {bps / 1e6:.2f} MB/s = {bps / LINK_BYTES_PER_S:.0f}x a 115200-baud link (goal >= 400x), "
          f"{pps:,.0f} packets/s")
    print(f"decode + odometry: {us:.2f} us per SIP (goal <= 8.7 us)")


if __name__ == "__main__":
    main()
