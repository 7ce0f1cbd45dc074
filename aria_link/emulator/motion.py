"""Differential-drive motion model of one robot: the firmware's velocity servos and position modes.

The model keeps two poses apart:

* the **true pose** (world frame, m and rad) the robot really has, which tests and the ceiling
  camera see;
* the **odometry** (the firmware's own frame, m and rad, continuous heading) the firmware
  integrates from its wheel encoders and reports in SIPs.

With no slip and no encoder noise the two differ only by the rigid transform between the world
frame and the odometry origin. Wheel slip (the ground moves less than the wheels turn) affects
the truth; encoder noise affects the odometry.

Translation and rotation each have a servo with its own limits (velocity, acceleration,
deceleration, all in SI). Translation runs in velocity mode (VEL, VEL2) or position mode (MOVE:
a trapezoidal profile to a relative distance, then holding it); rotation in velocity mode (RVEL,
ROTATE, VEL2) or heading mode (HEAD, DHEAD: a profile to a heading in the odometry frame, then
holding it). Every sub-step is integrated as an exact circular arc of the mean translational and
rotational velocities over the step; the servo velocities are piecewise linear in time and each
sub-step is split where a servo reaches its setpoint, so constant commands follow the exact arc
and ramps are second-order accurate.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Callable, Optional

from ..profiles.profile import RobotProfile

#: Longest integration sub-step (s).
MAX_SUBSTEP_S = 0.010
#: Position/heading targets closer than these count as reached (m, rad).
MOVE_DONE_M = 0.0005
HEAD_DONE_RAD = math.radians(0.1)
#: Time constant of the final approach to a MOVE/HEAD target (s).
APPROACH_TAU_S = 0.05


def wrap_pi(a: float) -> float:
    """Angle wrapped into [-pi, pi) (rad)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class MotionLimits:
    """Servo limits in SI: working maxima (settable by SETV/SETRV/SETA/SETRA) and absolute tops."""

    trans_vel_max_mps: float
    trans_accel_mps2: float
    trans_decel_mps2: float
    rot_vel_max_radps: float
    rot_accel_radps2: float
    rot_decel_radps2: float
    trans_vel_top_mps: float
    trans_accel_top_mps2: float
    rot_vel_top_radps: float
    rot_accel_top_radps2: float
    #: per-direction rotational maxima set by SETRVDIR (rad/s, magnitudes); None = rot_vel_max
    rot_vel_max_pos_radps: Optional[float] = None
    rot_vel_max_neg_radps: Optional[float] = None

    @classmethod
    def from_profile(cls, p: RobotProfile) -> "MotionLimits":
        """The firmware settings of a profile (``firmware_*`` fields, mm and degrees) in SI."""
        r = math.radians
        return cls(
            trans_vel_max_mps=p.firmware_trans_vel_max / 1000.0,
            trans_accel_mps2=p.firmware_trans_accel / 1000.0,
            trans_decel_mps2=p.firmware_trans_decel / 1000.0,
            rot_vel_max_radps=r(p.firmware_rot_vel_max),
            rot_accel_radps2=r(p.firmware_rot_accel),
            rot_decel_radps2=r(p.firmware_rot_decel),
            trans_vel_top_mps=p.firmware_trans_vel_top / 1000.0,
            trans_accel_top_mps2=p.firmware_trans_accel_top / 1000.0,
            rot_vel_top_radps=r(p.firmware_rot_vel_top),
            rot_accel_top_radps2=r(p.firmware_rot_accel_top),
        )

    def clamp_v(self, v_mps: float) -> float:
        m = self.trans_vel_max_mps
        return max(-m, min(m, v_mps))

    def clamp_w(self, w_radps: float) -> float:
        pos = self.rot_vel_max_pos_radps if self.rot_vel_max_pos_radps is not None else self.rot_vel_max_radps
        neg = self.rot_vel_max_neg_radps if self.rot_vel_max_neg_radps is not None else self.rot_vel_max_radps
        return max(-min(neg, self.rot_vel_max_radps), min(min(pos, self.rot_vel_max_radps), w_radps))


