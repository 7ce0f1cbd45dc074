"""``rhlf view``: the team bus served live over the Foxglove WebSocket protocol (``foxglove-sdk``).

:class:`LiveView` is one more endpoint of the team bus (a Zenoh client like an agent), so neither the group
server nor an agent does anything for it: what it serves is what the bus carries. It turns each message into
the recording's channels (:mod:`rhlf.recording.tap`, the same topics and schemas, so one layout serves a
recording and a live run): a robot's posture into ``/NAME/pose``, ``/NAME/estimate`` (the covariance's
diagonal from the posture's standard deviations), ``/tf`` and ``/scene``; its status into ``/NAME/state``; a
camera fix into ``/NAME/fix`` (outcome ``sent``);
a preflight report's clock offset into ``/NAME/clock``; an agent's ``telemetry`` into ``/NAME/control`` (the
run-log row: command, tracking errors, gains, desired posture and motion, timings), ``/NAME/desired`` and the
desired posture's outline on ``/scene``, ``/NAME/sip`` (the decoded SIP) and ``/NAME/fix`` with the estimator's verdict (once a robot's telemetry is
heard, its fixes come from there only); and every message into ``/bus/KIND/SENDER``. Only the raw link bytes
stay in each process's recording. Served on loopback unless told otherwise
(the protocol has no authentication: another address only on a trusted network).
"""
from __future__ import annotations

import json
import logging
import threading

from rhlf.runtime.messages import CONTROL_NUMBERS

from .schemas import SCHEMAS, desired_pose, frame_transform, pose_in_frame, robot_entity, scene_update

log = logging.getLogger(__name__)

#: The Foxglove WebSocket protocol's usual port.
DEFAULT_PORT = 8765


class LiveView:
    """A Foxglove WebSocket server fed by a team-bus endpoint (see the module docstring)."""

    def __init__(self, bus, host: str = "127.0.0.1", port: int = DEFAULT_PORT, name: str = "rhlf view",
                 announce: tuple[str, ...] = ()) -> None:
        """``announce``: bus topics (``/bus/KIND/SENDER``) served from the start, before their first message,
        so that a viewer connected early also gets the rare ones (the server's start and stop commands)."""
        import foxglove
        self._fox = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.port = self.server.port
        self._channels: dict[str, object] = {}
        self._schemas: dict[str, object] = {}
        self._index: dict[str, int] = {}
        self._telemetered: set[str] = set()
        self._lock = threading.Lock()
        self.messages = 0
        self.bus = bus
        for topic in announce:
            with self._lock:
                self._channel(topic, "rhlf.BusMessage")
        bus.subscribe(None, self.on_bus)

    def _channel(self, topic: str, schema: str):
        """The channel of ``topic``, created with ``schema`` the first time (call with the lock held)."""
        ch = self._channels.get(topic)
        if ch is None:
            sch = self._schemas.get(schema)
            if sch is None:
                sch = self._schemas[schema] = self._fox.Schema(name=schema, encoding="jsonschema",
                                                               data=json.dumps(SCHEMAS[schema]).encode())
            ch = self._channels[topic] = self._fox.Channel(topic, schema=sch, message_encoding="json",
                                                           context=self.context)
        return ch

    def _send(self, topic: str, schema: str, t: float, message: dict) -> None:
        with self._lock:
            ch = self._channel(topic, schema)
            self.messages += 1
        ch.log(json.dumps(message, separators=(",", ":")).encode(), log_time=max(int(t * 1e9), 0))

    def on_bus(self, msg) -> None:
        """One team-bus message into the live channels."""
        b, t = msg.body, msg.t
        self._send(f"/bus/{msg.kind}/{msg.sender}", "rhlf.BusMessage", t,
                   {"kind": msg.kind, "sender": msg.sender, "seq": msg.seq, "t": t, "body": b})
        if msg.kind == "posture":
            self._posture(msg.sender, b)
        elif msg.kind == "status":
            self._send(f"/{msg.sender}/state", "rhlf.State", t, {"t": t, "robot": msg.sender, "state": b["state"],
                                                                 "text": b.get("reason", "")})
        elif msg.kind == "telemetry":
            self._telemetry(msg.sender, t, b)
        elif msg.kind == "fix" and b["robot"] not in self._telemetered:
            self._send(f"/{b['robot']}/fix", "rhlf.Fix", t, {
                "t": t, "t_image": b["t_image"], "x": b["x"], "y": b["y"], "theta": b.get("theta"),
                "camera": b.get("camera", "") or "", "sender": msg.sender, "outcome": "sent"})
        elif msg.kind == "preflight" and b.get("clock_offset_s") is not None:
            self._send(f"/{msg.sender}/clock", "rhlf.ClockOffset", t, {
                "t": t, "offset_s": b["clock_offset_s"], "delay_s": b.get("clock_delay_s", 0.0), "samples": 0})

    def _telemetry(self, robot: str, t: float, b: dict) -> None:
        """A ``telemetry`` message into the recording's ``/NAME/control``, ``/NAME/desired``, ``/NAME/sip`` and
        ``/NAME/fix`` messages (the numbers a message leaves out are null, as the recording has them)."""
        self._telemetered.add(robot)
        c, p, f = b.get("control"), b.get("sip"), b.get("fix")
        if c is not None:
            control = {"t": t, "t_schedule": None, "reason": "", **{k: None for k in CONTROL_NUMBERS}, **c}
            self._send(f"/{robot}/control", "rhlf.Control", t, control)
            desired = desired_pose(control)
            if desired is not None:     # as the recording: the desired posture, and its outline on the floor
                self._send(f"/{robot}/desired", "foxglove.PoseInFrame", t, pose_in_frame(t, *desired))
                self._send("/scene", "foxglove.SceneUpdate", t, scene_update(
                    [robot_entity(t, robot, self._robot_index(robot), *desired, "desired")]))
        if p is not None:
            self._send(f"/{robot}/sip", "rhlf.Sip", t, {"t": t, "seq": None, "left_wheel": 0.0, "right_wheel": 0.0,
                                                        "battery": 0.0, **p})
        if f is not None:
            self._send(f"/{robot}/fix", "rhlf.Fix", t, {"t": t, "theta": None, "camera": "", **f})

    def _robot_index(self, robot: str) -> int:
        """The robot's colour index (in the order robots are first heard)."""
        with self._lock:
            return self._index.setdefault(robot, len(self._index))

    def _posture(self, robot: str, b: dict) -> None:
        t, x, y, th = b["t_pose"], b["x"], b["y"], b["theta"]
        std = b.get("std") or [0.0, 0.0, 0.0]
        cov = [0.0] * 9
        for i in range(3):
            cov[4 * i] = float(std[i]) ** 2
        i = self._robot_index(robot)
        self._send(f"/{robot}/pose", "foxglove.PoseInFrame", t, pose_in_frame(t, x, y, th))
        self._send(f"/{robot}/estimate", "rhlf.Estimate", t,
                   {"t": t, "x": x, "y": y, "theta": th, "v": b["v"], "w": b["w"], "covariance": cov})
        self._send("/tf", "foxglove.FrameTransform", t, frame_transform(t, robot, x, y, th))
        self._send("/scene", "foxglove.SceneUpdate", t, scene_update([robot_entity(t, robot, i, x, y, th)]))

    @property
    def topics(self) -> list[str]:
        """The channels served so far."""
        with self._lock:
            return sorted(self._channels)

    def close(self) -> None:
        """Stop serving (the bus endpoint is its owner's to close)."""
        self.server.stop()
