"""The robot parameter record: what the driver and the emulator need to know about one robot type."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

#: Exact radians per heading unit (4096 units = one turn). The shipped ``.p`` files round this to
#: 0.00153, a 0.26 % heading scale error; the codec always uses the exact value.
EXACT_ANGLE_CONV = 2 * math.pi / 4096


@dataclass(frozen=True, slots=True)
class SonarPose:
    """Mounting pose of one sonar disc on the robot: x forward, y left (m), heading (rad)."""

    x: float
    y: float
    th: float


@dataclass(frozen=True)
class RobotProfile:
    """Parameters of one robot type (an ARIA parameter file plus the firmware settings we emulate).

    Field names follow ARIA's parameter keywords; units are the keyword's own (mm, mm/s, deg, ...)
    exactly as in a ``.p`` file, and SI properties (``*_m``, ``*_mps``, ``*_radps`` ...) convert them.
    The ``firmware_*`` fields are what the emulator reports in its CONFIG packet and uses for its
    motion model: they are plausible ARCOS settings, not factory values read from a robot.
    """

    subtype: str
    robot_class: str = "Pioneer"
    robot_radius: float = 250.0  # mm
    robot_diagonal: float = 120.0  # mm
    robot_width: float = 425.0  # mm
    robot_length: float = 511.0  # mm
    robot_length_front: float = 210.0  # mm
    robot_length_rear: float = 301.0  # mm
    holonomic: bool = True
    max_velocity: float = 2200.0  # mm/s, absolute
    max_rot_velocity: float = 500.0  # deg/s, absolute
    max_lat_velocity: float = 0.0  # mm/s
    has_move_command: bool = True
    request_io_packets: bool = False
    request_encoder_packets: bool = False
    switch_to_baud_rate: int = 38400
    angle_conv_factor: float = 0.001534  # rad per heading unit, as the file says (unused by the codec)
    dist_conv_factor: float = 1.0  # mm per position unit
    vel_conv_factor: float = 1.0  # mm/s per velocity unit
    range_conv_factor: float = 1.0  # mm per sonar unit
    diff_conv_factor: float = 0.0056  # (rad/s) per (mm/s) of half the wheel-speed difference
    vel2_divisor: float = 20.0  # mm/s per VEL2 unit
    gyro_scaler: float = 1.626
    table_sensing_ir: bool = False
    new_table_sensing_ir: bool = False
    front_bumpers: bool = False
    num_front_bumpers: int = 5
    rear_bumpers: bool = False
    num_rear_bumpers: int = 5
    ir_num: int = 0
    settable_vel_maxes: bool = True
    settable_accs_decs: bool = True
    trans_vel_max: float = 0.0  # mm/s; 0 = use the robot's CONFIG
    rot_vel_max: float = 0.0  # deg/s
    trans_accel: float = 0.0  # mm/s^2
    trans_decel: float = 0.0
    rot_accel: float = 0.0  # deg/s^2
    rot_decel: float = 0.0
    has_lat_vel: bool = False
    sonar_num: int = 0
    sonars: tuple[SonarPose, ...] = ()
    # --- firmware settings (emulator CONFIG packet and motion model) ---
    firmware_trans_vel_top: int = 2200  # mm/s
    firmware_rot_vel_top: int = 360  # deg/s
    firmware_trans_accel_top: int = 1000  # mm/s^2
    firmware_rot_accel_top: int = 300  # deg/s^2
    firmware_trans_vel_max: int = 750  # mm/s
    firmware_rot_vel_max: int = 100  # deg/s
    firmware_trans_accel: int = 300  # mm/s^2
    firmware_trans_decel: int = 300
    firmware_rot_accel: int = 100  # deg/s^2
    firmware_rot_decel: int = 100
    firmware_sip_cycle_ms: int = 100
    firmware_watchdog_ms: int = 2000
    #: distance between the wheel contact points (mm); 0 = derive from DiffConvFactor
    wheel_base: float = 0.0
    source: str = "built-in"
    extra: dict[str, str] = field(default_factory=dict, compare=False, repr=False)

    # --- SI views ---
    @property
    def wheel_base_m(self) -> float:
        """Track width (m). ARIA's DiffConvFactor gives omega = (vr - vl) / 2 * DiffConvFactor, i.e. a
        track of 2 / DiffConvFactor mm, used when the profile names no wheel base."""
        mm = self.wheel_base if self.wheel_base > 0 else 2.0 / self.diff_conv_factor
        return mm / 1000.0

    @property
    def radius_m(self) -> float:
        return self.robot_radius / 1000.0

    @property
    def max_velocity_mps(self) -> float:
        return self.max_velocity / 1000.0

    @property
    def max_rot_velocity_radps(self) -> float:
        return math.radians(self.max_rot_velocity)

    @property
    def sip_cycle_s(self) -> float:
        return self.firmware_sip_cycle_ms / 1000.0

    @property
    def watchdog_s(self) -> float:
        return self.firmware_watchdog_ms / 1000.0

    @property
    def position_unit_m(self) -> float:
        """Metres per X/Y unit in a SIP."""
        return self.dist_conv_factor / 1000.0

    @property
    def velocity_unit_mps(self) -> float:
        """m/s per wheel-velocity unit in a SIP."""
        return self.vel_conv_factor / 1000.0

    @property
    def range_unit_m(self) -> float:
        """Metres per sonar range unit."""
        return self.range_conv_factor / 1000.0
