"""``rhlf camera run CONFIG.toml``: the camera workstation, every camera's frames to fixes on the team bus and UDP.

Configuration (paths relative to the file; units s, m, rad, Hz)::

    [station]
    lab = "lab.toml"                 # optional: publish on this lab's team bus (its [bus] and team name); each
                                     # camera's id must be in the lab's camera.ids
    udp = ["192.168.1.10:47810"]     # optional: also send rhlf.camera_fix datagrams to these host:port
    record = "camera.mcap"           # optional: the workstation's recording (its fixes, its log)
    record_frames_hz = 1.0           # optional: also each camera's frames in it, this many per second (JPEG)

    [cameras.ceiling-1]              # one table per camera; the name is its id (sender id, fixes' source)
    calibration = "ceiling-1.toml"   # the calibration TOML (docs/camera.md)
    source = "/dev/video0"           # a V4L2 device, a folder of images, or a video file
    latency_s = 0.03                 # exposure middle -> the driver's time stamp (subtracted)
    time_offset_s = 0.0              # added to capture times (a recording: its start in team time)
    frame_rate_hz = 30.0             # optional: the device's rate; a folder without times.csv
    model_std_m = 0.002              # optional: the camera model's uncertainty (default: the floor residual)
    model_std_rad = 0.0044           # optional (default 0.25°)

Several cameras may cover one floor (one floor frame, the scenario's world frame, for all): each runs in its
own thread, and a robot seen by two cameras gives two fixes, one from each. Team time is kept as ``rhlf run``
keeps it (:class:`~rhlf.runtime.lab.WallClock`, passed in as ``team_clock``): keep the workstation's clock
synchronised with the robots' PCs.
"""
from __future__ import annotations

import ipaddress
import logging
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Mapping, TextIO

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from rhlf.estimation.camera_msg import CameraFixMessage, encode_fix
from rhlf.schema.fields import ID_PATTERN
from rhlf.vision.calibration import CalibrationError, load_calibration
from rhlf.vision.sources import SourceError, open_source
from rhlf.vision.station import CameraPipeline, CameraSetup, PipelineStats

from .bus import TeamBus
from .camera_udp import CameraUdpSender
from .config import ConfigError, _file, _num, _str, _table, _unknown, config_errors, load_lab_config
from .messages import Message, MessageError, fix_body

if TYPE_CHECKING:       # the recording is optional (the record extra)
    from rhlf.recording.frames import FrameTap
    from rhlf.recording.tap import RunRecording

