"""The team bus over Zenoh (``eclipse-zenoh``, the ``team`` extra), with explicit endpoints, TLS and passwords.

Nothing is discovered and nothing listens on a network interface unless configured: multicast scouting is
off, and the listen endpoints are exactly the configured ones (none by default, so a plain agent only
connects out). The group server typically listens on ``tcp/127.0.0.1:7447`` (one machine) or on the lab
interface ``tls/192.168.50.10:7447`` and the agents connect to it.

Security, all optional and all Zenoh's own mechanisms (see ``hardware.md``):

* TLS: ``tls/host:port`` endpoints; a listener needs ``tls_certificate`` and ``tls_private_key`` (PEM); every
  side that connects needs ``tls_root_ca`` to check the listener's certificate. ``tls_client_auth = true``
  on the listener (with certificate/key on every connecting side) makes it mutual TLS.
* user/password: every side sets ``user`` and ``password``; the listener also ``dictionary_file``, a text file
  of ``user:password`` lines it accepts. A peer with a wrong password is not admitted and sees no message.
* a team key (:class:`~rhlf.runtime.messages.Codec`), independent of Zenoh: signs every message.

Quality of service by kind (:data:`QOS`): the server's heartbeat and the agents' clock messages go out as
express (not batched), real-time priority publications that are dropped rather than queued under congestion
(a late heartbeat is worth nothing, the next one follows); commands as express, interactive-high priority
publications that block rather than drop (a ``stop`` must arrive); everything else at Zenoh's defaults.
"""
from __future__ import annotations

import json
import logging
import threading
from dataclasses import dataclass, field
from typing import Any

from .bus import TeamBus
from .bus_keys import kind_of_key
from .messages import Codec

log = logging.getLogger(__name__)

#: The conventional Zenoh port.
DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"


