"""Lab configuration for ``rhlf run CONFIG.toml``: loading and validation before anything moves.

A configuration names the robots and their ports (real devices or emulated), the scenario (formation
schedule, leader trajectory, initial poses for emulated robots), the gain mode, the camera source, the team
bus and its security, and the safety limits. :func:`load_lab_config` parses the TOML and
:func:`lab_config_from_dict` validates every field; a problem raises :class:`ConfigError` whose message
starts with the dotted name of the field (``robots.R2.port: ...``). Nothing is opened while validating
except reading the files the configuration names (scenario, leader trajectory, TLS files must exist).

The format, with every key (units in the names or comments; see ``examples/*.toml``)::

    [team]
    name = "lab"                 # bus prefix rhlf/<name>
    server_id = "server"         # the only sender agents accept formation changes and commands from
    stale_after_s = 0.5          # a follower holds when a leader's posture is older than this
    lost_after_s = 2.0           # a robot silent this long is reported lost
    server_timeout_s = 0.5       # every robot stops and holds when the server's heartbeat is silent this long
    heartbeat_period_s = 0.1     # the server's heartbeat period (at most 0.2: at least 5 Hz)
    command_window_s = 1.0       # a command's time stamp must be this close to team time (replay guard)
    max_clock_offset_s = 0.01    # preflight: an agent's clock may be this far from the server's
    teleop_timeout_s = 0.5       # teleoperation dead-man: the leader stops when its stream is silent this long
    resume_ramp_s = 1.0          # after a resume the leader's program ramps in from zero over this time
    telemetry = true             # each agent's control row, SIP and fix verdicts on the bus for rhlf view
    clock = "real"               # "real", or "virtual" (emulated robots only: faster than real time)
    duration_s = 180.0           # optional; default the scenario's
    log_dir = "rhlf-runs/today"  # optional; CSV logs, summary.json, figures; a relative path is taken from the
                                 # current directory, as --out (default ./rhlf-run)

    [scenario]
    file = "switch"              # built-in scenario name or a scenario TOML path (formations, schedule, leader)
    gains = "paper"              # constant | paper | fast
    bearing = "leader"           # optional: leader | world (default: the scenario's)
    error_noise = [0.01, 0.015]  # fast only: noise of the measured error (m, rad) for the noise-aware design;
                                 # [0, 0]: the plain fast design

    [leader]
    source = "program"           # program (the scenario's), file (CSV t,v,w), teleop (commands from the server)
    file = "path.csv"            # for source = "file": columns t_s, v_mps, w_radps

    [camera]
    source = "emulated"          # emulated | udp | vision | none
    udp_host = "127.0.0.1"       # for udp: where the image workstation's fixes arrive
    udp_port = 47810
    ids = ["ceiling-1"]          # for vision: the camera workstations' sender ids on the team bus (rhlf camera
                                 # run publishes each camera's fixes under its id; the agents accept them)
    station = "camera.toml"      # optional, udp or vision: the workstation's configuration (rhlf camera run's):
                                 # the server's preflight checks every camera's calibration file in it
    latency_s = 0.2              # emulated only
    noise_std_m = 0.01
    frame_rate_hz = 5.0
    seed = 1

    [bus]
    backend = "zenoh"            # zenoh | inprocess (everything in one process)
    server_mode = "router"       # the server routes between the agents (default); or "peer"
    agent_mode = "client"        # agents are clients of the server (default); or "peer"
    listen = ["tcp/127.0.0.1:7447"]   # endpoints the *server* listens on
    connect = ["tcp/127.0.0.1:7447"]  # endpoints the *agents* connect to
    connect_of = { R4 = ["tls/10.0.2.1:7447"], "ceiling-2" = ["tls/10.0.2.1:7447"] }   # optional: a member
                                 # (robot or camera id) on another subnet connects to its subnet's router instead
    tls_root_ca = "..."  tls_certificate = "..."  tls_private_key = "..."
    user = "..."  password = "..."  dictionary_file = "..."   # user/password authentication
    team_key_file = "..."        # optional: sign every message with this shared key

    [robots.R2]                  # one table per robot of the scenario
    port = "/dev/ttyUSB0"        # a device, socket://host:port, or emu://R2 for the built-in emulator
    profile = "p3dx-sh"          # optional: override the profile the robot reports
    baud = 9600                  # optional
    [robots.R2.limits]           # optional: lower the robot's own limits (its profile's and CONFIG's, the
    v_max_mps = 0.5              # lower non-zero value of each); any of v_max_mps, w_max_radps, a_max_mps2,
    a_max_mps2 = 0.2             # alpha_max_radps2

    [calibration]                # optional: learn each robot's wheels, track and marker and the camera's latency
    enabled = true               # online (default false: the plain estimator), kept between sessions
    dir = "calibration"          # records per robot (CONFIG serial number) and camera, ARIA .p overrides
    marker_offset_m = [0.0, 0.0] # where the camera's marker sits on each robot (x forward, y left), m
    markers = { R2 = [0.05, 0.0] }   # optional: per robot, instead of marker_offset_m

    [emulator]                   # only when some port is emu://
    seed = 1
    faults = { R3 = "corrupt=0.01" }   # optional per-robot fault spec, passed to the emulator
    sip_phases = "spread"        # real-time runs: the robots' SIP cycles out of phase as real robots' are
                                 # (default), or "aligned": every SIP at the same instant, the worst case
"""
from __future__ import annotations

