"""Exceptions the client raises in the application's thread (never from its background threads)."""
from __future__ import annotations


class RobotError(Exception):
    """Base class of the client's errors."""


class ConnectError(RobotError, ConnectionError):
    """The robot could not be connected (port, handshake, profile); the message says which step failed."""


class HandshakeError(ConnectError):
    """The robot did not complete the SYNC/OPEN handshake."""


class RobotClosed(RobotError, ConnectionError):
    """The client was closed (or gave up reconnecting); no more state or commands."""


class SipTimeout(RobotError, TimeoutError):
    """No SIP arrived within the time the application waited."""