@dataclass(frozen=True)
class ZenohSettings:
    """How one process joins the Zenoh team bus.

    ``mode``: ``peer`` (default), ``client`` or ``router``. ``listen``/``connect``: Zenoh endpoints such as
    ``tcp/127.0.0.1:7447`` or ``tls/localhost:7447``. TLS and user/password fields are file paths and strings
    as described in the module docstring.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    tls_root_ca: str | None = None
    tls_certificate: str | None = None
    tls_private_key: str | None = None
    tls_client_auth: bool = False
    user: str | None = None
    password: str | None = None
    dictionary_file: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    """Further Zenoh configuration keys (``"a/b/c": value``) inserted as they are."""

    def zenoh_config_items(self) -> list[tuple[str, Any]]:
        """The (key path, JSON value) pairs inserted into a ``zenoh.Config``."""
        items: list[tuple[str, Any]] = [
            ("mode", self.mode),
            ("scouting/multicast/enabled", False),
            ("listen/endpoints", list(self.listen)),
            ("connect/endpoints", list(self.connect)),
        ]
        if self.tls_root_ca:
            items.append(("transport/link/tls/root_ca_certificate", self.tls_root_ca))
        if self.tls_certificate:
            items.append(("transport/link/tls/listen_certificate", self.tls_certificate))
            items.append(("transport/link/tls/connect_certificate", self.tls_certificate))
        if self.tls_private_key:
            items.append(("transport/link/tls/listen_private_key", self.tls_private_key))
            items.append(("transport/link/tls/connect_private_key", self.tls_private_key))
        if self.tls_client_auth:
            items.append(("transport/link/tls/enable_mtls", True))
        if self.user is not None:
            items.append(("transport/auth/usrpwd/user", self.user))
            items.append(("transport/auth/usrpwd/password", self.password or ""))
        if self.dictionary_file:
            items.append(("transport/auth/usrpwd/dictionary_file", self.dictionary_file))
        items.extend(self.extra.items())
        return items


def zenoh_available() -> bool:
    """True when the ``eclipse-zenoh`` package can be imported."""
    try:
        import zenoh  # noqa: F401
    except ImportError:
        return False
    return True


#: Kind -> (priority name, express, congestion control name) of its publications (see the module docstring).
QOS = {"heartbeat": ("REAL_TIME", True, "DROP"), "clock": ("REAL_TIME", True, "DROP"),
       "command": ("INTERACTIVE_HIGH", True, "BLOCK")}


def publisher_options(zenoh, kind: str) -> dict[str, Any]:
    """Keyword arguments of ``declare_publisher`` for messages of ``kind``."""
    if kind not in QOS:
        return {}
    priority, express, congestion = QOS[kind]
    return {"priority": getattr(zenoh.Priority, priority), "express": express,
            "congestion_control": getattr(zenoh.CongestionControl, congestion)}


def _open_session(zenoh, settings: ZenohSettings):
    cfg = zenoh.Config()
    for key, value in settings.zenoh_config_items():
        cfg.insert_json5(key, json.dumps(value))
    try:
        return zenoh.open(cfg)
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError: no endpoint could be opened or reached
        raise ConnectionError(f"team bus: cannot open the Zenoh session (listen {', '.join(settings.listen) or '-'}"
                              f", connect {', '.join(settings.connect) or '-'}): {' '.join(str(exc).split())}"
                              + ("; is the group server running? start it first" if settings.connect else "")
                              ) from exc


class ZenohRouter:
    """A Zenoh router and nothing else: a subnet's router that its agents and camera workstations connect to,
    itself connected to the group server's (``hardware.md``: a lab with several subnets). The ``zenohd``
    program does the same job as a service; this one is for tests and for a machine with only Python."""

    def __init__(self, listen: tuple[str, ...], connect: tuple[str, ...] = (), **security: Any) -> None:
        import zenoh
        self.settings = ZenohSettings(mode="router", listen=listen, connect=connect, **security)
        self._session = _open_session(zenoh, self.settings)

    def close(self) -> None:
        self._session.close()

    def __enter__(self) -> "ZenohRouter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ZenohBus(TeamBus):
    """A team-bus endpoint on a Zenoh session (one subscriber per key expression of its interest, at first
    ``{prefix}/**``)."""

    def __init__(self, settings: ZenohSettings, prefix: str = "rhlf/team", codec: Codec | None = None) -> None:
        super().__init__(prefix, codec)
        try:
            import zenoh
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise RuntimeError("the Zenoh team bus needs the 'team' extra: pip install 'aria-link-rhlf[team]' "
                               "(or pip install eclipse-zenoh)") from exc
        self.settings = settings
        self._zenoh = zenoh
        self._session = _open_session(zenoh, settings)
        self._publishers: dict[str, Any] = {}
        self._subs_lock = threading.Lock()
        self._zsubs: list[Any] = []
        self._interest_changed()
        log.info("zenoh team bus %s: listen %s connect %s", self.prefix, list(settings.listen), list(settings.connect))

    def _interest_changed(self) -> None:
        """One Zenoh subscriber per key expression of :attr:`interest` (the router forwards only what matches);
        the new ones are declared before the old ones go, so nothing wanted by both is missed."""
        with self._subs_lock:
            old = self._zsubs
            self._zsubs = [self._session.declare_subscriber(f"{self.prefix}/{e}", self._on_sample)
                           for e in self.interest]
            for sub in old:
                sub.undeclare()

    def _on_sample(self, sample) -> None:
        try:
            data = sample.payload.to_bytes()
            key = str(sample.key_expr)
        except Exception as exc:  # noqa: BLE001
            self._reject("?", f"unreadable zenoh sample: {exc}")
            return
        self._deliver(key, data)

    def _put(self, key: str, data: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            kind = kind_of_key(key[len(self.prefix) + 1:])
            pub = self._publishers[key] = self._session.declare_publisher(key, **publisher_options(self._zenoh, kind))
        pub.put(data)

    def peers(self) -> int:
        """Number of peers and routers this session is connected to."""
        info = self._session.info
        return len(list(info.peers_zid())) + len(list(info.routers_zid()))

    def close(self) -> None:
        if self.closed:
            return
        super().close()
        try:
            for sub in self._zsubs:
                sub.undeclare()
            for p in self._publishers.values():
                p.undeclare()
            self._session.close()
        except Exception:  # noqa: BLE001 - closing must not raise on the way out
            log.debug("zenoh close failed", exc_info=True)
