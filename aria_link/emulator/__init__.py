"""An emulator of the robot's microcontroller (ARCOS firmware), for running everything without a robot.

The robot side of the protocol, built on the same codec as the client (:mod:`aria_link.protocol`):
bytes -> frames -> commands -> motion model -> records -> bytes. It never imports the client.

Modules, one job each:

=====================  =========================================================================
``firmware``           connection state machine, commands, SIP/CONFIG/ENCODER/IO packets, watchdog
``motion``             differential-drive model: velocity servos, MOVE/HEAD, exact arcs, slip/noise
``walls``              wall segments, sonar ray casting, collisions
``world``              robots + walls on one clock; ground truth; virtual-time stepping
``faults``             seeded drop/corrupt/dup/delay/stall/unplug, and the ``--faults`` spec
``channel``            the byte path endpoint <-> faults <-> firmware
``endpoints``          endpoint interface; in-process endpoint behind ``emu://NAME``
``pty_endpoint``       pseudo-terminal endpoint (``/dev/pts/N``)
``tcp_endpoint``       TCP endpoint (``socket://127.0.0.1:8101``)
``ioloop``             the one I/O thread (and real-time stepping)
``runner``             :class:`Emulator`: robots on endpoints, real or virtual time
``camera``             emulated ceiling camera (takes ``world.true_poses``)
=====================  =========================================================================

Importing this package registers pyserial's URL scheme ``emu://NAME``, so a client reaches an
in-process robot with ``serial.serial_for_url("emu://NAME")`` without importing anything from here.
"""
from __future__ import annotations

import serial as _serial

_HANDLERS = __name__ + ".urlhandler"
if _HANDLERS not in _serial.protocol_handler_packages:
    _serial.protocol_handler_packages.append(_HANDLERS)

from .channel import Channel, ChannelStats  # noqa: E402
from .endpoints import Endpoint, InProcessEndpoint, registered_names  # noqa: E402
from .faults import DirectionFaults, FaultSpec, FaultSpecError, Schedule  # noqa: E402
from .firmware import (  # noqa: E402
    PERSONALITIES, SIMULATOR_IDENTITY, SIP_PHASES, Firmware, FirmwareSettings, FirmwareStats, ReceivedCommand,
    sip_phases,
)
from .motion import DiffDrive, MotionLimits, MotionNoise  # noqa: E402
from .pty_endpoint import PtyEndpoint  # noqa: E402
from .runner import ENDPOINT_KINDS, AdvancingCalls, CycleResult, Emulator, RobotSpec  # noqa: E402
from .tcp_endpoint import DEFAULT_PORT, TcpEndpoint  # noqa: E402
from .sonar import NOISELESS, SonarModel, sonar_range  # noqa: E402
from .walls import Segment, Walls, rectangle  # noqa: E402
from .world import Contact, EmulatedRobot, World  # noqa: E402

__all__ = [
    "AdvancingCalls", "Channel", "Contact", "NOISELESS", "SonarModel", "sonar_range", "ChannelStats", "CycleResult", "DEFAULT_PORT", "DiffDrive", "DirectionFaults", "ENDPOINT_KINDS", "EmulatedRobot",
    "Emulator", "Endpoint", "FaultSpec", "FaultSpecError", "Firmware", "FirmwareSettings", "FirmwareStats",
    "InProcessEndpoint", "MotionLimits", "MotionNoise", "PERSONALITIES", "PtyEndpoint", "ReceivedCommand", "RobotSpec", "Schedule",
    "SIMULATOR_IDENTITY", "SIP_PHASES", "Segment", "TcpEndpoint", "Walls", "World", "rectangle", "registered_names", "sip_phases",
]