@dataclass
class MotionNoise:
    """Seeded imperfections. Fractions are of each wheel's travel in one sub-step.

    ``slip_std``: random slip per wheel and sub-step (the ground moves by (1 - slip) of what the wheel
    turned); ``slip_bias``: constant (left, right) slip fractions; ``encoder_std``: random error of each
    encoder reading per sub-step. With fixed sub-steps (the virtual clock) a seed reproduces a run.
    """

    slip_std: float = 0.0
    slip_bias: tuple[float, float] = (0.0, 0.0)
    encoder_std: float = 0.0
    seed: int = 0

    @property
    def active(self) -> bool:
        return bool(self.slip_std or self.encoder_std or self.slip_bias[0] or self.slip_bias[1])


#: ``collides(x0, y0, x1, y1, radius) -> bool``: is a robot disc of ``radius`` (m) moving from (x0, y0) to
#: (x1, y1) (m) blocked by an obstacle it does not already overlap?
CollisionTest = Callable[[float, float, float, float, float], bool]


def _servo(v0: float, target: float, accel: float, decel: float) -> tuple[float, float]:
    """Signed rate (per s) a servo at ``v0`` uses toward ``target``, and the time it needs to get there.

    Speeding up uses ``accel``, slowing down (or reversing) ``decel``. A zero rate never arrives.
    """
    if v0 == target:
        return 0.0, 0.0
    speeding_up = (v0 >= 0.0 and target > v0) or (v0 <= 0.0 and target < v0)
    rate = accel if speeding_up else decel
    if rate <= 0.0:
        return 0.0, math.inf
    return math.copysign(rate, target - v0), abs(target - v0) / rate


