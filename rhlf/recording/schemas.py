"""The channels of a recording: their JSON schemas and the builders of their messages (SI units, team time).

Foxglove's well-known schemas (``foxglove.PoseInFrame``, ``foxglove.FrameTransform``, ``foxglove.SceneUpdate``,
``foxglove.Log``, ``foxglove.CompressedImage``), JSON-encoded, where one fits, so that Foxglove and Lichtblick draw
the floor without setup; the project's own ``rhlf.*`` schemas for the rest. Every message is a JSON object; times in messages are team
time as ``{"sec", "nsec"}`` (the well-known schemas) or seconds (``t``, the project's own, as the run log's).
Frames: ``floor`` (the world, the camera's), ``NAME`` (a robot's body, from its estimate).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

_NUM = {"type": "number"}
_STR = {"type": "string"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                           "nsec": {"type": "integer", "minimum": 0}},
         "required": ["sec", "nsec"]}
_VEC3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}, "required": ["x", "y", "z"]}
_QUAT = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM},
         "required": ["x", "y", "z", "w"]}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT},
         "required": ["position", "orientation"]}
_COLOR = {"type": "object", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM},
          "required": ["r", "g", "b", "a"]}


def _obj(title: str, props: Mapping[str, Any], required: tuple[str, ...] | None = None) -> dict:
    return {"type": "object", "title": title, "properties": dict(props),
            "required": list(props if required is None else required)}


_CUBE = _obj("foxglove.CubePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})
_ARROW = _obj("foxglove.ArrowPrimitive", {"pose": _POSE, "shaft_length": _NUM, "shaft_diameter": _NUM,
                                          "head_length": _NUM, "head_diameter": _NUM, "color": _COLOR})
_TEXT = _obj("foxglove.TextPrimitive", {"pose": _POSE, "billboard": {"type": "boolean"}, "font_size": _NUM,
                                        "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": _STR})
_ENTITY = _obj("foxglove.SceneEntity", {
    "timestamp": _TIME, "frame_id": _STR, "id": _STR, "lifetime": _TIME, "frame_locked": {"type": "boolean"},
    "metadata": {"type": "array"}, "arrows": {"type": "array", "items": _ARROW},
    "cubes": {"type": "array", "items": _CUBE}, "spheres": {"type": "array"}, "cylinders": {"type": "array"},
    "lines": {"type": "array"}, "triangles": {"type": "array"}, "texts": {"type": "array", "items": _TEXT},
    "models": {"type": "array"}}, ("timestamp", "frame_id", "id", "cubes", "arrows", "texts"))

#: Every schema by name (the schema's name is its ``title``).
SCHEMAS: dict[str, dict] = {
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", {"timestamp": _TIME, "frame_id": _STR, "pose": _POSE}),
    "foxglove.FrameTransform": _obj("foxglove.FrameTransform", {
        "timestamp": _TIME, "parent_frame_id": _STR, "child_frame_id": _STR, "translation": _VEC3,
        "rotation": _QUAT}),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", {"deletions": {"type": "array"},
                                                          "entities": {"type": "array", "items": _ENTITY}}),
    "foxglove.CompressedImage": _obj("foxglove.CompressedImage", {
        "timestamp": _TIME, "frame_id": _STR, "data": {"type": "string", "contentEncoding": "base64"},
        "format": _STR}),
    "foxglove.Log": _obj("foxglove.Log", {"timestamp": _TIME, "level": {"type": "integer", "minimum": 0,
                                                                           "maximum": 5},
                                          "message": _STR, "name": _STR, "file": _STR,
                                          "line": {"type": "integer", "minimum": 0}}),
    "rhlf.Sip": _obj("rhlf.Sip", {
        "t": _NUM, "seq": {"type": ["integer", "null"], "minimum": 0}, "t_robot": _NUM, "x": _NUM, "y": _NUM, "theta": _NUM, "v": _NUM, "w": _NUM,
        "left_wheel": _NUM, "right_wheel": _NUM, "battery": _NUM, "stalled": {"type": "boolean"},
        "motors_enabled": {"type": "boolean"}, "estop": {"type": "boolean"},
        "sonar": {"type": "array", "items": _NUM_OR_NULL}}),
    "rhlf.Control": _obj("rhlf.Control", {
        "t": _NUM, "t_schedule": _NUM_OR_NULL, "role": _STR, "state": _STR, "reason": _STR,
        "v": _NUM, "w": _NUM, "v_cmd": _NUM, "w_cmd": _NUM,
        "e_x": _NUM_OR_NULL, "e_y": _NUM_OR_NULL, "e_theta": _NUM_OR_NULL,
        "k_x": _NUM_OR_NULL, "k_theta": _NUM_OR_NULL, "k_y": _NUM_OR_NULL,
        "x_d": _NUM_OR_NULL, "y_d": _NUM_OR_NULL, "theta_d": _NUM_OR_NULL, "v_d": _NUM_OR_NULL,
        "w_d": _NUM_OR_NULL, "decision_time_s": _NUM_OR_NULL, "latency_s": _NUM_OR_NULL,
        "x_true": _NUM_OR_NULL, "y_true": _NUM_OR_NULL, "theta_true": _NUM_OR_NULL},
        ("t", "role", "state", "v_cmd", "w_cmd")),
    "rhlf.Estimate": _obj("rhlf.Estimate", {
        "t": _NUM, "x": _NUM, "y": _NUM, "theta": _NUM, "v": _NUM, "w": _NUM,
        "covariance": {"type": "array", "items": _NUM, "minItems": 9, "maxItems": 9}}),
    "rhlf.Fix": _obj("rhlf.Fix", {"t": _NUM, "t_image": _NUM, "x": _NUM, "y": _NUM, "theta": _NUM_OR_NULL,
                                  "camera": _STR, "sender": _STR, "outcome": _STR}),
    "rhlf.State": _obj("rhlf.State", {"t": _NUM, "robot": _STR, "state": _STR, "text": _STR}),
    "rhlf.ClockOffset": _obj("rhlf.ClockOffset", {"t": _NUM, "offset_s": _NUM, "delay_s": _NUM,
                                                  "samples": {"type": "integer", "minimum": 0}}),
    "rhlf.LinkBytes": _obj("rhlf.LinkBytes", {
        "t_link": _NUM, "kind": {"enum": ["rx", "tx", "open", "baud", "close", "mark"]},
        "data": {"type": "string", "contentEncoding": "base64"}, "info": _STR}),
    "rhlf.BusMessage": _obj("rhlf.BusMessage", {"kind": _STR, "sender": _STR, "seq": {"type": "integer"},
                                                "t": _NUM, "body": {"type": "object"}}),
}

#: Foxglove's log levels.
LOG_LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "CRITICAL": 5}


def stamp(t_s: float) -> dict:
    """A ``{"sec", "nsec"}`` time of ``t_s`` seconds (team time; clamped at 0, as the schema's times are unsigned)."""
    ns = max(int(round(t_s * 1e9)), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _quat(theta: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2.0), "w": math.cos(theta / 2.0)}


def _pose(x: float, y: float, theta: float, z: float = 0.0) -> dict:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": _quat(theta)}


def pose_in_frame(t: float, x: float, y: float, theta: float, frame: str = "floor") -> dict:
    """foxglove.PoseInFrame of a planar pose (m, m, rad) at team time ``t`` (s)."""
    return {"timestamp": stamp(t), "frame_id": frame, "pose": _pose(x, y, theta)}


def frame_transform(t: float, child: str, x: float, y: float, theta: float, parent: str = "floor") -> dict:
    """foxglove.FrameTransform placing frame ``child`` at (x m, y m, theta rad) in ``parent``."""
    return {"timestamp": stamp(t), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": x, "y": y, "z": 0.0}, "rotation": _quat(theta)}


def log_message(t: float, level: str, text: str, name: str, file: str = "", line: int = 0) -> dict:
    """foxglove.Log of one diagnostic log record (``level`` a :mod:`logging` level name)."""
    return {"timestamp": stamp(t), "level": LOG_LEVELS.get(level, 2), "message": text, "name": name,
            "file": file, "line": max(int(line), 0)}


_PALETTE = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
            (0.55, 0.34, 0.29))
#: A body's size (m): about a P3-DX's.
BODY_M = (0.45, 0.38, 0.25)


def robot_colour(index: int, alpha: float = 1.0) -> dict:
    r, g, b = _PALETTE[index % len(_PALETTE)]
    return {"r": r, "g": g, "b": b, "a": alpha}


def robot_entity(t: float, robot: str, index: int, x: float, y: float, theta: float, kind: str = "body") -> dict:
    """A foxglove.SceneEntity for the floor view: ``body`` (a box with a heading arrow and the robot's name) or
    ``desired`` (a translucent outline of the posture the robot is asked to be in, a thin arrow)."""
    desired = kind == "desired"
    pose = _pose(x, y, theta, BODY_M[2] / 2)
    size = {"x": BODY_M[0], "y": BODY_M[1], "z": 0.02 if desired else BODY_M[2]}
    arrow = {"pose": _pose(x, y, theta, BODY_M[2] + 0.01), "shaft_length": 0.35, "shaft_diameter": 0.02 if desired
             else 0.04, "head_length": 0.12, "head_diameter": 0.08, "color": robot_colour(index)}
    texts = [] if desired else [{"pose": _pose(x, y, 0.0, BODY_M[2] + 0.25), "billboard": True, "font_size": 14.0,
                                 "scale_invariant": True, "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
                                 "text": robot}]
    return {"timestamp": stamp(t), "frame_id": "floor", "id": f"{robot}/{kind}", "lifetime": stamp(0.0),
            "frame_locked": False, "metadata": [], "arrows": [arrow],
            "cubes": [{"pose": pose, "size": size, "color": robot_colour(index, 0.35 if desired else 0.9)}],
            "spheres": [], "cylinders": [], "lines": [], "triangles": [], "texts": texts, "models": []}


def desired_pose(control: Mapping[str, Any]) -> tuple[float, float, float] | None:
    """The desired posture (x_d m, y_d m, theta_d rad) of a ``/NAME/control`` message, None while it has none."""
    p = (control.get("x_d"), control.get("y_d"), control.get("theta_d"))
    return None if any(v is None for v in p) else p


def scene_update(entities: list[dict]) -> dict:
    """foxglove.SceneUpdate replacing the given entities (same ids replace the earlier ones)."""
    return {"deletions": [], "entities": entities}
