"""Camera workstation benchmark: detection time, accuracy on synthetic images, capture-to-bus latency, demo.

Run: ``python benchmarks/bench_vision.py`` (``--frames N`` for the accuracy run, default 10,000; ``--demo`` also
runs ``rhlf demo`` with the emulated and with the vision camera, ``--seeds N`` the emulated one with N noise
seeds, ``--demo-only`` skips the rest; ``--json`` for machine output).

The rig of the goals: 1280 × 720 frames, a camera 3 m above the floor with a 90° horizontal field of view (a
little lens distortion, tilted 3°), three robots with 150 mm markers (an AmigoBot's top at 0.16 m, two P3-DX at
0.25 m) at random poses across the view, sensor noise σ = 3 grey levels, each robot driving at 0.75 m/s during
a 10 ms exposure.

* the synthetic camera's rendering of a frame (CPU time; what ``rhlf demo --camera vision`` spends per image
  besides the detection);
* detection + pose of all robots in one frame, on one core (OpenCV limited to one thread): median and p99 ms of
  wall time, and of the thread's CPU time (what the work costs when other programs share the cores);
* accuracy against the rendered truth (the pose at the middle of the exposure): RMS position (mm) and heading
  (°), wrong identities (a fix for a robot farther than 0.1 m from it, or an id that is on no robot), and the
  share of visible markers found;
* capture -> fix published on the team bus (in-process bus; detection, pose, message encode, validation and
  delivery to a subscriber): median and p99 ms;
* with ``--demo``: ``rhlf demo`` (A, B, C) with the emulated camera and with ``--camera vision``: each
  follower's settling time (|e| < 0.05) per phase, their largest difference, and the wall times; with
  ``--seeds N`` also the emulated camera with noise seeds 1..N, the range of its own settling times per phase
  (how much a different draw of the camera noise alone moves them) and whether the vision camera's fall inside.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

import cv2
import numpy as np

from rhlf.runtime.bus import InProcessBus, InProcessHub
from rhlf.runtime.camera_station import FixPublisher
from rhlf.vision.calibration import Calibration, MarkerSet, RobotMarker
from rhlf.vision.camera_model import CameraModel
from rhlf.vision.render import RenderSettings, SyntheticCamera, robot_bodies
from rhlf.vision.sources import Frame
from rhlf.vision.station import CameraPipeline, CameraSetup

MARKERS = MarkerSet("DICT_4X4_50", 0.15, {"R1": RobotMarker("R1", 1, 0.16, 0.05),
                                          "R2": RobotMarker("R2", 2, 0.25, 0.0),
                                          "R3": RobotMarker("R3", 3, 0.25, 0.0)})
SPEED = 0.75
WRONG_M = 0.1


def rig() -> tuple[CameraModel, SyntheticCamera, CameraPipeline]:
    model = CameraModel.looking_down((1280, 720), math.radians(90), (0.0, 0.0, 3.0), yaw_rad=0.1,
                                     tilt_rad=math.radians(3), dist=(-0.1, 0.02, 0.0, 0.0, 0.0))
    cam = SyntheticCamera(model, MARKERS.dictionary, MARKERS.side_m, RenderSettings(noise_std=3.0, exposure_s=0.01))
    cal = Calibration(model.image_size, model.K, model.dist, model.R, model.t, MARKERS)
    return model, cam, CameraPipeline(CameraSetup("ceiling-1", cal))


def random_scene(model: CameraModel, rng: np.random.Generator) -> dict[str, tuple[float, float, float]]:
    """Poses of the three robots, each marker (with its white square) fully in the image, robots apart."""
    poses: dict[str, tuple[float, float, float]] = {}
    while len(poses) < len(MARKERS.robots):
        name = list(MARKERS.robots)[len(poses)]
        m = MARKERS.robots[name]
        p = (rng.uniform(-3.2, 3.2), rng.uniform(-1.9, 1.9), rng.uniform(-math.pi, math.pi))
        ring = np.array([[p[0] + 0.2 * math.cos(a), p[1] + 0.2 * math.sin(a), m.height_m] for a in range(8)])
        uv, front = model.project(ring)
        if front.all() and model.in_image(uv, 3).all() and all(
                math.hypot(p[0] - q[0], p[1] - q[1]) > 0.5 for q in poses.values()):
            poses[name] = p
    return poses


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(math.ceil(q / 100.0 * len(s))) - 1)]


def accuracy_and_time(frames: int, seed: int) -> dict:
    model, cam, pipe = rig()
    rng = np.random.default_rng(seed)
    errs, times, cpu, render_cpu = [], [], [], []
    wrong = visible = found = 0
    for k in range(frames):
        poses = random_scene(model, rng)
        bodies = robot_bodies(poses, MARKERS, {n: (SPEED, 0.0) for n in poses})
        r0 = time.thread_time()
        image = cam.render(bodies, frame=k)
        render_cpu.append(time.thread_time() - r0)
        t0, c0 = time.perf_counter(), time.thread_time()
        res = pipe.detect(image)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        visible += len(poses)
        wrong += len(res.unknown_ids) + len(res.duplicate_ids)
        for f in res.fixes:
            x, y, th = poses[f.robot]
            d = math.hypot(f.x_m - x, f.y_m - y)
            if d > WRONG_M:
                wrong += 1
                continue
            found += 1
            errs.append((f.x_m - x, f.y_m - y, math.remainder(f.theta_rad - th, 2 * math.pi)))
    e = np.array(errs)
    ms, cpu_ms = [t * 1000.0 for t in times], [t * 1000.0 for t in cpu]
    return {"frames": frames, "detect_ms_median": statistics.median(ms), "detect_ms_p99": pct(ms, 99),
            "detect_cpu_ms_median": statistics.median(cpu_ms), "detect_cpu_ms_p99": pct(cpu_ms, 99),
            "render_cpu_ms_median": 1000.0 * statistics.median(render_cpu),
            "render_cpu_ms_p99": 1000.0 * pct(render_cpu, 99),
            "rms_mm": 1000.0 * math.sqrt(float(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
            "rms_deg": math.degrees(math.sqrt(float(np.mean(e[:, 2] ** 2)))),
            "max_mm": 1000.0 * float(np.max(np.hypot(e[:, 0], e[:, 1]))),
            "wrong_identities": wrong, "detected_share": found / visible}


def capture_to_bus(frames: int, seed: int) -> dict:
    model, cam, pipe = rig()
    rng = np.random.default_rng(seed)
    hub = InProcessHub()
    arrivals: list[float] = []
    InProcessBus(hub).subscribe("fix", lambda msg: arrivals.append(time.perf_counter()))
    publisher = FixPublisher(lambda name: InProcessBus(hub))
    lat, cpu = [], []
    for k in range(frames):
        image = cam.render(robot_bodies(random_scene(model, rng), MARKERS, {}), frame=k)
        arrivals.clear()
        t_capture, c0 = time.perf_counter(), time.thread_time()
        publisher.publish("ceiling-1", pipe.process(Frame(image, time.monotonic(), k), "monotonic"))
        if arrivals:
            lat.append((arrivals[-1] - t_capture) * 1000.0)
            cpu.append((time.thread_time() - c0) * 1000.0)
    return {"frames": frames, "bus_ms_median": statistics.median(lat), "bus_ms_p99": pct(lat, 99),
            "bus_cpu_ms_median": statistics.median(cpu), "bus_cpu_ms_p99": pct(cpu, 99)}


def demo(camera: str, seed: int = 1) -> dict:
    """``rhlf demo`` (A, B, C) with ``camera`` and its noise drawn from ``seed``: wall time, settling times."""
    import tempfile

    from rhlf.runtime.demo import run_demo
    from rhlf.runtime.emulated import CameraSettings, TeamSettings
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        results = run_demo(out, "paper", plots=False,
                           settings_for=lambda _e: TeamSettings(camera=CameraSettings(kind=camera, seed=seed)))
        wall = time.perf_counter() - t0
    settle = {f"{r.experiment.key} {robot} {ph['name']}": ph["t_e"]
              for r in results for robot, f in r.document["followers"].items() for ph in f["phases"]}
    return {"camera": camera, "seed": seed, "wall_s": wall, "settling_s": settle}


def seed_spread(runs: list[dict]) -> dict[str, tuple[float, float] | None]:
    """Per phase, the earliest and latest settling time over ``runs`` (None where a run never settles)."""
    out: dict[str, tuple[float, float] | None] = {}
    for k in runs[0]["settling_s"]:
        ts = [r["settling_s"][k] for r in runs]
        out[k] = None if any(t is None for t in ts) else (min(ts), max(ts))
    return out


def print_demo(emulated: list[dict], vis: dict) -> None:
    for d in emulated + [vis]:
        print(f"rhlf demo --camera {d['camera']} (seed {d['seed']}): wall {d['wall_s']:.0f} s; |e| < 0.05 after (s): "
              + ", ".join(f"{k} {'never' if v is None else f'{v:.1f}'}" for k, v in d["settling_s"].items()))
    emu = emulated[0]
    diffs = [abs(vis["settling_s"][k] - v) for k, v in emu["settling_s"].items()
             if v is not None and vis["settling_s"].get(k) is not None]
    same = all((v is None) == (vis["settling_s"].get(k) is None) for k, v in emu["settling_s"].items())
    print(f"settling times, vision against emulated camera (seed {emu['seed']}): largest difference "
          f"{max(diffs, default=0.0):.2f} s (goal <= 1 s), the same phases settle: {same}")
    if len(emulated) > 1:
        spread = seed_spread(emulated)
        widths = {k: hi - lo for k, (lo, hi) in ((k, v) for k, v in spread.items() if v is not None)}
        inside = [k for k, v in spread.items() if v is not None and vis["settling_s"].get(k) is not None
                  and v[0] <= vis["settling_s"][k] <= v[1]]
        medians = {k: statistics.median(r["settling_s"][k] for r in emulated) for k, v in spread.items() if v is not None}
        off = [abs(vis["settling_s"][k] - m) for k, m in medians.items() if vis["settling_s"].get(k) is not None]
        print(f"the emulated camera's own settling times over seeds {', '.join(str(r['seed']) for r in emulated)}: "
              + ", ".join(f"{k} {'never in some' if v is None else f'{v[0]:.1f}-{v[1]:.1f}'}" for k, v in spread.items())
              + f"; largest spread {max(widths.values(), default=0.0):.1f} s; the vision camera's inside the range "
              f"in {len(inside)} of {len(spread)} phases, at most {max(off, default=0.0):.1f} s from the median")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=10_000, help="frames of the accuracy run (default 10,000)")
    ap.add_argument("--latency-frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--demo", action="store_true", help="also run rhlf demo with both cameras")
    ap.add_argument("--demo-only", action="store_true", help="run only the demo comparison")
    ap.add_argument("--seeds", type=int, default=1,
                    help="with --demo: run the emulated camera with noise seeds 1..N (default 1) for its own spread")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    out: dict = {}
    if not args.demo_only:
        out = {"accuracy": accuracy_and_time(args.frames, args.seed), "bus": capture_to_bus(args.latency_frames, args.seed)}
    if args.demo or args.demo_only:
        out["demo"] = {"emulated": [demo("emulated", s) for s in range(1, args.seeds + 1)], "vision": demo("vision")}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    if "accuracy" in out:
        a, b = out["accuracy"], out["bus"]
        print(f"detection + pose, 3 robots, 1280x720, one core: median {a['detect_ms_median']:.1f} ms, "
              f"p99 {a['detect_ms_p99']:.1f} ms (goal <= 15 ms); CPU time of the thread: median "
              f"{a['detect_cpu_ms_median']:.1f} ms, p99 {a['detect_cpu_ms_p99']:.1f} ms")
        print(f"synthetic camera: rendering a frame of the 3 robots (CPU time): median {a['render_cpu_ms_median']:.1f} ms, "
              f"p99 {a['render_cpu_ms_p99']:.1f} ms")
        print(f"accuracy over {a['frames']} frames: RMS {a['rms_mm']:.2f} mm (max {a['max_mm']:.1f} mm), "
              f"{a['rms_deg']:.3f} deg (goals <= 5 mm, <= 0.5 deg); wrong identities {a['wrong_identities']} (goal 0); "
              f"detected {100 * a['detected_share']:.2f} % of visible markers (goal >= 99 %)")
        print(f"capture -> fix on the bus: median {b['bus_ms_median']:.1f} ms, p99 {b['bus_ms_p99']:.1f} ms "
              f"(goal p99 <= 20 ms); CPU time: median {b['bus_cpu_ms_median']:.1f} ms, p99 {b['bus_cpu_ms_p99']:.1f} ms")
    if "demo" in out:
        print_demo(out["demo"]["emulated"], out["demo"]["vision"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
