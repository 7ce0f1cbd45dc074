"""The demo's ceiling cameras for real: synthetic images of the emulated world through the workstation's pipeline.

:class:`VisionCameras` covers the floor a scenario uses (the group leader's path from its program, widened by
the formations' reach) with a grid of overlapping synthetic ceiling cameras, each 3 m above the floor with a
90° horizontal field of view, 1280 × 720 unless told otherwise, as a lab would mount them. Every ``1/frame_rate_hz`` s of team time
each camera that may see a robot renders the robots' tops with their markers at their true poses (blurred by
their true velocities during the exposure, sensor noise σ = 3 grey levels), the camera's pipeline detects the
markers and computes the poses, and ``latency_s`` later the fixes go out on the team bus under the camera's
id, as ``rhlf camera run`` sends them. Nothing passes the emulator's exact poses on: a fix is what the
detector made of an image.
Each camera's calibration is exactly the camera that rendered the images, so a fix's covariance is the
corner noise propagated to the pose, without the model uncertainty a lab's calibration adds.

Marker heights by robot type: an AmigoBot's top (profile ``amigo*``) at 0.16 m, a P3-DX's at 0.25 m, marker
centres on the axle (AmigoBot) and 0.05 m behind it (P3-DX).
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from rhlf.estimation.camera_msg import CameraFixMessage
from rhlf.formation.scenario import Scenario
from rhlf.vision.calibration import Calibration, MarkerSet, RobotMarker
from rhlf.vision.camera_model import CameraModel
from rhlf.vision.render import RenderSettings, SyntheticCamera, robot_bodies
from rhlf.vision.sources import Frame
from rhlf.vision.station import CameraPipeline, CameraSetup

from .camera_station import FixPublisher

__all__ = ["VisionCameras", "camera_grid", "team_markers"]

HEIGHT_M = 3.0
HFOV_RAD = math.radians(90.0)
IMAGE = (1280, 720)
#: Marker side, m, and the floor each camera covers at a robot's top (half extents, m) with some overlap.
SIDE_M = 0.15
_SPACING = (4.8, 2.6)
_REACH = (2.6, 1.45)


def team_markers(scenario: Scenario, profiles: Mapping[str, str]) -> MarkerSet:
    """Marker ids 1, 2, ... in the scenario's robot order; heights and offsets by robot type."""
    robots = {}
    for i, name in enumerate(scenario.robots, start=1):
        amigo = profiles.get(name, "").startswith("amigo")
        robots[name] = RobotMarker(name, i, 0.16 if amigo else 0.25, 0.0 if amigo else -0.05)
    return MarkerSet("DICT_4X4_50", SIDE_M, robots)


def _leader_path_bounds(scenario: Scenario, margin_m: float) -> tuple[float, float, float, float]:
    p = scenario.robots[scenario.group_leader]
    x, y, th = p.x, p.y, p.theta
    xs, ys = [q.x for q in scenario.robots.values()], [q.y for q in scenario.robots.values()]
    dt, t = 0.1, 0.0
    while t < scenario.duration:
        v, w = scenario.leader.command(t)
        x += v * dt * math.cos(th + 0.5 * w * dt)
        y += v * dt * math.sin(th + 0.5 * w * dt)
        th += w * dt
        xs.append(x)
        ys.append(y)
        t += dt
    return min(xs) - margin_m, max(xs) + margin_m, min(ys) - margin_m, max(ys) + margin_m


def camera_grid(scenario: Scenario, margin_m: float = 2.5) -> dict[str, tuple[float, float]]:
    """Camera id -> floor position (m) of a grid of cameras covering the scenario's floor."""
    x0, x1, y0, y1 = _leader_path_bounds(scenario, margin_m)
    nx = max(1, math.ceil((x1 - x0) / _SPACING[0]))
    ny = max(1, math.ceil((y1 - y0) / _SPACING[1]))
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return {f"ceiling-{i}-{j}": (cx + (i - (nx - 1) / 2) * _SPACING[0], cy + (j - (ny - 1) / 2) * _SPACING[1])
            for i in range(nx) for j in range(ny)}