class DiffDrive:
    """The motion state of one differential-drive robot (SI units throughout).

    ``pose`` is the true world pose (x m, y m, th rad in [-pi, pi)); ``odometry`` the firmware's
    (x m, y m, continuous th rad), starting at (0, 0, 0) or where SETO put it.
    """

    def __init__(self, profile: RobotProfile, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 noise: MotionNoise | None = None) -> None:
        self.profile = profile
        self.track_m = profile.wheel_base_m
        self.radius_m = profile.radius_m
        self.noise = noise or MotionNoise()
        self._rng = random.Random(self.noise.seed)
        self.collides: CollisionTest | None = None
        self.reset(pose)

    def reset(self, pose: tuple[float, float, float]) -> None:
        """Back to power-on: at ``pose`` (x m, y m, th rad), standing, motors off, odometry and encoders at
        zero, the profile's limits."""
        self.limits = MotionLimits.from_profile(self.profile)
        self.x, self.y, self.th = float(pose[0]), float(pose[1]), wrap_pi(float(pose[2]))
        self.ox = self.oy = self.oth = 0.0
        #: encoder travel per wheel since power-on (m, as the encoders measured it)
        self.enc_left_m = self.enc_right_m = 0.0
        #: current servo velocities (m/s, rad/s)
        self.v = 0.0
        self.w = 0.0
        #: wheel velocities at the end of the last sub-step (m/s; no rolling while stalled)
        self.left_mps = self.right_mps = 0.0
        self.enabled = False
        self.stalled = False
        #: touching another robot or a wall (the world sets and clears it; the stall bits show it)
        self.contact = False
        self.trans_mode = "vel"  # "vel" | "move"
        self.rot_mode = "vel"  # "vel" | "head"
        self.v_target = 0.0
        self.w_target = 0.0
        self.move_left_m = 0.0
        self.head_target = 0.0  # odometry frame, continuous rad

    # ------------------------------------------------------------------ commands (SI)
    def set_velocity(self, v_mps: float) -> None:
        """VEL: translational velocity setpoint, clamped to the working maximum."""
        self.trans_mode = "vel"
        self.v_target = self.limits.clamp_v(v_mps)

    def set_rot_velocity(self, w_radps: float) -> None:
        """RVEL/ROTATE: rotational velocity setpoint (counter-clockwise positive), clamped."""
        self.rot_mode = "vel"
        self.w_target = self.limits.clamp_w(w_radps)

    def set_wheels(self, left_mps: float, right_mps: float) -> None:
        """VEL2: wheel velocities, turned into translational and rotational setpoints."""
        self.set_velocity(0.5 * (left_mps + right_mps))
        self.set_rot_velocity((right_mps - left_mps) / self.track_m)

    def move(self, distance_m: float) -> None:
        """MOVE: translate by ``distance_m`` (m) from where the robot is now, then hold there."""
        self.trans_mode = "move"
        self.move_left_m = distance_m

    def set_heading(self, heading_rad: float) -> None:
        """HEAD: turn to an absolute heading of the odometry frame (rad) the short way, then hold."""
        self.rot_mode = "head"
        self.head_target = self.oth + wrap_pi(heading_rad - self.oth)

    def turn(self, delta_rad: float) -> None:
        """DHEAD: turn by ``delta_rad`` relative to the current heading."""
        self.rot_mode = "head"
        self.head_target = self.oth + delta_rad

    def shift_heading_setpoint(self, delta_rad: float) -> None:
        """DCHEAD: move the heading setpoint by ``delta_rad`` (relative to the current setpoint)."""
        base = self.head_target if self.rot_mode == "head" else self.oth
        self.rot_mode = "head"
        self.head_target = base + delta_rad

    def stop(self) -> None:
        """Velocity setpoints to zero (decelerating at the working decelerations)."""
        self.trans_mode = self.rot_mode = "vel"
        self.v_target = self.w_target = 0.0

    def emergency_stop(self) -> None:
        """ESTOP: stop at once (velocities zeroed)."""
        self.stop()
        self.v = self.w = 0.0

    def enable(self, on: bool) -> None:
        """ENABLE: motors on/off. Both ways the setpoints are cleared, so enabling never lurches."""
        if on != self.enabled:
            self.stop()
        self.enabled = on

    def reset_odometry(self) -> None:
        """SETO: the odometry origin moves to the current pose."""
        self.ox = self.oy = self.oth = 0.0
        if self.rot_mode == "head":
            self.rot_mode = "vel"
            self.w_target = 0.0

    @property
    def heading_setpoint(self) -> float:
        """The heading the firmware is steering to (odometry frame, rad): the HEAD target or the heading."""
        return self.head_target if self.rot_mode == "head" else self.oth

    @property
    def moving(self) -> bool:
        """True while any servo velocity is non-zero."""
        return self.v != 0.0 or self.w != 0.0

    # ------------------------------------------------------------------ integration
    def step(self, dt: float) -> None:
        """Advance the model by ``dt`` s (split into sub-steps of at most MAX_SUBSTEP_S)."""
        while dt > 1e-12:
            h = min(dt, MAX_SUBSTEP_S)
            if dt > h and self._cruising():
                h = dt  # constant velocities: one exact arc is exact for any length
            self._substep(h)
            dt -= h

    def _cruising(self) -> bool:
        """Velocity modes at their setpoints, no noise and no walls: nothing changes along the way."""
        if self.trans_mode != "vel" or self.rot_mode != "vel" or self.collides is not None or self.noise.active:
            return False
        if not self.enabled:
            return self.v == 0.0 and self.w == 0.0
        return self.v == self.v_target and self.w == self.w_target

    def _desired(self) -> tuple[float, float]:
        lim = self.limits
        if not self.enabled:
            return 0.0, 0.0
        if self.trans_mode == "move":
            rem = self.move_left_m
            if abs(rem) < MOVE_DONE_M:
                v_des = 0.0
            else:
                v_des = math.copysign(min(lim.trans_vel_max_mps, math.sqrt(2.0 * lim.trans_decel_mps2 * abs(rem)),
                                          abs(rem) / APPROACH_TAU_S), rem)
        else:
            v_des = self.v_target
        if self.rot_mode == "head":
            err = self.head_target - self.oth
            if abs(err) < HEAD_DONE_RAD * 0.5:
                w_des = 0.0
            else:
                w_des = math.copysign(min(lim.rot_vel_max_radps, math.sqrt(2.0 * lim.rot_decel_radps2 * abs(err)),
                                          abs(err) / APPROACH_TAU_S), err)
                w_des = lim.clamp_w(w_des)
        else:
            w_des = self.w_target
        return v_des, w_des

    def _substep(self, h: float) -> None:
        lim = self.limits
        v_des, w_des = self._desired()
        t = ds = dth = 0.0
        # split where a servo reaches its setpoint, so each piece is linear in both velocities
        while h - t > 1e-12:
            left = h - t
            av, tv = _servo(self.v, v_des, lim.trans_accel_mps2, lim.trans_decel_mps2)
            aw, tw = _servo(self.w, w_des, lim.rot_accel_radps2, lim.rot_decel_radps2)
            piece = left
            if 0.0 < tv < piece:
                piece = tv
            if 0.0 < tw < piece:
                piece = tw
            v_end = v_des if tv <= piece else self.v + av * piece
            w_end = w_des if tw <= piece else self.w + aw * piece
            ds += 0.5 * (self.v + v_end) * piece
            dth += 0.5 * (self.w + w_end) * piece
            self.v, self.w = v_end, w_end
            t += piece
        self._apply(ds, dth, h)

    def _apply(self, ds: float, dth: float, h: float) -> None:
        half = 0.5 * dth * self.track_m
        dl, dr = ds - half, ds + half
        noise = self.noise
        if noise.active:
            rng = self._rng
            sl = noise.slip_bias[0] + (rng.gauss(0.0, noise.slip_std) if noise.slip_std else 0.0)
            sr = noise.slip_bias[1] + (rng.gauss(0.0, noise.slip_std) if noise.slip_std else 0.0)
            el = rng.gauss(0.0, noise.encoder_std) if noise.encoder_std else 0.0
            er = rng.gauss(0.0, noise.encoder_std) if noise.encoder_std else 0.0
            tl, tr = dl * (1.0 - sl), dr * (1.0 - sr)
            ml, mr = dl * (1.0 + el), dr * (1.0 + er)
        else:
            tl, tr, ml, mr = dl, dr, dl, dr
        # truth first: an obstacle stalls the wheels, and then the encoders do not move either
        t_ds, t_dth = 0.5 * (tl + tr), (tr - tl) / self.track_m
        nx, ny = _arc(self.x, self.y, self.th, t_ds, t_dth)
        if self.collides is not None and t_ds != 0.0 and self.collides(self.x, self.y, nx, ny, self.radius_m):
            self.stalled = True
            # the wheels cannot roll forward; rotation in place is still possible for a round robot
            self.th = wrap_pi(self.th + t_dth)
            rot = 0.5 * (mr - ml)
            ml, mr = -rot, rot
            half_w = 0.5 * self.w * self.track_m
            self.left_mps, self.right_mps = -half_w, half_w
        else:
            self.stalled = False
            self.x, self.y, self.th = nx, ny, wrap_pi(self.th + t_dth)
            half_w = 0.5 * self.w * self.track_m
            self.left_mps, self.right_mps = self.v - half_w, self.v + half_w
        m_ds, m_dth = 0.5 * (ml + mr), (mr - ml) / self.track_m
        self.ox, self.oy = _arc(self.ox, self.oy, self.oth, m_ds, m_dth)
        self.oth += m_dth
        self.enc_left_m += ml
        self.enc_right_m += mr
        if self.trans_mode == "move":
            self.move_left_m -= m_ds


def _arc(x: float, y: float, th: float, ds: float, dth: float) -> tuple[float, float]:
    """End point of a circular arc of length ``ds`` (m) turning by ``dth`` (rad) from (x, y, th)."""
    half = 0.5 * dth
    if abs(half) < 1e-6:
        chord = ds * (1.0 - half * half / 6.0)
    else:
        chord = ds * math.sin(half) / half
    a = th + half
    return x + chord * math.cos(a), y + chord * math.sin(a)


__all__ = ["DiffDrive", "MotionLimits", "MotionNoise", "MAX_SUBSTEP_S", "wrap_pi"]
