"""A run's recording: what one process of a run sees, turned into the channels of an MCAP file.

:class:`RunRecording` is the process's :class:`~rhlf.runtime.observer.RunObserver` (every agent of the process
reports to it), a capture of each robot's link (:meth:`RunRecording.link`, handed to ``Robot.connect(capture=)``:
the raw bytes both ways, as ``aria-capture`` records them), a subscriber of the team bus
(:meth:`RunRecording.on_bus`) and a handler of the diagnostic log (:meth:`RunRecording.log_handler`). A
control cycle only hands its values (immutable snapshots) to the writer thread, which builds the messages
(:meth:`~rhlf.recording.writer.McapRecorder.defer`); nothing here waits.

Channels (``NAME`` a robot; JSON unless said; one message per control cycle per robot where marked *):

==========================  =========================  ==================================================
``/NAME/sip`` *             rhlf.Sip                   the decoded SIP: odometry, velocities, battery, sonar
``/NAME/control`` *         rhlf.Control               the run log's row: command sent, state, tracking
                                                       errors, gains, desired posture and motion, timings
``/NAME/estimate`` *        rhlf.Estimate              the estimate with its 3 x 3 covariance
``/NAME/pose`` *            foxglove.PoseInFrame       the estimate, for the floor view
``/NAME/desired``           foxglove.PoseInFrame       a follower's desired posture (while it tracks)
``/tf`` *                   foxglove.FrameTransform    frame ``NAME`` in ``floor``
``/scene`` *                foxglove.SceneUpdate       the robots' bodies and desired postures
``/NAME/fix``               rhlf.Fix                   every camera fix and the estimator's verdict
``/NAME/state``             rhlf.State                 the agent's events: state changes, start, stop...
``/NAME/link``              rhlf.LinkBytes             raw link bytes (rx, tx) and link events
``/NAME/clock``             rhlf.ClockOffset           the measured clock offset to the group server
``/bus/KIND/SENDER``        rhlf.BusMessage            every team-bus message this process receives
``/log``                    foxglove.Log               the process's diagnostic log
``/camera/ID/image``        foxglove.CompressedImage   camera ID's frames, JPEG, at a low rate (only when
                                                       asked: :meth:`RunRecording.frame_tap`)
``/ros/NAME/odom`` *        nav_msgs/Odometry          (``ros2=True``) CDR
``/ros/NAME/cmd_vel`` *     geometry_msgs/Twist        (``ros2=True``) CDR
``/ros/NAME/sonar``         sensor_msgs/Range          (``ros2=True``) CDR, each sonar reading
==========================  =========================  ==================================================
"""
from __future__ import annotations

import base64
import logging
from pathlib import Path
from typing import Callable, Mapping

from rhlf.runtime.messages import control_fields, sip_fields
from rhlf.runtime.observer import RunObserver

from . import ros2
from .frames import FrameTap
from .schemas import desired_pose, frame_transform, log_message, pose_in_frame, robot_entity, scene_update
from .writer import McapRecorder

log = logging.getLogger(__name__)

class LinkTap:
    """A robot link's capture into the recording (the interface of :class:`aria_link.link.CaptureWriter`):
    each record keeps the link clock's time exactly (``t_link``, for a replay) and is stamped with team time
    (the link clock plus :attr:`offset_s`, the agent's measured offset)."""

    def __init__(self, recorder: McapRecorder, robot: str) -> None:
        self._rec = recorder
        self.topic = f"/{robot}/link"
        self.offset_s = 0.0
        self.records = 0
        self.closed = False

    def _put(self, t: float, kind: str, data: bytes = b"", info: str = "") -> None:
        self.records += 1
        self._rec.defer(self._message, t, t + self.offset_s, kind, data, info)

    def _message(self, t: float, t_team: float, kind: str, data: bytes, info: str):
        yield "json", self.topic, "rhlf.LinkBytes", t_team, {
            "t_link": t, "kind": kind, "data": base64.b64encode(data).decode("ascii"), "info": info}

    def rx(self, t: float, data: bytes) -> None:
        if data:
            self._put(t, "rx", bytes(data))

    def tx(self, t: float, data: bytes) -> None:
        if data:
            self._put(t, "tx", bytes(data))

    def event(self, t: float, kind: str, info: str = "") -> None:
        if kind not in ("open", "baud", "close", "mark"):
            raise ValueError(f"capture event kind {kind!r} is not open, baud, close or mark")
        self._put(t, kind, info=" ".join(info.split()))

    def mark(self, t: float, text: str) -> None:
        self.event(t, "mark", text)

    def close(self) -> None:  # the recording closes the file
        self.closed = True


