"""An agent's safety layer (:mod:`rhlf.avoidance.safety`) on its robot's own sonar ring and its team's postures.

Each cycle :meth:`AgentGuard.adjust` takes the controller's command, the robot's latest sonar ranges (from the
SIPs), its own pose estimate and the teammates' positions (its leaders' postures and the server's
``neighbours``, every teammate within :data:`NEIGHBOUR_RADIUS_M`; extrapolated to the cycle), and returns the
command the robot is sent. Every episode in which the layer acted goes to the agent's events (and the log) as
one line: when, how far it slowed the robot, how much it turned it. :meth:`AgentGuard.room` is the robot's room
report for its postures (``room``: [free width m or null when a side is open, blocked]), from which the group
server switches the team to its column in narrow passages (:mod:`rhlf.formation.narrow`).
"""
from __future__ import annotations

import logging
import math
from typing import Callable, Iterable

from rhlf.avoidance.ring import teammates_in_frame
from rhlf.avoidance.safety import Avoidance, Episode, SafetyLayer, SafetySettings
from rhlf.control.geometry import Pose
from rhlf.control.law import Limits

from .bodies import body_of
from .team_state import TeamView

log = logging.getLogger(__name__)

#: The teammates a robot's layer must know (m between centres): every one whose body its sonar can reach (5 m
#: range, discs up to 0.25 m off the centre, a teammate's 0.25 m radius). The group server sends each robot
#: those (``neighbours``), so what an agent receives is bounded by how many fit around it, not by the team.
NEIGHBOUR_RADIUS_M = 5.5


class AgentGuard:
    """One robot's safety layer with its body and ring from ``profile`` and its deceleration from ``limits``."""

    def __init__(self, name: str, profile, limits: Limits, event: Callable[[str], None],
                 settings: SafetySettings | None = None) -> None:
        self.name = name
        self.layer = SafetyLayer(body_of(profile), settings or SafetySettings(decel_mps2=limits.a_max),
                                 on_episode=self._episode)
        self._event = event
        self._readings: list[float | None] = [None] * len(self.layer.body.ring)

    def _episode(self, ep: Episode) -> None:
        self._event(ep.describe())

    def adjust(self, t: float, own: Pose, sonar, v: float, w: float, views: Iterable[TeamView],
               goal: tuple[float, float] | None = None) -> tuple[float, float]:
        """The command (v m/s, w rad/s) after the layer at team time t (s); ``sonar`` the SIP's ranges (m per
        sonar number, None: not read; None altogether: keep the last), ``views`` what the agent knows of its
        teammates (their fresh postures count; a later view's wins), ``goal`` the desired posture's world
        position (m) if any."""
        if sonar is not None:
            n = len(self._readings)
            self._readings = [sonar[i] if i < len(sonar) else None for i in range(n)]
        mates = {}
        for view in views:
            mates.update(view.fresh_states_at(t))
        others = [st.pose for r, st in mates.items() if r != self.name]
        goal_in = teammates_in_frame(own, [Pose(goal[0], goal[1], 0.0)])[0] if goal is not None else None
        a = self.layer.apply(t, v, w, self._readings, teammates_in_frame(own, others), goal_in)
        if a.acted and (self.layer.last_logged is None or t - self.layer.last_logged >= 1.0):
            self.layer.last_logged = t
            log.info("%s: avoidance at %.1f s: speed x%.2f (gap %.2f m, stop distance %.2f m), turn %+.0f deg/s",
                     self.name, t, a.scale, a.gap_m, a.stop_m, math.degrees(a.deflect_radps))
        return a.v, a.w

    def room(self) -> list:
        """The posture's ``room`` field: [free width (m) or None when a side is open, blocked by obstacles]."""
        a: Avoidance | None = self.layer.last
        if a is None:
            return [None, False]
        return [a.width_m if math.isfinite(a.width_m) else None, a.blocked]

    def close(self) -> None:
        """End the open episode (it goes to the events)."""
        self.layer.close_episode()


__all__ = ["AgentGuard", "NEIGHBOUR_RADIUS_M"]
