"""The synthetic ceiling camera: what a real camera over the floor would see of robots at known poses.

:class:`SyntheticCamera` renders 8-bit grey images through a :class:`~rhlf.vision.camera_model.CameraModel`
(pinhole, lens distortion, any height and tilt) of

* a textured floor (tile joints, stains, fine grain; fixed by a seed) at z = 0;
* each :class:`Body`: a robot's top, a disc at its marker's height with the marker printed on a white square
  turned to the robot's heading, and the robot's side below it; or a marker lying on the floor;
* optional :class:`Occluder` discs (a hand, a cable, a person) at any height, drawn over what is below;

under a lighting gradient (brighter in one corner, darker at the edges), with Gaussian sensor noise (σ grey
levels) and the motion blur of each body's speed during the exposure (the body rendered at
``blur_steps`` poses across the exposure and averaged). Edges are anti-aliased by rendering each body's
region at ``supersample``² samples per pixel, so the truth is exact to well under a pixel: the pose at the
middle of the exposure is the pose the image shows.

Boards (checkerboard, ChArUco) for intrinsic calibration are rendered on any plane with :meth:`render_board`.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from .calibration import MarkerSet
from .camera_model import CameraModel
from .detect import aruco_dictionary

__all__ = ["Body", "Occluder", "RenderSettings", "SyntheticCamera", "robot_bodies"]

#: Top radius (m) used for robots: a P3-DX's top is about 0.45 × 0.38 m, an AmigoBot's 0.33 × 0.28 m.
DEFAULT_TOP_RADIUS_M = 0.18
_PAPER_SCALE = 1.5          # the white square around a marker, in marker sides
_BLACK, _WHITE, _TOP, _SIDE = 25.0, 235.0, 60.0, 85.0
_PAPER_TEXELS = round(4 * _PAPER_SCALE)   # the paper's side in quarter bits of the marker, per bit
_FAR_M = 1e6            # where a sample's ray misses a plane: far from every body


@dataclass(frozen=True)
class Body:
    """A thing seen from above: a robot (``radius_m`` > 0) or a marker on the floor (``radius_m`` = 0).

    Pose (m, rad) at the middle of the exposure, of the axle midpoint; the marker's centre is ``offset_m``
    ahead of it at height ``height_m``; ``v_mps``/``w_radps`` blur it during the exposure. ``marker_id`` None:
    no marker (a robot without one, or with its marker covered by something flat).
    """

    x_m: float
    y_m: float
    theta_rad: float
    marker_id: int | None
    height_m: float
    offset_m: float = 0.0
    radius_m: float = DEFAULT_TOP_RADIUS_M
    v_mps: float = 0.0
    w_radps: float = 0.0


@dataclass(frozen=True)
class Occluder:
    """A dark disc at height ``z_m`` over (x, y) (m), e.g. a hand over a marker."""

    x_m: float
    y_m: float
    z_m: float
    radius_m: float
    grey: float = 45.0


@dataclass(frozen=True)
class RenderSettings:
    """Image effects: noise σ (grey levels), exposure (s), blur steps, samples per pixel per axis, lighting
    (fraction of brightness lost towards the darkest corner), and the seeds of the floor and the noise."""

    noise_std: float = 3.0
    exposure_s: float = 0.01
    blur_steps: int = 5
    supersample: int = 3
    lighting: float = 0.35
    floor_seed: int = 7
    noise_seed: int = 1


@dataclass
class _Region:
    x0: int
    y0: int
    x1: int
    y1: int


def robot_bodies(poses: dict[str, tuple[float, float, float]], markers: MarkerSet,
                 velocities: dict[str, tuple[float, float]] | None = None,
                 radius_m: float = DEFAULT_TOP_RADIUS_M) -> list[Body]:
    """The bodies of robots at ``poses`` ({name: (x m, y m, θ rad)}) with their markers from ``markers`` (a robot
    without a marker entry is drawn without one) and optional ``velocities`` ({name: (v m/s, w rad/s)})."""
    out = []
    for name, (x, y, th) in poses.items():
        m = markers.robots.get(name)
        v, w = (velocities or {}).get(name, (0.0, 0.0))
        out.append(Body(x, y, th, None if m is None else m.id, m.height_m if m else 0.3, m.offset_m if m else 0.0,
                        radius_m, v, w))
    return out


@functools.lru_cache(maxsize=4)
def _undistorted_grid(image_size: tuple[int, int], K: tuple[float, ...], dist: tuple[float, ...]) -> np.ndarray:
    """Undistorted normalised coordinates (h, w, 2) of every pixel of a camera with these intrinsics (cached:
    cameras of one make differ only in their pose, and Newton's method over a whole frame takes a while).
    Read only."""
    model = CameraModel(image_size, np.reshape(K, (3, 3)), np.asarray(dist), np.eye(3), np.zeros(3))
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    xy = model.undistort(model.from_pixels(np.stack([u, v], axis=-1)))
    xy.setflags(write=False)
    return xy


class SyntheticCamera:
    """Renders images of :class:`Body` lists through ``model`` (see the module docstring)."""

    def __init__(self, model: CameraModel, dictionary: str, side_m: float,
                 settings: RenderSettings = RenderSettings()) -> None:
        self.model = model
        self.side_m = side_m
        self.settings = settings
        self._dictionary = aruco_dictionary(dictionary)
        self._bits = int(self._dictionary.markerSize) + 2
        self._papers: dict[int, np.ndarray] = {}
        self.frames = 0
        w, h = model.image_size
        xy = _undistorted_grid(model.image_size, tuple(model.K.ravel()), tuple(model.dist))
        self._xn = xy[..., 0].astype(np.float32)
        self._yn = xy[..., 1].astype(np.float32)
        self._gain = self._lighting(w, h).astype(np.float32)
        floor = np.stack(self._on_plane(xy[..., 0], xy[..., 1], 0.0), axis=-1)
        self.background = (self._floor_texture(floor) * self._gain).astype(np.float32)

    # ------------------------------------------------------------------ static parts
    def _lighting(self, w: int, h: int) -> np.ndarray:
        yy, xx = np.mgrid[0:h, 0:w]
        gx, gy = xx / max(w - 1, 1), yy / max(h - 1, 1)
        vignette = ((gx - 0.5) ** 2 + (gy - 0.5) ** 2) * 2.0
        return 1.0 - self.settings.lighting * (0.6 * (gx + gy) / 2.0 + 0.4 * vignette)

    def _floor_texture(self, floor: np.ndarray) -> np.ndarray:
        rng = np.random.default_rng(self.settings.floor_seed)
        x, y = floor[..., 0], floor[..., 1]
        x = np.nan_to_num(x, nan=1e3)
        y = np.nan_to_num(y, nan=1e3)
        grey = np.full(x.shape, 150.0)
        for _ in range(4):                      # large soft stains
            k = rng.uniform(0.3, 2.0, 2)
            ph = rng.uniform(0, 2 * math.pi, 2)
            grey += rng.uniform(4, 10) * np.sin(k[0] * x + ph[0]) * np.sin(k[1] * y + ph[1])
        tile = 0.6                              # 60 cm tiles with 8 mm joints
        jx = np.abs(((x / tile) % 1.0) - 0.5) > 0.5 - 0.004 / tile
        jy = np.abs(((y / tile) % 1.0) - 0.5) > 0.5 - 0.004 / tile
        grey[jx | jy] -= 35.0
        cell = np.floor(x / 0.004).astype(np.int64) * 73856093 ^ np.floor(y / 0.004).astype(np.int64) * 19349663
        grain = ((cell ^ (cell >> 13)) * 1274126177 & 0xFF) / 255.0 - 0.5
        return grey + 12.0 * grain

    def _paper(self, marker_id: int) -> np.ndarray:
        """The marker on its white square as a texture of quarter bits (:data:`_PAPER_TEXELS` bits a side, the
        code's ``4·bits`` texels in the middle: every bit edge on a texel edge, so a nearest look-up is exact)."""
        paper = self._papers.get(marker_id)
        if paper is None:
            k = self._bits
            img = cv2.aruco.generateImageMarker(self._dictionary, marker_id, k, borderBits=1)
            code = np.where(img > 127, _WHITE, _BLACK).astype(np.float32)
            side = _PAPER_TEXELS * k
            m = (side - 4 * k) // 2
            paper = np.full((side, side), _WHITE, np.float32)
            paper[m:m + 4 * k, m:m + 4 * k] = np.repeat(np.repeat(code, 4, 0), 4, 1)
            self._papers[marker_id] = paper
        return paper

    # ------------------------------------------------------------------ rendering
    def render(self, bodies: Sequence[Body], occluders: Sequence[Occluder] = (), frame: int | None = None) -> np.ndarray:
        """One 8-bit grey image of ``bodies`` and ``occluders``; ``frame`` seeds its noise (default: a counter)."""
        img = self.background.copy()
        order = sorted(bodies, key=lambda b: b.height_m)
        for body in order:
            self._draw(img, body)
        for occ in occluders:
            self._draw_occluder(img, occ)
        return self._finish(img, self.frames if frame is None else frame)

    def _finish(self, img: np.ndarray, frame: int) -> np.ndarray:
        self.frames += 1
        s = self.settings
        if s.noise_std > 0:
            noise = np.empty_like(img)
            cv2.setRNGSeed((s.noise_seed * 1_000_003 + frame) % (2 ** 31))
            cv2.randn(noise, 0.0, float(s.noise_std))
            img += noise
        return cv2.convertScaleAbs(img)          # rounds and saturates to 0..255

    def _region(self, points_m: np.ndarray, margin_px: int = 3) -> _Region | None:
        uv, front = self.model.project(points_m)
        if not np.all(front):
            return None
        w, h = self.model.image_size
        x0 = max(int(math.floor(uv[:, 0].min())) - margin_px, 0)
        y0 = max(int(math.floor(uv[:, 1].min())) - margin_px, 0)
        x1 = min(int(math.ceil(uv[:, 0].max())) + margin_px + 1, w)
        y1 = min(int(math.ceil(uv[:, 1].max())) + margin_px + 1, h)
        return _Region(x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None

    def _samples(self, r: _Region) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame normalised coordinates at ``supersample``² points per pixel of a region."""
        n = self.settings.supersample
        xs = (r.x0 + (np.arange((r.x1 - r.x0) * n) + 0.5) / n - 0.5).astype(np.float32)
        ys = (r.y0 + (np.arange((r.y1 - r.y0) * n) + 0.5) / n - 0.5).astype(np.float32)
        mx, my = np.meshgrid(xs, ys)
        xn = cv2.remap(self._xn, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        yn = cv2.remap(self._yn, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return xn, yn

    def _directions(self, xn: np.ndarray, yn: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Floor-frame directions (not normalised; the dtype of ``xn``) of the rays through normalised camera
        coordinates."""
        R = self.model.R.tolist()
        return (R[0][0] * xn + R[1][0] * yn + R[2][0], R[0][1] * xn + R[1][1] * yn + R[2][1],
                R[0][2] * xn + R[1][2] * yn + R[2][2])

    def _hit(self, rays: tuple[np.ndarray, np.ndarray, np.ndarray], z_m: float, miss: float = np.nan,
             origin: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """Floor (x, y) relative to ``origin`` (m) where ``rays`` meet the plane at height ``z_m``; ``miss``
        where they do not."""
        cx, cy, cz = self.model.centre_m.tolist()
        dx, dy, dz = rays
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z_m - cz) / dz
        ok = s > 0
        return np.where(ok, (cx - origin[0]) + s * dx, miss), np.where(ok, (cy - origin[1]) + s * dy, miss)

    def _on_plane(self, xn: np.ndarray, yn: np.ndarray, z_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Floor (x, y) where the sample rays meet the plane at height ``z_m`` (NaN where they do not)."""
        return self._hit(self._directions(xn, yn), z_m)

    def _downsample(self, samples: np.ndarray, r: _Region) -> np.ndarray:
        # the mean of each pixel's n × n samples (an area resize by a whole factor is exactly that)
        return cv2.resize(samples.astype(np.float32, copy=False), (r.x1 - r.x0, r.y1 - r.y0),
                          interpolation=cv2.INTER_AREA)

    def _poses_during_exposure(self, b: Body) -> list[tuple[float, float, float]]:
        s = self.settings
        steps = max(1, s.blur_steps) if (b.v_mps or b.w_radps) and s.exposure_s > 0 else 1
        out = []
        for k in range(steps):
            tau = (k + 0.5) / steps * s.exposure_s - 0.5 * s.exposure_s if steps > 1 else 0.0
            th = b.theta_rad + b.w_radps * tau
            mid = b.theta_rad + 0.5 * b.w_radps * tau
            out.append((b.x_m + b.v_mps * tau * math.cos(mid), b.y_m + b.v_mps * tau * math.sin(mid), th))
        return out

    def _draw(self, img: np.ndarray, b: Body) -> None:
        poses = self._poses_during_exposure(b)
        reach = max(b.radius_m, abs(b.offset_m) + _PAPER_SCALE * self.side_m * 0.75)
        corners = np.array([[x + dx, y + dy, z] for x, y, _ in poses for dx in (-reach, reach) for dy in (-reach, reach)
                            for z in (0.0, b.height_m)])
        r = self._region(corners)
        if r is None:
            return
        rays = self._directions(*self._samples(r))
        n = self.settings.supersample
        under = np.repeat(np.repeat(img[r.y0:r.y1, r.x0:r.x1] / self._gain[r.y0:r.y1, r.x0:r.x1], n, 0), n, 1)
        top = self._local(rays, b.height_m, b)
        floor = self._local(rays, 0.0, b) if b.radius_m > 0 else None
        acc = np.zeros_like(under)
        for x, y, th in poses:
            acc += self._body_samples(b, x - b.x_m, y - b.y_m, th, top, floor, under)
        region = self._downsample(acc / len(poses), r) * self._gain[r.y0:r.y1, r.x0:r.x1]
        img[r.y0:r.y1, r.x0:r.x1] = region

    def _local(self, rays: tuple[np.ndarray, np.ndarray, np.ndarray], z_m: float,
               b: Body) -> tuple[np.ndarray, np.ndarray]:
        """Where ``rays`` (float32) meet the plane at height ``z_m``, relative to ``b``'s pose (m, float32: the
        region is small, so single precision is exact to well under a micrometre)."""
        return self._hit(rays, z_m, _FAR_M, (b.x_m, b.y_m))

    def _body_samples(self, b: Body, dx: float, dy: float, th: float, top: tuple[np.ndarray, np.ndarray],
                      floor: tuple[np.ndarray, np.ndarray] | None, under: np.ndarray) -> np.ndarray:
        """The samples of ``b`` at pose (x, y, θ) (m, rad; x, y relative to its pose, as ``top`` and ``floor``
        are) over ``under``: its side on the floor, its top, the marker's paper and code (looked up in
        :meth:`_paper` by the samples' place on the marker)."""
        out = under.copy()
        tx, ty = top
        if floor is not None:
            r2 = b.radius_m ** 2
            out[(floor[0] - dx) ** 2 + (floor[1] - dy) ** 2 <= r2] = _SIDE
            out[(tx - dx) ** 2 + (ty - dy) ** 2 <= r2] = _TOP
        if b.marker_id is None:
            return out
        cu, su = math.cos(th), math.sin(th)
        mx, my = dx + b.offset_m * cu, dy + b.offset_m * su        # the marker's centre
        k = 4 * self._bits / self.side_m                            # texels of the paper per m
        # texel coordinates on the paper (column along the marker's right = (p - m)·(sin θ, -cos θ), row down
        # from its top edge, against up = (p - m)·(cos θ, sin θ)) less half a texel: remap's nearest look-up
        # rounds, so this takes the texel the sample is in; outside the paper nothing changes
        c0 = 0.5 * _PAPER_TEXELS * self._bits - 0.5
        col = cv2.addWeighted(tx, k * su, ty, -k * cu, c0 - k * (mx * su - my * cu))
        row = cv2.addWeighted(tx, -k * cu, ty, -k * su, c0 + k * (mx * cu + my * su))
        cv2.remap(self._paper(b.marker_id), col, row, cv2.INTER_NEAREST, dst=out,
                  borderMode=cv2.BORDER_TRANSPARENT)
        return out

    def _draw_occluder(self, img: np.ndarray, o: Occluder) -> None:
        ring = np.array([[o.x_m + o.radius_m * math.cos(a), o.y_m + o.radius_m * math.sin(a), o.z_m]
                         for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)])
        r = self._region(ring)
        if r is None:
            return
        xn, yn = self._samples(r)
        n = self.settings.supersample
        gain = self._gain[r.y0:r.y1, r.x0:r.x1]
        under = np.repeat(np.repeat(img[r.y0:r.y1, r.x0:r.x1] / gain, n, 0), n, 1)
        px, py = self._on_plane(xn, yn, o.z_m)
        under[(px - o.x_m) ** 2 + (py - o.y_m) ** 2 <= o.radius_m ** 2] = o.grey
        img[r.y0:r.y1, r.x0:r.x1] = self._downsample(under, r) * gain

    # ------------------------------------------------------------------ calibration boards
    def render_board(self, board: np.ndarray, origin_m: Sequence[float], x_axis: Sequence[float],
                     y_axis: Sequence[float], size_m: tuple[float, float], frame: int | None = None) -> np.ndarray:
        """An image of a flat board (an 8-bit grey picture, row 0 at its top edge) whose top-left corner is at
        ``origin_m`` (floor frame), its rows along the unit vector ``x_axis`` and its columns down along
        ``y_axis``, ``size_m`` = (width, height) m; elsewhere a plain grey wall."""
        o, ex, ey = (np.asarray(v, float) for v in (origin_m, x_axis, y_axis))
        edge = np.linspace(0.0, 1.0, 9)
        outline = np.array([o + a * size_m[0] * ex + b * size_m[1] * ey
                            for a in edge for b in edge if a in (0.0, 1.0) or b in (0.0, 1.0)])
        img = (np.full(self._gain.shape, 110.0, np.float32) * self._gain).astype(np.float32)
        r = self._region(outline)
        if r is not None:
            xn, yn = self._samples(r)
            R, c = self.model.R, self.model.centre_m
            d = np.stack([R[0, 0] * xn + R[1, 0] * yn + R[2, 0], R[0, 1] * xn + R[1, 1] * yn + R[2, 1],
                          R[0, 2] * xn + R[1, 2] * yn + R[2, 2]], axis=-1)
            normal = np.cross(ex, ey)
            with np.errstate(divide="ignore", invalid="ignore"):
                s = ((o - c) @ normal) / (d @ normal)
            hit = c + np.where(s > 0, s, np.nan)[..., None] * d
            bu = (hit - o) @ ex / size_m[0] * board.shape[1]
            bv = (hit - o) @ ey / size_m[1] * board.shape[0]
            inside = (bu >= 0) & (bu < board.shape[1]) & (bv >= 0) & (bv < board.shape[0])
            samples = np.full(xn.shape, 110.0, dtype=np.float32)
            samples[inside] = board[bv[inside].astype(np.intp), bu[inside].astype(np.intp)]
            img[r.y0:r.y1, r.x0:r.x1] = self._downsample(samples, r) * self._gain[r.y0:r.y1, r.x0:r.x1]
        return self._finish(img, self.frames if frame is None else frame)
