"""Robot bodies and sonar rings for the safety layer, from the robots' profiles (``aria_link.profiles``)."""
from __future__ import annotations

from typing import Mapping

from aria_link.profiles import RobotProfile, load_profile

from rhlf.avoidance.ring import Body, Transducer
from rhlf.avoidance.safety import SafetySettings
from rhlf.formation.scenario import Scenario

from .assembly import scenario_profile
from .limits import robot_limits


def body_of(profile: RobotProfile | str) -> Body:
    """The round body (the profile's radius, m) and sonar ring of a profile or a built-in profile name."""
    p = profile if isinstance(profile, RobotProfile) else load_profile(profile)
    ring = tuple(Transducer(s.x, s.y, s.th) for s in p.sonars)
    return Body(p.radius_m, ring)


def scenario_bodies(scenario: Scenario, profiles: Mapping[str, str] | None = None) -> dict[str, Body]:
    """Every robot's body: ``profiles`` first, then the scenario's, then the default (AmigoBot leader, P3-DX)."""
    profiles = profiles or {}
    return {r: body_of(scenario_profile(scenario, r, profiles.get(r))) for r in scenario.robots}


def safety_settings(profile: RobotProfile | str, config=None) -> SafetySettings:
    """The layer's settings with the robot's own deceleration limit (m/s², from its profile and CONFIG)."""
    p = profile if isinstance(profile, RobotProfile) else load_profile(profile)
    return SafetySettings(decel_mps2=robot_limits(p, config).a_max)


__all__ = ["body_of", "safety_settings", "scenario_bodies"]
