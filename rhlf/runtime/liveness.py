"""The group server as one agent sees it: heartbeats, the server's epoch, replay protection and the clock offset.

Rules (summarised in README's runtime section; the stop guarantees are in ``hardware.md``):

* A heartbeat of the epoch in force refreshes the server's liveness; one whose sequence number is not newer
  than the last one's is dropped (old or replayed).
* A heartbeat of another epoch (a restarted server) is accepted only while the agent holds, and only with a
  time stamp within ``window_s`` of team time; from then on the agent follows the new epoch. The first
  epoch an agent hears is accepted the same way (a fresh agent does not move before its start).
* A command is accepted only from the epoch in force, with a sequence number newer than the last accepted
  command's and a time stamp within ``window_s`` of team time. A captured, correctly signed command sent
  again is therefore refused, with the reason.
* Silence is measured on the receiver's own monotonic clock from the arrival of the last accepted
  heartbeat, never from a remote time stamp.
* A check that finds a silence longer than ``timeout_s`` declares the server lost at once, unless the check
  itself ran late (:class:`SilenceCheck`): the receiving process was starved of CPU, and a heartbeat that
  came meanwhile may still wait for its bus callback. Then, if the stall explains the silence (without it the
  silence would be within the timeout) and lasted at most ``timeout_s``, the callbacks get ``grace_s``; a
  heartbeat arriving in it ends the silence, otherwise the first check after it declares the loss. A check
  more than ``timeout_s`` late (a suspended process) declares the loss at once, whatever the silence (the
  heartbeats it reads then are old ones, queued while it was stopped): the robot drove blind for longer than
  it may. For the same reason a heartbeat that arrives after a silence longer than ``timeout_s`` plus
  ``grace_s`` is a loss (the agent's check would have declared it, had it run: the agent was stopped in the
  middle of a cycle).
* Clock offset, NTP-style: the agent's ``clock`` message leaves at t1 (its clock) and reaches the server at
  t2; a heartbeat leaving at t3 echoes (t1, t2) and reaches the agent at t4. Then
  offset = ((t2 - t1) + (t3 - t4)) / 2 (server minus agent) and delay = (t4 - t1) - (t3 - t2); the offset's
  error is at most half the delay, so the estimate is the offset of the least-delay sample among the latest
  ``window`` ones (a jittery network then still gives the offset of its quickest exchange).
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Callable

from .messages import Message


@dataclass(frozen=True)
class OffsetSample:
    """One clock exchange: offset (s, server clock minus this clock) and round-trip delay (s)."""

    offset_s: float
    delay_s: float

    @property
    def bound_s(self) -> float:
        """How far (s) the true offset can be from ``offset_s``: half the round trip, whatever its asymmetry."""
        return self.delay_s / 2.0


class ClockOffset:
    """The clock offset to the server from clock exchanges (see the module docstring); thread-safe."""

    def __init__(self, window: int = 256, pending: int = 32) -> None:
        self._samples: deque[OffsetSample] = deque(maxlen=window)
        self._pending: deque[float] = deque(maxlen=pending)
        self._lock = threading.Lock()
        self.samples = 0
        """Exchanges completed so far."""

    def probe_sent(self, t1: float) -> None:
        """A ``clock`` message left at t1 (s, this clock)."""
        with self._lock:
            self._pending.append(t1)

    def reply(self, t1: float, t2: float, t3: float, t4: float) -> OffsetSample | None:
        """A heartbeat (sent t3, arrived t4) echoing the probe sent at t1 that reached the server at t2; None
        when t1 is not a pending probe of this agent (already used, too old, or not ours)."""
        with self._lock:
            if t1 not in self._pending:
                return None
            self._pending.remove(t1)
            delay = (t4 - t1) - (t3 - t2)
            if delay < 0.0:        # a clock stepped during the exchange: no information
                return None
            sample = OffsetSample(((t2 - t1) + (t3 - t4)) / 2.0, delay)
            self._samples.append(sample)
            self.samples += 1
            return sample

    def best(self) -> OffsetSample | None:
        """The least-delay sample of the window, or None before the first exchange."""
        with self._lock:
            return min(self._samples, key=lambda s: s.delay_s) if self._samples else None

    @property
    def offset_s(self) -> float:
        """The estimated offset (s, server minus this clock); 0 before the first exchange."""
        b = self.best()
        return b.offset_s if b is not None else 0.0


#: Grace (s) a late check gives the pending bus callbacks before it declares a silence (one control period).
GRACE_S = 0.1


class SilenceCheck:
    """Judges a silence (s since the last arrival, on the receiver's monotonic clock) against ``limit_s``, for
    a periodic check that may itself have run late (see the module docstring); not thread-safe (one checker).

    :param limit_s: the longest silence (s) that is not a loss.
    :param grace_s: how long (s) a late check waits for pending callbacks before it declares the silence.
    """

    def __init__(self, limit_s: float, grace_s: float = GRACE_S) -> None:
        self.limit_s = limit_s
        self.grace_s = grace_s
        self._grace_until: float | None = None

    def over(self, silence_s: float, now: float, late_s: float) -> bool:
        """True when the silence counts, for a check at ``now`` (s, monotonic) that ran ``late_s`` (s) after it
        was due (0: on time)."""
        if silence_s <= self.limit_s + 1e-9:
            self._grace_until = None
            return False
        if self._grace_until is None and 0.0 < late_s <= self.limit_s and silence_s - late_s <= self.limit_s:
            self._grace_until = now + self.grace_s
        return self._grace_until is None or now >= self._grace_until - 1e-9


class ServerWatch:
    """One agent's view of the group server's heartbeats and commands (see the module docstring).

    :param timeout_s: silence (s, ``mono``) after which the server counts as lost.
    :param window_s: how far (s) a new epoch's heartbeat or a command's stamp may be from team time.
    :param mono: the agent's monotonic clock (s) for arrival times.
    :param team_now: team time (s) at this agent: its shared clock corrected by the measured offset.
    :param grace_s: how long (s) a check that ran late waits for pending heartbeats (:class:`SilenceCheck`).
    """

    def __init__(self, timeout_s: float, window_s: float, mono: Callable[[], float],
                 team_now: Callable[[], float], grace_s: float = GRACE_S) -> None:
        self.timeout_s = timeout_s
        self.grace_s = grace_s
        self._silence = SilenceCheck(timeout_s, grace_s)
        self.window_s = window_s
        self.mono = mono
        self.team_now = team_now
        self.epoch: str | None = None
        self.heartbeats = 0
        self.server_state = ""
        self.last_body: dict = {}
        self._last_hb_seq = -1
        self._last_cmd_seq = -1
        self._arrival: float | None = None
        self._lock = threading.Lock()

    def _stamp_problem(self, msg: Message) -> str | None:
        skew = msg.t - self.team_now()
        if abs(skew) > self.window_s:
            return (f"its time stamp is {skew:+.2f} s from team time (window {self.window_s:g} s): "
                    f"replayed, or the clocks are not synchronised")
        return None

    def heartbeat(self, msg: Message, holding: bool) -> str | None:
        """Take a heartbeat arriving now; the reason it is refused, or None when accepted."""
        epoch = msg.body["epoch"]
        arrival = self.mono()
        with self._lock:
            if epoch == self.epoch:
                if msg.seq <= self._last_hb_seq:
                    return (f"heartbeat seq {msg.seq} not newer than {self._last_hb_seq} of epoch {epoch}: "
                            "old or replayed")
            else:
                if self.epoch is not None and not holding:
                    return (f"heartbeat of a new server epoch {epoch} while following epoch {self.epoch} and not "
                            f"holding: a new epoch is accepted only while holding")
                why = self._stamp_problem(msg)
                if why is not None:
                    return f"heartbeat of epoch {epoch} refused: {why}"
                self.epoch = epoch
                self._last_cmd_seq = -1
            self._last_hb_seq = msg.seq
            self._arrival = arrival
            self.heartbeats += 1
            self.server_state = msg.body["state"]
            self.last_body = dict(msg.body)
        return None

    def command(self, msg: Message) -> str | None:
        """Check a command (already authorised by sender); the reason it is refused, or None to obey it."""
        epoch = msg.body["epoch"]
        with self._lock:
            if self.epoch is None:
                return f"command of epoch {epoch} before any heartbeat was accepted"
            if epoch != self.epoch:
                return f"command of epoch {epoch}, but the server in force is epoch {self.epoch}"
            if msg.seq <= self._last_cmd_seq:
                return (f"{msg.body['action']} command seq {msg.seq} not newer than {self._last_cmd_seq} of epoch "
                        f"{epoch}: replayed or old")
            why = self._stamp_problem(msg)
            if why is not None:
                return f"{msg.body['action']} command refused: {why}"
            self._last_cmd_seq = msg.seq
        return None

    def silent_for(self) -> float | None:
        """Seconds (monotonic) since the last accepted heartbeat arrived; None before the first."""
        with self._lock:
            arrival = self._arrival
        return None if arrival is None else self.mono() - arrival

    def lost(self, late_s: float = 0.0) -> str | None:
        """Why the server counts as lost at this check (it was heard, then silent), else None; ``late_s``: how
        late (s, monotonic) the check itself ran (0: on time). A silence is judged by :class:`SilenceCheck`; a
        check more than ``timeout_s`` late is a loss whatever the silence: this agent itself was out of touch
        (suspended, or starved) for longer than it may be, and the heartbeats it now reads are old news."""
        s = self.silent_for()
        if s is None:
            return None
        limit = f"server_timeout_s {self.timeout_s:g} s"
        if late_s > self.timeout_s:
            return f"this agent ran {late_s:.2f} s late, suspended or starved of CPU ({limit})"
        if not self._silence.over(s, self.mono(), late_s):
            return None
        return f"no heartbeat from the group server for {s:.2f} s ({limit}" + (
            f"; this agent ran {late_s:.2f} s late)" if late_s > 0 else ")")

    def gap_lost(self) -> str | None:
        """Before a heartbeat arriving now is taken: why the silence it ends is a loss (longer than
        ``timeout_s`` plus ``grace_s``, which a check would have declared had it run), else None."""
        s = self.silent_for()
        if s is None or s <= self.timeout_s + self.grace_s:
            return None
        return f"no heartbeat from the group server for {s:.2f} s (server_timeout_s {self.timeout_s:g} s)"


__all__ = ["ClockOffset", "GRACE_S", "OffsetSample", "ServerWatch", "SilenceCheck"]
