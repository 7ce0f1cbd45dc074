"""Team assembly, written once: which profile each robot runs, its emulated robot, and the emulated ceiling
camera that feeds the group server its fixes.

Both ways of running a team build from here: :class:`~rhlf.runtime.emulated.EmulatedTeam` (virtual-time
lock-step) and :func:`~rhlf.runtime.lab.run_lab` (real time, one process or one per role).
"""
from __future__ import annotations

from typing import Callable, Mapping, Sequence

from aria_link.emulator import FirmwareSettings, RobotSpec, sip_phases
from aria_link.emulator.camera import CeilingCamera, FieldOfView, TruePoses
from aria_link.profiles import load_profile

from rhlf.formation.scenario import Scenario

from .server import Fix

#: The group leader's profile when none is chosen (an AmigoBot), and every follower's (a P3-DX).
LEADER_PROFILE = "amigo-sh"
FOLLOWER_PROFILE = "p3dx-sh"
#: The emulated camera sees the whole floor (m): every robot is in view wherever it drives.
WHOLE_FLOOR = FieldOfView(-100.0, 100.0, -100.0, 100.0)


def profile_of(name: str, group_leader: str, chosen: str | None = None) -> str:
    """Robot ``name``'s profile: ``chosen`` if given, else :data:`LEADER_PROFILE` for the group leader and
    :data:`FOLLOWER_PROFILE` for a follower."""
    return chosen or (LEADER_PROFILE if name == group_leader else FOLLOWER_PROFILE)


def scenario_profile(scenario: Scenario, name: str, chosen: str | None = None) -> str:
    """Robot ``name``'s profile: ``chosen`` if given, else the scenario's, else :func:`profile_of`'s default."""
    return profile_of(name, scenario.group_leader, chosen or scenario.profiles.get(name))


def emulated_robots(scenario: Scenario, names: Sequence[str], profiles: Mapping[str, str | None],
                    faults: Mapping[str, str], ports: Mapping[str, str] | None = None,
                    phases: str | None = None) -> list[RobotSpec]:
    """The emulator's robot for each of ``names``, at its scenario pose (m, rad), with its profile
    (:func:`scenario_profile`), its link faults and serial number ``EMU-<name>``.

    :param ports: robot name -> the emulated port's name (default: the robot's name).
    :param phases: None: every SIP cycle at phase 0; else ``spread`` or ``aligned``
        (:func:`aria_link.emulator.sip_phases`, over the shortest SIP cycle of the robots' profiles).
    """
    chosen = [scenario_profile(scenario, n, profiles.get(n)) for n in names]
    offsets = [0.0] * len(chosen)
    if phases is not None:
        loaded = [load_profile(p) for p in chosen]
        offsets = sip_phases(len(loaded), min(p.sip_cycle_s for p in loaded), phases)
        chosen = loaded
    specs = []
    for n, profile, phase in zip(names, chosen, offsets):
        pose = scenario.robots[n]
        specs.append(RobotSpec(profile, name=(ports or {}).get(n, n), pose=(pose.x, pose.y, pose.theta),
                               faults=faults.get(n),
                               settings=FirmwareSettings(sip_phase_s=phase, serial_number=f"EMU-{n}")))
    return specs


def emulated_camera(truth: Callable[[], TruePoses], clock: Callable[[], float], frame_rate_hz: float,
                    latency_s: float, noise_std_m: float, noise_std_rad: float, seed: int,
                    outlier_fraction: float = 0.0) -> CeilingCamera:
    """The emulated ceiling camera over the :data:`WHOLE_FLOOR` on the true poses ``truth()`` (Hz, s, m, rad)."""
    return CeilingCamera(truth, clock=clock, field_of_view=WHOLE_FLOOR, frame_rate_hz=frame_rate_hz,
                         latency_s=latency_s, noise_std_m=noise_std_m, noise_std_rad=noise_std_rad,
                         outlier_fraction=outlier_fraction, seed=seed)


def camera_poll(camera: CeilingCamera) -> Callable[[float], list[Fix]]:
    """The group server's ``camera_poll``: the camera's fixes delivered by time ``now`` (s), as server fixes."""
    def poll(now: float) -> list[Fix]:
        return [Fix(f.robot, f.t_image_s, f.x_m, f.y_m, f.theta_rad, f.std_m, f.std_rad) for f in camera.poll(now)]
    return poll


__all__ = ["FOLLOWER_PROFILE", "LEADER_PROFILE", "WHOLE_FLOOR", "camera_poll", "emulated_camera",
           "emulated_robots", "profile_of", "scenario_profile"]