import dataclasses
import hashlib
import ipaddress
import json
import math
import re
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from rhlf.formation.graph import FormationError
from rhlf.control.gains import GAIN_MODES
from rhlf.control.geometry import BearingFrame
from rhlf.formation.leader import LeaderProgram, Segment
from rhlf.formation.scenario import Scenario, load_scenario
from rhlf.schema import fields
from rhlf.schema.fields import FieldError

from .calibration_store import CalibrationSettings
from .limits import TABLE_KEYS as LIMITS_KEYS, LimitsTable
from .zenoh_bus import ZenohSettings


class ConfigError(FieldError):
    """An invalid lab configuration; the message starts with the dotted field name (:attr:`field`)."""

    def __init__(self, field_name: str, problem: str) -> None:
        super().__init__(field_name, problem)
        self.field = field_name


LEADER_SOURCES = ("program", "file", "teleop")
CAMERA_SOURCES = ("emulated", "udp", "vision", "none")
BUS_BACKENDS = ("zenoh", "inprocess")
CLOCKS = ("real", "virtual")
_ENDPOINT = re.compile(r"^(tcp|tls|udp|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.\-]+):(\d{1,5})$")
_PORT_PREFIXES = ("/dev/", "socket://", "rfc2217://", "emu://", "loop://", "spy://", "COM")
#: Default noise of the measured tracking error for the noise-aware `fast` design (σ m, σ rad).
DEFAULT_ERROR_NOISE = (0.01, 0.015)


@dataclass(frozen=True)
class RobotConfig:
    """One robot: its name, port URL, optional profile override and baud rate."""

    name: str
    port: str
    profile: str | None = None
    baud: int = 9600
    host: str | None = None
    """The machine the robot's agent runs on (documentation; ports need only be unique per host)."""
    limits: LimitsTable | None = None
    """``[robots.NAME.limits]``: lowers the robot's own limits (:mod:`rhlf.runtime.limits`)."""

    @property
    def emulated(self) -> bool:
        """True for the built-in emulator's in-process ports (``emu://NAME``)."""
        return self.port.startswith("emu://")


@dataclass(frozen=True)
class CameraConfig:
    """Camera source and, for the emulated camera, its behaviour (s, m, Hz)."""

    source: str = "emulated"
    udp_host: str = "127.0.0.1"
    udp_port: int = 47810
    latency_s: float = 0.2
    noise_std_m: float = 0.01
    noise_std_rad: float = math.radians(1.0)
    frame_rate_hz: float = 5.0
    seed: int = 1
    ids: tuple[str, ...] = ()
    """Sender ids of the camera workstations on the team bus (source ``vision``)."""
    station: str | None = None
    """The camera workstation's configuration file (sources ``udp`` and ``vision``), whose calibrations the
    group server's preflight checks (:mod:`rhlf.runtime.camera_preflight`)."""


