"""Continuous odometry from the firmware's wrapping position and heading counters.

A SIP reports X and Y as 15-bit counters (wrapping at 32768 units) and the heading as 0..4095 units a
turn. :class:`OdometryTracker` unwraps consecutive readings symmetrically (each step is taken modulo
the counter's range into the half-open interval around zero), so it tells a wrap from a true move for
any step shorter than half the range: 16383 position units (15.9 m on SH robots) and 2047 heading
units (just under half a turn) between two SIPs. Heading uses exactly 2*pi/4096 rad per unit.
"""
from __future__ import annotations

from ..profiles.profile import EXACT_ANGLE_CONV, RobotProfile

_POS_RANGE = 1 << 15
_POS_HALF = 1 << 14
_TH_RANGE = 4096
_TH_HALF = 2048


class OdometryTracker:
    """Turns raw (X, Y, TH) counters into a continuous pose (m, m, rad).

    The pose starts at the firmware's own first reading (its odometry frame, as a power-on or SETO
    origin makes it) and then accumulates unwrapped steps; ``th`` is continuous (not wrapped), so it
    counts whole turns.
    """

    __slots__ = ("_unit", "_last", "x", "y", "th", "updates")

    def __init__(self, profile: RobotProfile | None = None, position_unit_m: float | None = None) -> None:
        if position_unit_m is None:
            position_unit_m = profile.position_unit_m if profile is not None else 0.001
        self._unit = position_unit_m
        self._last: tuple[int, int, int] | None = None
        self.x = self.y = self.th = 0.0
        self.updates = 0

    def reset(self) -> None:
        """Forget the last reading: the next one starts the pose afresh (e.g. after a reconnect)."""
        self._last = None
        self.updates = 0

    @property
    def pose(self) -> tuple[float, float, float]:
        """(x m, y m, continuous heading rad)."""
        return (self.x, self.y, self.th)

    def update(self, x_raw: int, y_raw: int, th_raw: int) -> tuple[float, float, float]:
        """Take one SIP's counters and return the continuous pose (m, m, rad)."""
        last = self._last
        x_raw &= 0x7FFF
        y_raw &= 0x7FFF
        if last is None:
            self.x = x_raw * self._unit
            self.y = y_raw * self._unit
            self.th = (th_raw % _TH_RANGE) * EXACT_ANGLE_CONV
        else:
            lx, ly, lth = last
            self.x += ((x_raw - lx + _POS_HALF) % _POS_RANGE - _POS_HALF) * self._unit
            self.y += ((y_raw - ly + _POS_HALF) % _POS_RANGE - _POS_HALF) * self._unit
            self.th += ((th_raw - lth + _TH_HALF) % _TH_RANGE - _TH_HALF) * EXACT_ANGLE_CONV
        self._last = (x_raw, y_raw, th_raw)
        self.updates += 1
        return (self.x, self.y, self.th)

    def update_sip(self, sip) -> tuple[float, float, float]:
        """:meth:`update` from a MotorSip."""
        return self.update(sip.x_raw, sip.y_raw, sip.th_raw)