@dataclass
class _Camera:
    pipeline: CameraPipeline
    render: SyntheticCamera
    frames: int = 0


class VisionCameras:
    """The grid of synthetic cameras of a scenario (see the module docstring); call :meth:`step` every cycle."""

    def __init__(self, scenario: Scenario, profiles: Mapping[str, str], publisher: FixPublisher,
                 truth: Callable[[], Mapping[str, tuple[float, float, float]]],
                 velocities: Callable[[], Mapping[str, tuple[float, float]]], frame_rate_hz: float = 5.0,
                 latency_s: float = 0.2, seed: int = 1, image_size: tuple[int, int] = IMAGE) -> None:
        self.markers = team_markers(scenario, profiles)
        self.positions = camera_grid(scenario)
        self.publisher = publisher
        self.truth = truth
        self.velocities = velocities
        self.period = 1.0 / frame_rate_hz
        self.latency_s = latency_s
        self.seed = seed
        self.image_size = image_size
        self._cameras: dict[str, _Camera] = {}
        self._next_frame: float | None = None
        self._pending: list[tuple[float, int, str, list[CameraFixMessage]]] = []
        self._order = 0
        self.images = 0
        self.on_image: Callable[[str, float, np.ndarray], object] | None = None
        """Called with (camera id, capture time in team time (s), image) for every frame rendered (a recording's
        :meth:`~rhlf.recording.frames.FrameTap.offer`), after its detection."""

    @property
    def ids(self) -> tuple[str, ...]:
        """Every camera's id (its sender id on the team bus)."""
        return tuple(self.positions)

    def _camera(self, cam_id: str) -> _Camera:
        cam = self._cameras.get(cam_id)
        if cam is None:
            x, y = self.positions[cam_id]
            model = CameraModel.looking_down(self.image_size, HFOV_RAD, (x, y, HEIGHT_M), dist=(-0.05, 0.01, 0.0, 0.0, 0.0))
            cal = Calibration(model.image_size, model.K, model.dist, model.R, model.t, self.markers)
            settings = RenderSettings(noise_std=3.0, exposure_s=0.01, noise_seed=self.seed * 1000 + len(self._cameras))
            # the calibration is the rendering camera itself: no model error to add to the corner noise's
            # covariance (a lab's default, 2 mm and 0.25°, would claim several times the fixes' real error)
            setup = CameraSetup(cam_id, cal, model_std_m=0.0, model_std_rad=0.0)
            cam = self._cameras[cam_id] = _Camera(CameraPipeline(setup),
                                                  SyntheticCamera(model, self.markers.dictionary, SIDE_M, settings))
        return cam

    def _seeing(self, poses: Mapping[str, tuple[float, float, float]]) -> list[str]:
        return [cid for cid, (cx, cy) in self.positions.items()
                if any(abs(x - cx) < _REACH[0] + 0.3 and abs(y - cy) < _REACH[1] + 0.3 for x, y, _ in poses.values())]

    def step(self, now: float) -> None:
        """Take the frames due at team time ``now`` (s) and publish the fixes whose processing is over."""
        if self._next_frame is None or now >= self._next_frame - 1e-9:
            self._take(now)
            nxt = (now if self._next_frame is None else self._next_frame) + self.period
            self._next_frame = nxt if nxt > now + 1e-9 else now + self.period      # a late step skips frames
        while self._pending and self._pending[0][0] <= now + 1e-9:
            _, _, cam_id, fixes = heapq.heappop(self._pending)
            self.publisher.publish(cam_id, fixes)

    def _take(self, now: float) -> None:
        poses = dict(self.truth())
        bodies = robot_bodies(poses, self.markers, dict(self.velocities()))
        for cam_id in self._seeing(poses):
            cam = self._camera(cam_id)
            image = cam.render.render(bodies, frame=cam.frames)
            frame = Frame(image, now, cam.frames)
            fixes = cam.pipeline.process(frame, "file")
            if self.on_image is not None:
                self.on_image(cam_id, cam.pipeline.image_time(frame, "file"), image)
            cam.frames += 1
            self.images += 1
            if fixes:
                self._order += 1
                heapq.heappush(self._pending, (now + self.latency_s, self._order, cam_id, fixes))