@dataclass(frozen=True)
class BusConfig:
    """Team-bus backend, the server's and the agents' Zenoh settings, and an optional team key."""

    backend: str = "inprocess"
    server: ZenohSettings = field(default_factory=ZenohSettings)
    agent: ZenohSettings = field(default_factory=ZenohSettings)
    team_key: bytes | None = None
    connect_of: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    """Member (robot name or camera id) -> the endpoints it connects to instead of the agents' ``connect``
    (its own subnet's Zenoh router, ``hardware.md``)."""

    def member(self, name: str) -> ZenohSettings:
        """The Zenoh settings of member ``name`` (an agent or a camera workstation; not the server)."""
        if name in self.connect_of:
            return dataclasses.replace(self.agent, connect=self.connect_of[name])
        return self.agent


@dataclass(frozen=True)
class LabConfig:
    """A validated lab configuration (see the module docstring)."""

    name: str
    server_id: str
    scenario: Scenario
    gains: str
    bearing: BearingFrame
    robots: Mapping[str, RobotConfig]
    error_noise: tuple[float, float] | None
    leader_source: str
    leader_program: LeaderProgram
    camera: CameraConfig
    bus: BusConfig
    stale_after_s: float = 0.5
    lost_after_s: float = 2.0
    clock: str = "real"
    duration_s: float = 60.0
    log_dir: str | None = None
    emulator_seed: int = 1
    emulator_faults: Mapping[str, str] = field(default_factory=dict)
    emulator_sip_phases: str = "spread"
    calibration: Mapping[str, CalibrationSettings] | None = None
    """Per robot: where its calibration is kept and where its marker is said to be; None: no calibration."""
    source: str = ""
    """Where the configuration came from (file path), for messages."""
    server_timeout_s: float = 0.5
    heartbeat_period_s: float = 0.1
    command_window_s: float = 1.0
    max_clock_offset_s: float = 0.01
    teleop_timeout_s: float = 0.5
    resume_ramp_s: float = 1.0
    telemetry: bool = True
    """Each agent publishes its ``telemetry`` (observers only: ``rhlf view``; docs/recording.md)."""
    config_hash: str = ""
    """SHA-256 (hex) of the configuration file's bytes: the preflight compares it between machines."""

    @property
    def prefix(self) -> str:
        """The team bus key prefix."""
        return f"rhlf/{self.name}"

    @property
    def emulated(self) -> bool:
        """True when every robot is on the built-in emulator."""
        return all(r.emulated for r in self.robots.values())


# ------------------------------------------------------------------------------------------ helpers

def _table(d: Mapping, key: str, where: str, required: bool = False) -> Mapping:
    if key not in d:
        if required:
            raise ConfigError(f"{where}{key}", "missing table")
        return {}
    return fields.table(d[key], f"{where}{key}")


def _unknown(d: Mapping, allowed: set[str], where: str) -> None:
    fields.known_keys(d, allowed, where.rstrip("."))


def _str(d: Mapping, key: str, where: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
    if key not in d:
        if default is None:
            raise ConfigError(f"{where}{key}", "missing")
        return default
    v = fields.string(d[key], f"{where}{key}")
    return v if choices is None else fields.choice(v, f"{where}{key}", choices)


def _num(d: Mapping, key: str, where: str, default: float, lo: float | None = None, positive: bool = False) -> float:
    return fields.number(d[key], f"{where}{key}", lo=lo, positive=positive) if key in d else default


def _int(d: Mapping, key: str, where: str, default: int, lo: int = 0, hi: int | None = None) -> int:
    return fields.integer(d[key], f"{where}{key}", lo=lo, hi=hi) if key in d else default


def _bool(d: Mapping, key: str, where: str, default: bool = False) -> bool:
    return fields.boolean(d[key], f"{where}{key}") if key in d else default


def _file(d: Mapping, key: str, where: str, base: Path, required: bool = False) -> str | None:
    if key not in d:
        if required:
            raise ConfigError(f"{where}{key}", "missing")
        return None
    v = d[key]
    if not isinstance(v, str) or not v:
        raise ConfigError(f"{where}{key}", f"must be a file path, got {v!r}")
    p = Path(v).expanduser()
    if not p.is_absolute():
        p = base / p
    if not p.is_file():
        raise ConfigError(f"{where}{key}", f"no such file: {p}")
    return str(p)


def _endpoints(d: Mapping, key: str, where: str) -> tuple[str, ...]:
    v = d.get(key, [])
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list):
        raise ConfigError(f"{where}{key}", "must be a list of endpoints such as \"tcp/127.0.0.1:7447\"")
    out = []
    for i, e in enumerate(v):
        m = _ENDPOINT.match(e) if isinstance(e, str) else None
        if m is None or not 0 < int(m.group(3)) < 65536:
            raise ConfigError(f"{where}{key}[{i}]", f"not a Zenoh endpoint proto/host:port (tcp, tls, udp, quic): {e!r}")
        out.append(e)
    return tuple(out)