class _LogHandler(logging.Handler):
    """Diagnostic log records into ``/log`` (queued; team time from ``now``)."""

    def __init__(self, recorder: McapRecorder, now: Callable[[], float], level: int) -> None:
        super().__init__(level)
        self._rec, self._now = recorder, now

    def emit(self, record: logging.LogRecord) -> None:
        try:
            t = self._now()
            self._rec.write("/log", "foxglove.Log", t, log_message(t, record.levelname, record.getMessage(),
                                                                   record.name, record.pathname, record.lineno))
        except Exception:  # noqa: BLE001 - logging must never fail the caller
            self.handleError(record)


class RunRecording(RunObserver):
    """The recording of one process of a run (see the module docstring). ``now``: team time (s) for what has
    no time of its own (log records, bus messages' arrival)."""

    def __init__(self, path: str | Path, now: Callable[[], float], ros2_channels: bool = False,
                 metadata: Mapping[str, Mapping[str, object]] | None = None) -> None:
        self.recorder = McapRecorder(path)
        self.path = self.recorder.path
        self.now = now
        self.ros2 = ros2_channels
        self.links: dict[str, LinkTap] = {}
        self._index: dict[str, int] = {}
        self._clock_samples: dict[str, int] = {}
        self._described: set[str] = set()
        self._handler: _LogHandler | None = None
        self.errors = 0
        for name, data in (metadata or {}).items():
            self.recorder.metadata(name, data)

    # ------------------------------------------------------------------ sources
    def link(self, robot: str) -> LinkTap:
        """The capture for ``robot``'s link (``Robot.connect(capture=recording.link(name))``)."""
        tap = self.links.get(robot)
        if tap is None:
            tap = self.links[robot] = LinkTap(self.recorder, robot)
        return tap

    def frame_tap(self, rate_hz: float) -> FrameTap:
        """Camera frames into this recording at most ``rate_hz`` per camera (:mod:`rhlf.recording.frames`)."""
        return FrameTap(self.recorder, rate_hz)

    def log_handler(self, level: int = logging.INFO) -> logging.Handler:
        """A logging handler writing ``/log`` (attach it to the root logger for the run)."""
        if self._handler is None:
            self._handler = _LogHandler(self.recorder, lambda: self.now(), level)   # now may be set later
        return self._handler

    def on_bus(self, msg) -> None:
        """A team-bus subscriber (``bus.subscribe(None, recording.on_bus)``): every message as it arrived."""
        self.recorder.write(f"/bus/{msg.kind}/{msg.sender}", "rhlf.BusMessage", self.now(),
                            {"kind": msg.kind, "sender": msg.sender, "seq": msg.seq, "t": msg.t, "body": msg.body})

    # ------------------------------------------------------------------ RunObserver
    def _robot_index(self, name: str) -> int:
        return self._index.setdefault(name, len(self._index))

    def cycle(self, agent, t_team: float, sip, estimate, decision, row: dict | None) -> None:
        try:
            self._cycle(agent, t_team, sip, estimate, decision, row)
        except Exception:  # noqa: BLE001 - a recording must never stop a robot
            self.errors += 1
            if self.errors in (1, 100):
                log.exception("recording %s: a cycle of %s not recorded", self.path.name, agent.name)

    def _cycle(self, agent, t: float, sip, est, d, row: dict | None) -> None:
        name = agent.name
        if name not in self._described:
            self._described.add(name)
            self.recorder.metadata(f"robot/{name}", robot_metadata(agent))
        tap = self.links.get(name)
        if tap is not None:
            tap.offset_s = t - sip.t          # team time is the link clock plus the measured offset
        self.recorder.defer(self._messages, name, self._robot_index(name), agent.role, t, sip, est, d.v, d.w,
                            d.state, d.reason, row)
        self._clock(agent, t)

    def _messages(self, name: str, i: int, role: str, t: float, sip, est, v_cmd: float, w_cmd: float, state: str,
                  reason: str, row: dict | None):
        """One cycle's messages (in the writer thread: the SIP, state and estimate are immutable snapshots)."""
        fields = sip_fields(sip)
        if fields is not None:          # None: a lost SIP, the cycle ran on the prediction
            yield "json", f"/{name}/sip", "rhlf.Sip", t, {"t": t, **fields}
            if self.ros2:
                for n in sip.sonar_updated:
                    r = sip.sonar[n] if n < len(sip.sonar) else None
                    if r is not None:
                        yield "ros2", f"/ros/{name}/sonar", "sensor_msgs/Range", t, ros2.sonar_range(t, name, n, r)
        control = {"t": t, **control_fields(role, state, reason, sip.v, sip.w, v_cmd, w_cmd, row)}
        yield "json", f"/{name}/control", "rhlf.Control", t, control
        entities = []
        if est is not None:
            cov = [float(c) for c in est.cov.ravel()]
            yield "json", f"/{name}/estimate", "rhlf.Estimate", t, {
                "t": t, "x": est.x_m, "y": est.y_m, "theta": est.theta_rad, "v": sip.v, "w": sip.w, "covariance": cov}
            yield "json", f"/{name}/pose", "foxglove.PoseInFrame", t, pose_in_frame(t, est.x_m, est.y_m, est.theta_rad)
            yield "json", "/tf", "foxglove.FrameTransform", t, frame_transform(t, name, est.x_m, est.y_m,
                                                                               est.theta_rad)
            entities.append(robot_entity(t, name, i, est.x_m, est.y_m, est.theta_rad))
            if self.ros2:
                yield "ros2", f"/ros/{name}/odom", "nav_msgs/Odometry", t, ros2.odometry(
                    t, name, est.x_m, est.y_m, est.theta_rad, sip.v, sip.w, cov)
        desired = desired_pose(control)
        if desired is not None:
            yield "json", f"/{name}/desired", "foxglove.PoseInFrame", t, pose_in_frame(t, *desired)
            entities.append(robot_entity(t, name, i, *desired, "desired"))
        if entities:
            yield "json", "/scene", "foxglove.SceneUpdate", t, scene_update(entities)
        if self.ros2:
            yield "ros2", f"/ros/{name}/cmd_vel", "geometry_msgs/Twist", t, ros2.twist(v_cmd, w_cmd)

    def _clock(self, agent, t: float) -> None:
        co = agent.clock_offset
        n = co.samples
        if n != self._clock_samples.get(agent.name, 0):      # a new exchange: its best offset, in the writer
            self._clock_samples[agent.name] = n
            self.recorder.defer(self._clock_message, agent.name, t, co, n)

    @staticmethod
    def _clock_message(name: str, t: float, co, n: int):
        best = co.best()
        if best is not None:
            yield "json", f"/{name}/clock", "rhlf.ClockOffset", t, {"t": t, "offset_s": best.offset_s,
                                                                     "delay_s": best.delay_s, "samples": n}

    def fix(self, agent, t_team: float, body: dict, sender: str, outcome) -> None:
        self.recorder.write(f"/{agent.name}/fix", "rhlf.Fix", t_team, {
            "t": t_team, "t_image": body.get("t_image"), "x": body.get("x"), "y": body.get("y"),
            "theta": body.get("theta"), "camera": body.get("camera", "") or "", "sender": sender,
            "outcome": getattr(outcome, "value", str(outcome))})

    def event(self, agent, t_team: float, text: str) -> None:
        self.recorder.write(f"/{agent.name}/state", "rhlf.State", t_team,
                            {"t": t_team, "robot": agent.name, "state": agent.state, "text": text})

    # ------------------------------------------------------------------ end
    @property
    def dropped(self) -> int:
        return self.recorder.dropped

    def close(self) -> None:
        """Detach the log handler (if attached to the root logger) and close the file."""
        if self._handler is not None:
            logging.getLogger().removeHandler(self._handler)
        self.recorder.close()

    def __enter__(self) -> "RunRecording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def robot_metadata(agent) -> dict[str, object]:
    """A robot's name, role, type, subtype and serial number (from its CONFIG packet and handshake)."""
    robot = agent.robot
    cfg = getattr(robot, "config", None)
    prof = getattr(robot, "profile", None)
    out: dict[str, object] = {"name": agent.name, "role": agent.role,
                              "profile": getattr(prof, "subtype", "") or ""}
    if cfg is not None:
        out.update(robot_type=cfg.robot_type or "", subtype=cfg.subtype or "", serial_number=cfg.serial_number or "",
                   firmware_name=cfg.name or "")
    return out
