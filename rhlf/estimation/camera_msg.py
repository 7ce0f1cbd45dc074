"""The camera-fix message: how an image workstation reports one robot's pose (pure encode/decode, no I/O).

One message is one UTF-8 JSON object (one UDP datagram), at most :data:`MAX_MESSAGE_BYTES` bytes::

    {"type": "rhlf.camera_fix", "version": 1, "robot": "follower1", "t_image": 1765550000.125,
     "x": 1.234, "y": -0.502, "theta": 0.1047,
     "cov": [[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 3e-4]], "seq": 42, "source": "ceiling-1"}

=========  ========  ==============================================================================
field      required  meaning
=========  ========  ==============================================================================
type       yes       the string ``"rhlf.camera_fix"``
version    yes       the integer 1 (:data:`VERSION`); other versions are rejected
robot      yes       robot id, a non-empty string of at most 64 characters
t_image    yes       when the image was taken, s, on the time base agreed with the receiver
x, y       yes       position in the world (camera) frame, m
theta      no        heading, rad (any value; wrapped by the consumer); absent or null: position only
cov        no        covariance, 3×3 for (x, y, θ) or 2×2 for (x, y) when there is no theta; m², m·rad,
                     rad²; symmetric positive definite; absent or null: the receiver's default
seq        no        frame number, a non-negative integer
source     no        name of the camera, a string of at most 64 characters
=========  ========  ==============================================================================

Numbers must be finite (JSON has no NaN; Python's ``NaN``/``Infinity`` extensions are rejected). Fields not in
the table are ignored, so version 1 can grow optional fields; anything else that breaks a rule raises
:class:`CameraMessageError` with the reason.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from rhlf.schema import fields
from rhlf.schema.fields import FieldError

__all__ = ["CameraFixMessage", "CameraMessageError", "MAX_MESSAGE_BYTES", "MESSAGE_TYPE", "VERSION", "decode_fix", "encode_fix"]

MESSAGE_TYPE = "rhlf.camera_fix"
VERSION = 1
MAX_MESSAGE_BYTES = 2048
_MAX_NAME = 64


class CameraMessageError(ValueError):
    """A camera message that is malformed, of another type or of an unknown version."""


@dataclass(frozen=True)
class CameraFixMessage:
    """One camera fix: robot id, image time (s), world position (m), optional heading (rad) and covariance."""

    robot: str
    t_image_s: float
    x_m: float
    y_m: float
    theta_rad: float | None = None
    cov: tuple[tuple[float, ...], ...] | None = None
    """3×3 (x, y, θ) or 2×2 (x, y) covariance, m², m·rad, rad²; None for the receiver's default."""
    seq: int | None = None
    source: str | None = None

    def __post_init__(self) -> None:
        _validate(self)


def encode_fix(msg: CameraFixMessage) -> bytes:
    """The message as compact UTF-8 JSON bytes (validated; raises CameraMessageError)."""
    _validate(msg)
    doc: dict[str, Any] = {
        "type": MESSAGE_TYPE,
        "version": VERSION,
        "robot": msg.robot,
        "t_image": msg.t_image_s,
        "x": msg.x_m,
        "y": msg.y_m,
    }
    if msg.theta_rad is not None:
        doc["theta"] = msg.theta_rad
    if msg.cov is not None:
        doc["cov"] = [list(row) for row in msg.cov]
    if msg.seq is not None:
        doc["seq"] = msg.seq
    if msg.source is not None:
        doc["source"] = msg.source
    data = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
    if len(data) > MAX_MESSAGE_BYTES:
        raise CameraMessageError(f"encoded message is {len(data)} bytes, more than {MAX_MESSAGE_BYTES}")
    return data


def decode_fix(data: bytes | str) -> CameraFixMessage:
    """Parse and validate one message; raises CameraMessageError naming what is wrong."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        if len(data) > MAX_MESSAGE_BYTES:
            raise CameraMessageError(f"message is {len(data)} bytes, more than {MAX_MESSAGE_BYTES}")
        try:
            text = bytes(data).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise CameraMessageError(f"not UTF-8: {exc}") from None
    else:
        text = data
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise CameraMessageError(f"not JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise CameraMessageError("message must be a JSON object")
    if doc.get("type") != MESSAGE_TYPE:
        raise CameraMessageError(f"type must be {MESSAGE_TYPE!r}, got {doc.get('type')!r}")
    version = doc.get("version")
    if type(version) is not int:
        raise CameraMessageError(f"version must be an integer, got {version!r}")
    if version != VERSION:
        raise CameraMessageError(f"unknown version {version} (this receiver reads version {VERSION})")
    try:
        for key in ("robot", "t_image", "x", "y"):
            if key not in doc:
                raise FieldError(key, "missing")
        theta = None if doc.get("theta") is None else fields.number(doc["theta"], "theta")
        cov = doc.get("cov")
        return CameraFixMessage(
            robot=doc["robot"],
            t_image_s=fields.number(doc["t_image"], "t_image"),
            x_m=fields.number(doc["x"], "x"),
            y_m=fields.number(doc["y"], "y"),
            theta_rad=theta,
            cov=None if cov is None else fields.matrix(cov, "cov", 2 if theta is None else 3),
            seq=doc.get("seq"),
            source=doc.get("source"),
        )
    except FieldError as exc:
        raise CameraMessageError(str(exc)) from None


def _reject_constant(name: str) -> float:
    raise CameraMessageError(f"{name} is not a valid JSON number")


def _validate(msg: CameraFixMessage) -> None:
    try:
        fields.string(msg.robot, "robot", limit=_MAX_NAME)
        for name in ("t_image_s", "x_m", "y_m"):
            fields.number(getattr(msg, name), name)
        if msg.theta_rad is not None:
            fields.number(msg.theta_rad, "theta_rad")
        if msg.seq is not None:
            fields.integer(msg.seq, "seq", lo=0)
        if msg.source is not None:
            fields.string(msg.source, "source", limit=_MAX_NAME, empty=True)
        if msg.cov is not None:
            _check_cov(fields.matrix(msg.cov, "cov", 2 if msg.theta_rad is None else 3))
    except FieldError as exc:
        raise CameraMessageError(str(exc)) from None


def _check_cov(rows: tuple[tuple[float, ...], ...]) -> None:
    n = len(rows)
    for i in range(n):
        for j in range(i):
            if abs(rows[i][j] - rows[j][i]) > 1e-12 + 1e-9 * max(abs(rows[i][j]), abs(rows[j][i])):
                raise FieldError("cov", "must be symmetric")
    # positive definite: the leading principal minors are positive (Sylvester)
    a = rows
    m1 = a[0][0]
    m2 = a[0][0] * a[1][1] - a[0][1] * a[1][0]
    minors = [m1, m2]
    if n == 3:
        minors.append(
            a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
        )
    if not all(m > 0.0 for m in minors):
        raise FieldError("cov", "must be positive definite")