def is_loopback_endpoint(endpoint: str) -> bool:
    """True for an endpoint on 127.0.0.0/8, ::1 or localhost."""
    m = _ENDPOINT.match(endpoint)
    if m is None:
        return False
    host = m.group(2).strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# ------------------------------------------------------------------------------------------ sections

def _bus(d: Mapping, base: Path) -> BusConfig:
    w = "bus."
    _unknown(d, {"backend", "server_mode", "agent_mode", "listen", "connect", "tls_root_ca", "tls_certificate", "tls_private_key",
                 "tls_client_auth", "user", "password", "dictionary_file", "team_key_file",
                 "allow_plaintext_network", "connect_of"}, w)
    backend = _str(d, "backend", w, "inprocess", BUS_BACKENDS)
    listen = _endpoints(d, "listen", w)
    connect = _endpoints(d, "connect", w)
    tls = dict(tls_root_ca=_file(d, "tls_root_ca", w, base), tls_certificate=_file(d, "tls_certificate", w, base),
               tls_private_key=_file(d, "tls_private_key", w, base))
    client_auth = _bool(d, "tls_client_auth", w)
    if any(e.startswith(("tls/", "quic/")) for e in listen) and not (tls["tls_certificate"] and tls["tls_private_key"]):
        raise ConfigError(f"{w}tls_certificate", "a tls/ or quic/ listen endpoint needs tls_certificate and "
                                                 "tls_private_key")
    if any(e.startswith(("tls/", "quic/")) for e in connect) and not tls["tls_root_ca"]:
        raise ConfigError(f"{w}tls_root_ca", "a tls/ or quic/ connect endpoint needs tls_root_ca to check the "
                                             "server's certificate")
    user = d.get("user")
    password = d.get("password")
    if (user is None) != (password is None):
        raise ConfigError(f"{w}{'password' if user is not None else 'user'}", "user and password go together")
    for k, v in (("user", user), ("password", password)):
        if v is not None:
            fields.string(v, f"{w}{k}")
    dictionary = _file(d, "dictionary_file", w, base)
    plaintext_ok = _bool(d, "allow_plaintext_network", w)
    for i, e in enumerate(listen):
        if not is_loopback_endpoint(e) and e.startswith(("tcp/", "udp/")) and not plaintext_ok:
            raise ConfigError(f"{w}listen[{i}]", f"{e} listens beyond this machine without TLS; use a tls/ endpoint "
                                                 "or set bus.allow_plaintext_network = true")
    key = None
    key_file = _file(d, "team_key_file", w, base)
    if key_file is not None:
        key = Path(key_file).read_bytes().strip()
        if len(key) < 16:
            raise ConfigError(f"{w}team_key_file", "the team key must have at least 16 bytes")
    if backend == "zenoh" and not listen and not connect:
        listen = connect = ("tcp/127.0.0.1:7447",)
    common = dict(tls_client_auth=client_auth, user=user, password=password, **tls)
    # a star like the paper's: the server routes, the agents are clients of it (peers would need to reach
    # each other directly, which explicit endpoints without scouting do not give them)
    server = ZenohSettings(mode=_str(d, "server_mode", w, "router", ("peer", "router")), listen=listen,
                           connect=(), dictionary_file=dictionary, **common)
    agent = ZenohSettings(mode=_str(d, "agent_mode", w, "client", ("peer", "client")), listen=(),
                          connect=connect or listen, **common)
    return BusConfig(backend, server, agent, key, _connect_of(_table(d, "connect_of", w), tls["tls_root_ca"]))