__all__ = ["FixPublisher", "StationConfig", "load_station_config", "run_station"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StationConfig:
    """A validated workstation configuration (see the module docstring)."""

    cameras: Mapping[str, CameraSetup]
    lab: str | None = None
    udp: tuple[tuple[str, int], ...] = ()
    source: str = ""
    record: str | None = None
    """The workstation's MCAP recording (a path), None: none."""
    record_frames_hz: float = 0.0
    """Frames per second of each camera the recording keeps (JPEG); 0: none."""


def _udp_target(v: object, where: str) -> tuple[str, int]:
    host, _, port = v.rpartition(":") if isinstance(v, str) else ("", "", "")
    try:
        ipaddress.ip_address(host)
        number = int(port)
    except ValueError:
        number = 0
    if not 0 < number < 65536:
        raise ConfigError(where, f"must be \"IP:port\", e.g. \"192.168.1.10:47810\", got {v!r}")
    return host, number


def _camera(name: str, d: Mapping, base: Path) -> CameraSetup:
    w = f"cameras.{name}."
    if not ID_PATTERN.match(name):
        raise ConfigError(w[:-1], "a camera id is 1-64 characters [A-Za-z0-9_.-]")
    _unknown(d, {"calibration", "source", "latency_s", "time_offset_s", "frame_rate_hz", "model_std_m",
                 "model_std_rad"}, w)
    path = _file(d, "calibration", w, base, required=True)
    try:
        cal = load_calibration(path)
        cal.model()
        cal.require_markers()
    except CalibrationError as exc:
        raise ConfigError(f"{w}calibration", str(exc)) from None
    source = _str(d, "source", w)
    if not source.startswith("/dev/") and not Path(source).expanduser().is_absolute():
        source = str(base / source)
    rate = _num(d, "frame_rate_hz", w, 0.0, positive=True) if "frame_rate_hz" in d else None
    std_m = _num(d, "model_std_m", w, 0.0, lo=0.0) if "model_std_m" in d else None
    return CameraSetup(name, cal, source, _num(d, "latency_s", w, 0.0, lo=0.0), _num(d, "time_offset_s", w, 0.0),
                       rate, std_m, _num(d, "model_std_rad", w, CameraSetup.model_std_rad, lo=0.0))


@config_errors()
def station_config_from_dict(d: Mapping, base: Path, source: str = "") -> StationConfig:
    """Validate a parsed workstation configuration; raises ConfigError naming the field."""
    _unknown(d, {"station", "cameras"}, "")
    st = _table(d, "station", "")
    _unknown(st, {"lab", "udp", "record", "record_frames_hz"}, "station.")
    lab = _file(st, "lab", "station.", base)
    record = None
    if "record" in st:
        record = Path(_str(st, "record", "station.")).expanduser()
        record = str(record if record.is_absolute() else base / record)
    frames_hz = _num(st, "record_frames_hz", "station.", 0.0, lo=0.0)
    if frames_hz and record is None:
        raise ConfigError("station.record_frames_hz", "needs station.record, the recording to keep the frames in")
    udp = st.get("udp", [])
    if not isinstance(udp, list):
        raise ConfigError("station.udp", "must be a list of \"IP:port\"")
    targets = tuple(_udp_target(v, f"station.udp[{i}]") for i, v in enumerate(udp))
    cams = _table(d, "cameras", "", required=True)
    if not cams:
        raise ConfigError("cameras", "needs one [cameras.ID] table per camera")
    cameras = {}
    for name, c in cams.items():
        if not isinstance(c, Mapping):
            raise ConfigError(f"cameras.{name}", "must be a table")
        cameras[name] = _camera(name, c, base)
    if lab is not None:
        lab_cfg = load_lab_config(lab)
        if lab_cfg.bus.backend != "zenoh":
            raise ConfigError("station.lab", f"{lab}: its bus is {lab_cfg.bus.backend}; a camera workstation "
                                             "reaches the team over zenoh")
        for name in cameras:
            if name not in lab_cfg.camera.ids:
                raise ConfigError(f"cameras.{name}", f"{name!r} is not in {lab}'s camera.ids "
                                                     f"{list(lab_cfg.camera.ids)}: the agents would refuse its fixes")
    return StationConfig(cameras, lab, targets, source, record, frames_hz)


def load_station_config(path: str | Path) -> StationConfig:
    """Read and validate a workstation configuration file."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"not valid TOML: {exc}") from None
    return station_config_from_dict(doc, p.parent, str(p))


@dataclass
class FixPublisher:
    """Sends each camera's fixes: on the team bus (one endpoint per camera, its id the sender), as UDP datagrams,
    and/or as JSON lines on ``out``; and keeps them in ``recording`` (``/bus/fix/CAMERA``, as a team member's
    recording has them). ``team_clock`` stamps the bus messages (s)."""

    bus_factory: Callable[[str], TeamBus] | None = None
    udp: tuple[tuple[str, int], ...] = ()
    out: TextIO | None = None
    team_clock: Callable[[], float] = time.time
    recording: RunRecording | None = None
    published: int = 0
    _buses: dict[str, TeamBus] = field(default_factory=dict)
    _seq: dict[str, int] = field(default_factory=dict)
    _senders: list[CameraUdpSender] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self._senders = [CameraUdpSender(h, p) for h, p in self.udp]

    def bus(self, camera: str) -> TeamBus | None:
        """The bus endpoint of ``camera`` (made on first use), or None without a bus."""
        if self.bus_factory is None:
            return None
        with self._lock:
            if camera not in self._buses:
                self._buses[camera] = self.bus_factory(camera)
            return self._buses[camera]

    def publish(self, camera: str, fixes: list[CameraFixMessage]) -> None:
        """Send the fixes of one frame of ``camera``."""
        bus = self.bus(camera)
        for f in fixes:
            if bus is not None or self.recording is not None:
                std_m = max(f.cov[0][0], f.cov[1][1]) ** 0.5
                body = fix_body(f.robot, f.t_image_s, f.x_m, f.y_m, f.theta_rad, std_m, f.cov[2][2] ** 0.5, f.cov)
                seq = self._seq[camera] = self._seq.get(camera, 0) + 1
                try:
                    msg = Message("fix", camera, seq, self.team_clock(), body)
                    if bus is not None:
                        bus.publish(msg)
                except MessageError as exc:
                    log.warning("camera %s: fix for %s not sent: %s", camera, f.robot, exc)
                    continue
                if self.recording is not None:
                    self.recording.on_bus(msg)
            for sender in self._senders:
                sender.send(f)
            if self.out is not None:
                with self._lock:
                    self.out.write(encode_fix(f).decode() + "\n")
                    self.out.flush()
            self.published += 1

    def close(self) -> None:
        """Close the bus endpoints and sockets."""
        for b in self._buses.values():
            b.close()
        for s in self._senders:
            s.close()


def _camera_main(setup: CameraSetup, publisher: FixPublisher, stop: threading.Event, stats: PipelineStats,
                 errors: dict[str, str], team_clock: Callable[[], float], frames: FrameTap | None) -> None:
    try:
        pipe = CameraPipeline(setup, team_clock=team_clock)
        pipe.stats = stats
        with open_source(setup.source, setup.frame_rate_hz, setup.calibration.image_size) as src:
            for frame in src:
                if stop.is_set():
                    break
                publisher.publish(setup.id, pipe.process(frame, src.clock))
                if frames is not None:          # after the fixes went out: a due frame is only copied here
                    frames.offer(setup.id, pipe.image_time(frame, src.clock), frame.image)
    except (SourceError, ValueError, OSError) as exc:
        errors[setup.id] = str(exc)
        log.error("camera %s: %s", setup.id, exc)


def run_station(cfg: StationConfig, publisher: FixPublisher, stop: threading.Event | None = None,
                team_clock: Callable[[], float] = time.time,
                frames: FrameTap | None = None) -> tuple[dict[str, PipelineStats], dict[str, str]]:
    """Run every camera until its source ends or ``stop`` is set; returns each camera's statistics and the
    error that ended a camera, if any. ``frames``: where each camera's frames are offered for the recording
    (:class:`rhlf.recording.frames.FrameTap`, which keeps the few it is asked to)."""
    stop = stop or threading.Event()
    stats = {name: PipelineStats() for name in cfg.cameras}
    errors: dict[str, str] = {}
    threads = [threading.Thread(target=_camera_main, name=f"camera-{name}", daemon=True,
                                args=(setup, publisher, stop, stats[name], errors, team_clock, frames))
               for name, setup in cfg.cameras.items()]
    for t in threads:
        t.start()
    try:
        while any(t.is_alive() for t in threads):
            for t in threads:
                t.join(0.2)
    except KeyboardInterrupt:
        stop.set()
        for t in threads:
            t.join(2.0)
    return stats, errors
