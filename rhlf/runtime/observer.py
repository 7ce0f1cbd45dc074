"""What a run tells an observer (a recorder, :mod:`rhlf.recording`): the interface the agent calls.

A :class:`RunObserver` is handed to :class:`~rhlf.runtime.agent.RobotAgent` (``observer=``). Its methods are
called from the agent's control cycle and bus thread, so they must return at once (queue, never wait for I/O)
and never raise. Times are team time (s). The base class does nothing; a recorder overrides what it needs.
"""
from __future__ import annotations


class RunObserver:
    """Hooks of one process's run (see the module docstring); every method is optional."""

    def cycle(self, agent, t_team: float, sip, estimate, decision, row: dict | None) -> None:
        """After each control cycle: the agent, the SIP (or the prediction standing in for a lost one), the
        estimator's :class:`~rhlf.estimation.estimator.PoseEstimate` (None before initialisation), the core's
        :class:`~rhlf.runtime.cores.Decision`, and the run log's row (None before the start)."""

    def fix(self, agent, t_team: float, body: dict, sender: str, outcome) -> None:
        """A camera fix for this agent's robot and what the estimator did with it (``FixOutcome``)."""

    def event(self, agent, t_team: float, text: str) -> None:
        """An agent's event (state changes, start, stop, resume, ...)."""