def _connect_of(t: Mapping, root_ca: str | None) -> dict[str, tuple[str, ...]]:
    w = "bus.connect_of."
    out = {}
    for member in t:
        eps = _endpoints(t, member, w)
        if not eps:
            raise ConfigError(f"{w}{member}", "needs at least one endpoint, e.g. [\"tls/10.0.2.1:7447\"]")
        if any(e.startswith(("tls/", "quic/")) for e in eps) and not root_ca:
            raise ConfigError(f"{w}{member}", "a tls/ or quic/ endpoint needs bus.tls_root_ca to check the router's "
                                              "certificate")
        out[member] = eps
    return out


def _camera(d: Mapping, base: Path) -> CameraConfig:
    w = "camera."
    _unknown(d, {"source", "udp_host", "udp_port", "latency_s", "noise_std_m", "noise_std_rad", "frame_rate_hz",
                 "seed", "ids", "station"}, w)
    source = _str(d, "source", w, "emulated", CAMERA_SOURCES)
    station = _file(d, "station", w, base)
    if station is not None and source not in ("udp", "vision"):
        raise ConfigError(f"{w}station", f"only for the udp and vision cameras (the workstation's calibrations); "
                                         f"camera.source is {source}")
    ids = d.get("ids", [])
    if not isinstance(ids, list):
        raise ConfigError(f"{w}ids", f"must be a list of sender ids such as [\"ceiling-1\"], got {ids!r}")
    for i, cam in enumerate(ids):
        fields.ident(cam, f"{w}ids[{i}]")
    if source == "vision" and not ids:
        raise ConfigError(f"{w}ids", "camera source vision needs the camera workstations' ids, e.g. [\"ceiling-1\"]")
    host = _str(d, "udp_host", w, "127.0.0.1")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if host != "localhost":
            raise ConfigError(f"{w}udp_host", f"must be an IP address, got {host!r}") from None
    return CameraConfig(source=source, udp_host=host, ids=tuple(ids), station=station,
                        udp_port=_int(d, "udp_port", w, 47810, 1, 65535),
                        latency_s=_num(d, "latency_s", w, 0.2, lo=0.0),
                        noise_std_m=_num(d, "noise_std_m", w, 0.01, lo=0.0),
                        noise_std_rad=_num(d, "noise_std_rad", w, math.radians(1.0), lo=0.0),
                        frame_rate_hz=_num(d, "frame_rate_hz", w, 5.0, positive=True),
                        seed=_int(d, "seed", w, 1))


def _leader(d: Mapping, scenario: Scenario, base: Path) -> tuple[str, LeaderProgram]:
    w = "leader."
    _unknown(d, {"source", "file"}, w)
    source = _str(d, "source", w, "program", LEADER_SOURCES)
    if source == "program":
        return source, scenario.leader
    if source == "teleop":
        return source, LeaderProgram(())
    path = _file(d, "file", w, base, required=True)
    return source, read_leader_file(path)


def read_leader_file(path: str | Path) -> LeaderProgram:
    """A leader trajectory from a CSV file of ``t_s, v_mps, w_radps`` rows (a header line is allowed); each row
    holds from its time to the next row's; the last row ends the program."""
    rows = []
    for n, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [p.strip() for p in line.split(",")]
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            if not rows and n == 1:
                continue  # header
            raise ConfigError("leader.file", f"{path} line {n}: not three numbers t_s, v_mps, w_radps: {line!r}")
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            raise ConfigError("leader.file", f"{path} line {n}: need three finite numbers t_s, v_mps, w_radps")
        if rows and vals[0] <= rows[-1][0]:
            raise ConfigError("leader.file", f"{path} line {n}: times must increase")
        rows.append(vals)
    if len(rows) < 2:
        raise ConfigError("leader.file", f"{path}: needs at least two rows (the last one ends the program)")
    segs = tuple(Segment(a[0], b[0], a[1], a[2]) for a, b in zip(rows, rows[1:]))
    return LeaderProgram(segs)


