"""What the robot is being told to do, and when to tell it again.

:class:`MotionSetpoint` holds the current translation and rotation commands (or one VEL2 command for
both) as ready packets, re-sends them every ``refresh`` seconds the way ARIA's state reflector does (so
a command hit by a corrupted byte still gets through), and applies the client-side command timeout:
velocity commands the application stops refreshing are replaced by zero velocity. Position goals
(MOVE, HEAD) end by themselves and are exempt from the timeout; MOVE is sent once.
Not thread-safe by itself: the robot calls it under its command lock.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

from ..protocol import Command, encode_command

VEL0 = encode_command(Command.VEL, 0)
RVEL0 = encode_command(Command.RVEL, 0)


class Channel(enum.Enum):
    TRANS = "translation"
    ROT = "rotation"


@dataclass
class _Slot:
    frame: bytes
    kind: str  #: "velocity" (timed out when stale), "goal" (re-sent, no timeout), "once" (sent once), "hold" (zero)
    sent_at: float | None = None


class MotionSetpoint:
    """Current motion commands with refresh and command-timeout bookkeeping (times in s)."""

    def __init__(self, refresh: float = 0.5, command_timeout: float | None = 0.6) -> None:
        self.refresh = refresh
        self.command_timeout = command_timeout
        self._slots: dict[Channel, _Slot] = {}
        self._vel2: _Slot | None = None
        self._last_app_command: float | None = None
        self.timeouts = 0  #: command timeouts so far

    # ----- set by the application -----
    def set(self, channel: Channel, frame: bytes, kind: str, now: float) -> None:
        """Replace one channel's command (clears a VEL2 command)."""
        self._vel2 = None
        self._slots[channel] = _Slot(frame, kind, now)
        if kind == "velocity":
            self._last_app_command = now

    def set_vel2(self, frame: bytes, now: float) -> None:
        """A wheel-velocity command takes both channels."""
        self._slots.clear()
        self._vel2 = _Slot(frame, "velocity", now)
        self._last_app_command = now

    def hold_zero(self, now: float) -> list[bytes]:
        """Stop: zero translation and rotation, re-sent from now on. Returns the frames to send now."""
        self._vel2 = None
        self._slots = {Channel.TRANS: _Slot(VEL0, "hold", now), Channel.ROT: _Slot(RVEL0, "hold", now)}
        self._last_app_command = None
        return [VEL0, RVEL0]

    def clear(self) -> None:
        """Forget every command (after a link loss: nothing is resumed until the application says so)."""
        self._slots.clear()
        self._vel2 = None
        self._last_app_command = None

    @property
    def idle(self) -> bool:
        return not self._slots and self._vel2 is None

    @property
    def moving_commanded(self) -> bool:
        """True while a command other than zero-hold is in force."""
        if self._vel2 is not None:
            return True
        return any(s.kind != "hold" and s.frame not in (VEL0, RVEL0) for s in self._slots.values())

    # ----- run by the keeper -----
    def expired(self, now: float) -> bool:
        """True if velocity commands are older than the command timeout (the caller then holds zero)."""
        if self.command_timeout is None or self._last_app_command is None:
            return False
        if now - self._last_app_command <= self.command_timeout:
            return False
        velocity = self._vel2 is not None or any(s.kind == "velocity" for s in self._slots.values())
        return velocity

    def due(self, now: float) -> list[bytes]:
        """Frames to re-send now (refresh interval passed); marks them sent."""
        out: list[bytes] = []
        slots = [self._vel2] if self._vel2 is not None else list(self._slots.values())
        for slot in slots:
            if slot.kind == "once":
                continue
            if slot.sent_at is None or now - slot.sent_at >= self.refresh:
                out.append(slot.frame)
                slot.sent_at = now
        return out