def _marker(v: Any, where: str) -> tuple[float, float]:
    try:
        x, y = fields.numbers(v, where, 2)
    except FieldError:
        raise ConfigError(where, f"must be two finite numbers [x, y] (m, body frame), got {v!r}") from None
    return (x, y)


def _calibration(d: Mapping, robots: Mapping[str, RobotConfig], base: Path,
                 cameras: tuple[str, ...]) -> dict[str, CalibrationSettings] | None:
    """Per robot, or None when off; ``cameras``: the camera workstations' ids, each with its own latency (fixes
    relayed by the group server share the unnamed camera's)."""
    _unknown(d, {"enabled", "dir", "marker_offset_m", "markers"}, "calibration.")
    if not _bool(d, "enabled", "calibration."):
        return None
    folder = Path(_str(d, "dir", "calibration.", "calibration")).expanduser()
    folder = folder if folder.is_absolute() else base / folder
    default = _marker(d["marker_offset_m"], "calibration.marker_offset_m") if "marker_offset_m" in d else (0.0, 0.0)
    markers = _table(d, "markers", "calibration.")
    for rname in markers:
        if rname not in robots:
            raise ConfigError(f"calibration.markers.{rname}", "not a robot of this configuration")
    return {n: CalibrationSettings(folder, _marker(markers[n], f"calibration.markers.{n}") if n in markers
                                   else default, ("", *cameras)) for n in robots}


def _limits_table(robot: Mapping, where: str) -> LimitsTable | None:
    if "limits" not in robot:
        return None
    t = _table(robot, "limits", where)
    w = f"{where}limits."
    _unknown(t, set(LIMITS_KEYS), w)
    if not t:
        raise ConfigError(f"{where}limits", f"an empty table lowers nothing: give some of {', '.join(LIMITS_KEYS)}")
    return LimitsTable(**{k: _num(t, k, w, None, positive=True) for k in LIMITS_KEYS if k in t})


def _robots(d: Mapping, scenario: Scenario) -> dict[str, RobotConfig]:
    out: dict[str, RobotConfig] = {}
    ports: dict[tuple[str | None, str], str] = {}
    for name, table in d.items():
        w = f"robots.{name}."
        if name not in scenario.robots:
            raise ConfigError(f"robots.{name}", f"not a robot of scenario {scenario.name!r} "
                                                f"(robots: {', '.join(scenario.robots)})")
        if not isinstance(table, Mapping):
            raise ConfigError(f"robots.{name}", "must be a table with at least port = \"...\"")
        _unknown(table, {"port", "profile", "baud", "host", "limits"}, w)
        port = _str(table, "port", w)
        if not port.startswith(_PORT_PREFIXES):
            raise ConfigError(f"{w}port", f"not a port pyserial can open: {port!r} (a /dev/... device, "
                                          "socket://host:port, or emu://NAME)")
        host = table.get("host")
        if host is not None:
            fields.string(host, f"{w}host")
        if (host, port) in ports:
            raise ConfigError(f"{w}port", f"{port} is already the port of {ports[host, port]}"
                                          + (f" on {host}" if host else " (give each robot's host if they differ)"))
        ports[host, port] = name
        profile = table.get("profile")
        if profile is not None:
            from aria_link.profiles import BUILTIN_NAMES
            if not isinstance(profile, str) or not (profile in BUILTIN_NAMES or Path(profile).is_file()):
                raise ConfigError(f"{w}profile", f"must be one of {', '.join(BUILTIN_NAMES)} or a .p file, "
                                                 f"got {profile!r}")
        baud = _int(table, "baud", w, 9600, 1)
        from aria_link.link import SERIAL_RATES
        if baud not in SERIAL_RATES:
            raise ConfigError(f"{w}baud", f"must be one of {SERIAL_RATES}, got {baud}")
        out[name] = RobotConfig(name, port, profile, baud, host, _limits_table(table, w))
    missing = [r for r in scenario.robots if r not in out]
    if missing:
        raise ConfigError(f"robots.{missing[0]}", f"scenario {scenario.name!r} needs robot {missing[0]} but the "
                                                  f"configuration gives no port for it")
    return out


# ------------------------------------------------------------------------------------------ entry points

@contextmanager
def config_errors() -> Iterator[None]:
    """Inside it (``with``, or as a decorator), an error of the shared field readers (:mod:`rhlf.schema.fields`)
    is raised as a :class:`ConfigError` of the same path and problem."""
    try:
        yield
    except ConfigError:
        raise
    except FieldError as exc:
        raise ConfigError(exc.path, exc.problem) from None


@config_errors()
def lab_config_from_dict(d: Mapping[str, Any], base_dir: str | Path = ".", source: str = "") -> LabConfig:
    """Validate a parsed configuration; relative file paths are taken from ``base_dir``."""
    base = Path(base_dir)
    _unknown(d, {"team", "scenario", "leader", "camera", "bus", "robots", "emulator", "calibration"}, "")
    team = _table(d, "team", "")
    _unknown(team, {"name", "server_id", "stale_after_s", "lost_after_s", "clock", "duration_s", "log_dir",
                    "server_timeout_s", "heartbeat_period_s", "command_window_s", "max_clock_offset_s",
                    "teleop_timeout_s", "resume_ramp_s", "telemetry"}, "team.")
    name = _str(team, "name", "team.", "lab")
    server_id = _str(team, "server_id", "team.", "server")
    for k, v in (("name", name), ("server_id", server_id)):
        fields.ident(v, f"team.{k}")
    sc = _table(d, "scenario", "", required=True)
    _unknown(sc, {"file", "gains", "bearing", "error_noise"}, "scenario.")
    ref = _str(sc, "file", "scenario.")
    path = Path(ref).expanduser()
    if path.suffix == ".toml" and not path.is_absolute():
        path = base / path
    try:
        scenario = load_scenario(path if path.suffix == ".toml" else ref)
    except FileNotFoundError as exc:
        raise ConfigError("scenario.file", str(exc)) from None
    except (FormationError, ValueError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError("scenario.file", f"invalid scenario {ref}: {exc}") from None
    if server_id in scenario.robots:
        raise ConfigError("team.server_id", f"{server_id!r} is also a robot name")
    gains = _str(sc, "gains", "scenario.", "paper", GAIN_MODES)
    bearing = BearingFrame(_str(sc, "bearing", "scenario.", scenario.bearing.value, tuple(b.value for b in BearingFrame)))
    error_noise: tuple[float, float] | None = DEFAULT_ERROR_NOISE
    if "error_noise" in sc:
        en = sc["error_noise"]
        try:
            sm, sr = fields.numbers(en, "scenario.error_noise", 2, lo=0.0)
        except FieldError:
            raise ConfigError("scenario.error_noise", f"must be [sigma_m, sigma_rad] (two numbers >= 0), "
                                                      f"got {en!r}") from None
        error_noise = None if (sm, sr) == (0.0, 0.0) else (sm, sr)
    stale = _num(team, "stale_after_s", "team.", 0.5, positive=True)
    lost = _num(team, "lost_after_s", "team.", 2.0, positive=True)
    if lost <= stale:
        raise ConfigError("team.lost_after_s", f"must be longer than stale_after_s ({stale} s)")
    if stale < scenario.dt:
        raise ConfigError("team.stale_after_s", f"must be at least one sampling period ({scenario.dt} s)")
    robots = _robots(_table(d, "robots", "", required=True), scenario)
    clock = _str(team, "clock", "team.", "real", CLOCKS)
    if clock == "virtual" and not all(r.emulated for r in robots.values()):
        real = next(r.name for r in robots.values() if not r.emulated)
        raise ConfigError("team.clock", f"virtual time needs every robot emulated (emu://), but {real} is on "
                                        f"{robots[real].port}")
    leader_source, program = _leader(_table(d, "leader", ""), scenario, base)
    camera = _camera(_table(d, "camera", ""), base)
    for i, cam in enumerate(camera.ids):
        if cam in robots or cam == server_id:
            raise ConfigError(f"camera.ids[{i}]", f"{cam!r} is already the id of {'a robot' if cam in robots else 'the server'}")
    if camera.source == "vision" and clock == "virtual":
        raise ConfigError("camera.source", "camera workstations run in real time; with team.clock = \"virtual\" use "
                                           "the emulated camera (or rhlf demo --camera vision)")
    if camera.source == "emulated" and not all(r.emulated for r in robots.values()):
        raise ConfigError("camera.source", "the emulated camera sees only emulated robots; use udp with real ones")
    bus = _bus(_table(d, "bus", ""), base)
    for member in bus.connect_of:
        if member not in robots and member not in camera.ids:
            raise ConfigError(f"bus.connect_of.{member}", "not a robot or a camera id (camera.ids) of this "
                                                          "configuration")
    emu = _table(d, "emulator", "")
    _unknown(emu, {"seed", "faults", "sip_phases"}, "emulator.")
    from aria_link.emulator.firmware import SIP_PHASES
    phases = emu.get("sip_phases", "spread")
    if phases not in SIP_PHASES:
        raise ConfigError("emulator.sip_phases", f"must be one of {', '.join(SIP_PHASES)}; got {phases!r}")
    faults = _table(emu, "faults", "emulator.")
    for rname, spec in faults.items():
        if rname not in robots:
            raise ConfigError(f"emulator.faults.{rname}", "not a robot of this configuration")
        if not isinstance(spec, str):
            raise ConfigError(f"emulator.faults.{rname}", "must be a fault spec string such as \"corrupt=0.01\"")
        from aria_link.emulator.faults import FaultSpec, FaultSpecError
        try:
            FaultSpec.parse(spec)
        except FaultSpecError as exc:
            raise ConfigError(f"emulator.faults.{rname}", str(exc)) from None
    if emu and not any(r.emulated for r in robots.values()):
        raise ConfigError("emulator", "no robot is emulated (emu://), so this table has no effect; remove it")
    duration = _num(team, "duration_s", "team.", scenario.duration, positive=True)
    log_dir = team.get("log_dir")
    if log_dir is not None:
        fields.string(log_dir, "team.log_dir")
    liveness = _liveness(team)
    return LabConfig(name=name, server_id=server_id, scenario=scenario, gains=gains, bearing=bearing,
                     error_noise=error_noise, robots=robots,
                     leader_source=leader_source, leader_program=program, camera=camera, bus=bus,
                     stale_after_s=stale, lost_after_s=lost, clock=clock, duration_s=duration, log_dir=log_dir,
                     emulator_seed=_int(emu, "seed", "emulator.", 1), emulator_faults=dict(faults),
                     emulator_sip_phases=phases,
                     calibration=_calibration(_table(d, "calibration", ""), robots, base, camera.ids), source=source,
                     **liveness, telemetry=fields.boolean(team.get("telemetry", True), "team.telemetry"),
                     config_hash=hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest())


def _liveness(team: Mapping) -> dict[str, float]:
    """The liveness and safety timing keys of ``[team]`` (s)."""
    w = "team."
    out = {"server_timeout_s": _num(team, "server_timeout_s", w, 0.5, positive=True),
           "heartbeat_period_s": _num(team, "heartbeat_period_s", w, 0.1, positive=True),
           "command_window_s": _num(team, "command_window_s", w, 1.0, positive=True),
           "max_clock_offset_s": _num(team, "max_clock_offset_s", w, 0.01, positive=True),
           "teleop_timeout_s": _num(team, "teleop_timeout_s", w, 0.5, positive=True),
           "resume_ramp_s": _num(team, "resume_ramp_s", w, 1.0, lo=0.0)}
    if out["heartbeat_period_s"] > 0.2:
        raise ConfigError(f"{w}heartbeat_period_s",
                          f"must be at most 0.2 s (at least 5 Hz), got {out['heartbeat_period_s']}")
    if out["server_timeout_s"] < 2 * out["heartbeat_period_s"]:
        raise ConfigError(f"{w}server_timeout_s", f"must be at least two heartbeat periods ("
                                                  f"{2 * out['heartbeat_period_s']:g} s), or one late heartbeat "
                                                  "holds the team")
    return out


def load_lab_config(path: str | Path) -> LabConfig:
    """Read and validate a lab configuration TOML file (raises :class:`ConfigError`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read: {exc.strerror or exc}") from None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"not valid TOML: {exc}") from None
    cfg = lab_config_from_dict(d, p.parent, str(p))
    return dataclasses.replace(cfg, config_hash=hashlib.sha256(text.encode("utf-8")).hexdigest())
