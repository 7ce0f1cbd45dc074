"""The group server (the paper's workstation): camera fixes in; postures, the formation and commands out.

It keeps the latest posture and state of every robot (the paper's shared memory, here behind one lock),
and on each :meth:`GroupServer.step` (every control period, from the lock-step driver or from its own
thread in real time):

* forwards the camera fixes that have arrived (emulated camera, UDP receiver, or anything calling
  :meth:`GroupServer.add_fix`) as ``fix`` messages for the robots' estimators;
* publishes the formation schedule (at start, at once when it changes, and again every ``formation_period_s``
  for an agent that joins late; rarely, as the schedule's size grows with the team);
* once every robot has reported a posture (every estimator initialised by the camera: the paper's "posture
  initialisation"), sends ``start`` with the team time at which schedule time 0 falls;
* publishes a ``team`` snapshot: every robot's posture and the robots that are lost;
* with ``neighbour_radius_m`` (the agents run the safety layer), sends each robot its ``neighbours``: the
  teammates near it but its leaders, so that no agent subscribes to every robot's postures;
* reports a robot *lost* when no posture of it arrived for ``lost_after_s`` (logged once, kept in
  :attr:`GroupServer.lost_events`), and *back* when postures return;
* stops the whole group (``stop`` to everyone) when the group leader stops, exits or loses its link, when a
  robot asks for it (``team_stop``: a low battery), or on :meth:`stop_group`.

Liveness and safety (README's runtime section, ``hardware.md``): every step that is due (on a grid of
``heartbeat_period_s``, at most 0.2 s, with half a period's tolerance: a loop stepping at the period sends one
in every step however its wake-ups vary) starts with a ``heartbeat`` carrying the server's *epoch*, a random
id chosen when the server starts, addressed to each robot with the echo of its agent's latest ``clock`` message (the agents measure
their clock offset from it). Every command carries the epoch. The start waits until every agent's ``preflight`` report passes and
agrees with the server's configuration hash and code version (:meth:`preflight_problems`); a server that
finds the team already started and holding (a restart) never starts it again: only :meth:`resume` moves it,
with the schedule's origin shifted so that the schedule continues where the team paused. With a
narrow-passage switch the server publishes its schedule (and starts) only once every follower's ``status``
has said which schedule it runs, and continues the newest that its switch explains: restarted mid-valley,
the team stays in its column and goes back to its formation when the robots report room, as before.
"""
from __future__ import annotations

import logging
import math
import secrets
import socket
import threading
from dataclasses import dataclass
from typing import Callable, Iterable

from rhlf.formation.graph import FormationError, Schedule
from rhlf.formation.narrow import NarrowWatch, room_reports

from .bus import TeamBus
from .bus_keys import leaders_over, server_interest
from .messages import Message, MessageError, authorised, fix_body, neighbours_body
from .schedule_msg import schedule_from_entries, schedule_to_dict
from .team_state import DOWN_STATES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Fix:
    """A camera fix: robot, image time (s), position (m), heading (rad, None if unknown), noise (m, rad)."""

    robot: str
    t_image: float
    x: float
    y: float
    theta: float | None
    std_m: float | None = None
    std_rad: float | None = None


class GroupServer:
    """The team's server (see the module docstring). ``now`` is the team clock (s)."""

    def __init__(self, server_id: str, bus: TeamBus, schedule: Schedule, now: Callable[[], float],
                 lost_after_s: float = 2.0, formation_period_s: float = 5.0,
                 camera_poll: Callable[[float], Iterable[Fix]] | None = None, start_delay_s: float = 0.0,
                 auto_start: bool = True, heartbeat_period_s: float = 0.1, epoch: str | None = None,
                 config_hash: str = "", code_version: str = "", preflight: bool = True,
                 camera_required: bool = False, camera_check: Callable[[], list[str]] | None = None,
                 mono: Callable[[], float] | None = None, camera_ids: tuple[str, ...] = (),
                 marker_window_s: float = 2.0, narrow: NarrowWatch | None = None,
                 neighbour_radius_m: float | None = None) -> None:
        """
        :param neighbour_radius_m: send each robot, every step once the team started, its teammates within this
            distance (m) but its leaders (``neighbours``: their latest postures, compact), for its safety layer
            to tell teammates' echoes from obstacles; None: none are sent (no robot runs the layer).
        :param narrow: switches the team to its column in narrow passages from the robots' room reports
            (their postures' ``room``; :mod:`rhlf.formation.narrow`); the new schedule goes out at once.
        :param mono: the server's monotonic clock (s) for arrival times and its own timers (default ``now``).
        :param epoch: this server's epoch (default: 16 random hex digits, new at every start).
        :param preflight: wait for every agent's passing ``preflight`` report before the start.
        :param camera_required: a camera is configured: the start also waits until every robot's marker
            was seen lately (a fix of it arrived within ``marker_window_s``, s of ``mono``).
        :param camera_ids: sender ids of camera workstations whose ``fix`` messages reach the agents directly
            (camera source ``vision``); their fixes count as markers seen.
        :param camera_check: optional, the camera's own preflight before the start (its calibration present:
            :class:`~rhlf.runtime.camera_preflight.CameraPreflight`): a list of problems, empty when it passes.
        """
        if not 0 < heartbeat_period_s <= 0.2:
            raise ValueError(f"heartbeat_period_s must be in (0, 0.2] s (at least 5 Hz), got {heartbeat_period_s}")
        self.id = server_id
        self.bus = bus
        self.schedule = schedule
        self.narrow = narrow
        self.now = now
        self.mono = mono or now
        self.lost_after_s = lost_after_s
        self.formation_period_s = formation_period_s
        self.camera_poll = camera_poll
        self.start_delay_s = start_delay_s
        self.auto_start = auto_start
        self.t0: float | None = None
        self.postures: dict[str, dict] = {}
        self.last_seen: dict[str, float] = {}
        self.states: dict[str, tuple[str, str]] = {}
        self.lost: set[str] = set()
        self.lost_events: list[tuple[float, str, str]] = []
        """(team time s, robot, what) for every robot lost or back, and group stops."""
        self.group_stopped: str | None = None
        self.fixes_sent = 0
        self.heartbeat_period_s = heartbeat_period_s
        self.epoch = epoch or secrets.token_hex(8)
        self.config_hash = config_hash
        self.code_version = code_version
        self.preflight = preflight
        self.camera_required = camera_required
        self.camera_check = camera_check
        self.camera_ids = tuple(camera_ids)
        self.machine = socket.gethostname()
        self.reports: dict[str, dict] = {}
        """Every robot's latest ``preflight`` report body."""
        self.status_bodies: dict[str, dict] = {}
        self.link_lost: dict[str, str] = {}
        """Robot -> why, for the robots whose agent's last status said its link to the robot is lost."""
        self.marker_window_s = marker_window_s
        self.marker_seen: dict[str, float] = {}
        """Robot -> when (s, ``mono``) the latest camera fix of it arrived."""
        self.neighbour_radius_m = neighbour_radius_m
        self._near_sent: dict[str, bool] = {}
        self._leaders: tuple[Schedule, dict[str, frozenset[str]]] | None = None
        self._reported_schedules: dict[str, list] = {}
        """Every follower's latest reported schedule entries (its ``status``)."""
        self._schedule_known = narrow is None
        """With a narrow-passage switch the schedule in force may differ from the configured one: it is
        published, and the team started, only once the followers' reports said which one the team runs."""
        self._echo: dict[str, list[float]] = {}
        self._paused_at: float | None = None
        self._hold_announced = False
        self._heartbeat_due: float | None = None
        """When (s, ``mono``) the next heartbeat is due; None before the first."""
        self._fix_queue: list[Fix] = []
        self._seq = 0
        self._last_formation = -1e18
        self._formation_sent: tuple[Schedule, float | None] | None = None
        self._lock = threading.Lock()
        self._send_lock = threading.RLock()   # re-entered when an in-process delivery makes a reply
        bus.set_interest(server_interest(camera_fixes=bool(self.camera_ids)))
        bus.subscribe("posture", self._on_posture)
        bus.subscribe("status", self._on_status)
        bus.subscribe("clock", self._on_clock)
        bus.subscribe("preflight", self._on_preflight)
        if self.camera_ids:
            bus.subscribe("fix", self._on_camera_fix)
        log.info("server %s: epoch %s", server_id, self.epoch)

    # ------------------------------------------------------------------ input
    def _on_posture(self, msg: Message) -> None:
        why = authorised(msg, self.id)
        if why is not None:
            self.bus.reject(f"posture/{msg.sender}", f"server: {why}")
            return
        if msg.sender not in self.schedule.robots:
            self.bus.reject(f"posture/{msg.sender}", f"server: posture from {msg.sender!r}, not a robot of the team")
            return
        with self._lock:
            self.postures[msg.sender] = dict(msg.body)
            self.last_seen[msg.sender] = self.mono()
            self.states[msg.sender] = (msg.body["state"], self.states.get(msg.sender, ("", ""))[1])

    def _from_robot(self, msg: Message) -> bool:
        return authorised(msg, self.id) is None and msg.sender in self.schedule.robots

    def _on_status(self, msg: Message) -> None:
        if not self._from_robot(msg):
            return
        state, reason = msg.body["state"], msg.body.get("reason", "")
        with self._lock:
            self.states[msg.sender] = (state, reason)
            self.status_bodies[msg.sender] = dict(msg.body)
            if "schedule" in msg.body and msg.sender in self.schedule.followers:
                self._reported_schedules[msg.sender] = list(msg.body["schedule"])
            was_lost = self.link_lost.pop(msg.sender, None) is not None
            if state == "link_lost":
                self.link_lost[msg.sender] = reason
        if was_lost != (state == "link_lost"):      # the operator's resume waits for the link
            log.warning("server: %s %s", msg.sender, f"lost the link to its robot: {reason}" if state == "link_lost"
                        else f"has the link to its robot back ({state}: {reason})")

    def _on_clock(self, msg: Message) -> None:
        if self._from_robot(msg):
            t2 = self.now()
            with self._lock:
                self._echo[msg.sender] = [msg.t, t2]

    def _on_camera_fix(self, msg: Message) -> None:
        if msg.sender in self.camera_ids and msg.body["robot"] in self.schedule.robots:
            with self._lock:
                self.marker_seen[msg.body["robot"]] = self.mono()

    def _on_preflight(self, msg: Message) -> None:
        if self._from_robot(msg):
            with self._lock:
                self.reports[msg.sender] = dict(msg.body)

    def add_fix(self, fix: Fix) -> None:
        """Queue a camera fix (from any thread) to be sent on the next step."""
        with self._lock:
            self._fix_queue.append(fix)

    # ------------------------------------------------------------------ output
    def _send(self, kind: str, body: dict) -> None:
        with self._send_lock:    # commands come from the operator's thread too: one sequence, in order
            self._seq += 1
            try:
                self.bus.publish(Message(kind, self.id, self._seq, self.now(), body))
            except MessageError as exc:
                log.warning("server: %s message not sent: %s", kind, exc)

    def command(self, action: str, target: str = "*", **fields) -> None:
        """Send a command (``start``, ``stop``, ``resume``, ``teleop`` with v m/s and w rad/s, ``shutdown``)."""
        self._send("command", {"target": target, "action": action, "epoch": self.epoch, **fields})

    def teleop(self, v: float, w: float = 0.0) -> None:
        """One sample of the group leader's teleoperation stream (v m/s, w rad/s), sent now and never repeated:
        the stream's source (a joystick, a program) must send samples at 5 Hz or more, or the leader's dead-man
        stops it (``teleop_timeout_s``)."""
        if self.group_stopped is None:
            self.command("teleop", self.schedule.group_leader, v=float(v), w=float(w))

    def stop_group(self, reason: str) -> None:
        """Stop every robot (the leader first); kept in :attr:`group_stopped`. The schedule pauses."""
        now = self.now()
        if self.group_stopped is None:
            self.group_stopped = reason
            self.lost_events.append((now, "*", f"group stopped: {reason}"))
            log.warning("server: stopping the group: %s", reason)
            if self.t0 is not None and self._paused_at is None:
                self._paused_at = max(now - self.t0, 0.0)
        self.command("stop", self.schedule.group_leader)
        self.command("stop", "*")

    def paused_at(self) -> float | None:
        """Schedule time (s) at which the team paused: the group leader's report, else the earliest robot's,
        else the server's own stop; None when the team has not started or is not paused, and while the group
        leader reports that it runs and is not lost (a resume then rejoins the held robots to its schedule)."""
        with self._lock:
            reported = {r: b["paused_at"] for r, b in self.status_bodies.items() if b.get("paused_at") is not None}
            lead = self.status_bodies.get(self.schedule.group_leader, {})
        if self.schedule.group_leader in reported:
            return reported[self.schedule.group_leader]
        if lead.get("state") == "running" and self.schedule.group_leader not in self.lost:
            return None                       # the leader drives on: the held robots rejoin its schedule
        if reported:
            return min(reported.values())
        return self._paused_at

    def schedule_time(self) -> float | None:
        """The team's schedule time (s): None before the start; while the group leader is paused (a hold or a
        stop), the schedule time it paused at."""
        if self.t0 is None:
            return None
        with self._lock:
            lead = self.status_bodies.get(self.schedule.group_leader, {}).get("paused_at")
        return lead if lead is not None else self.now() - self.t0

    def _announce_hold(self) -> None:
        """Log once per pause, when the robots report it and a resume would be accepted, that the team holds,
        why, and that only a resume moves it."""
        with self._lock:
            reported = {r: b for r, b in sorted(self.status_bodies.items()) if b.get("paused_at") is not None}
        if not reported:
            self._hold_announced = self._hold_announced and self.paused_at() is not None
            return
        if self._hold_announced or self.link_lost or self.preflight_problems():
            return          # said once a resume can go (a restarted server first hears every agent's report)
        self._hold_announced = True
        why = "; ".join(f"{r} {b['state']}: {b['reason']}" for r, b in reported.items())
        paused = self.paused_at()
        if paused is None:
            log.warning("server: %s holding while the group leader drives (%s); 'resume' rejoins them to the "
                        "schedule", ", ".join(reported), why)
        else:
            log.warning("server: the team is holding at schedule time %.1f s (%s); 'resume' continues it",
                        paused, why)

    def resume(self) -> list[str]:
        """Resume every robot (the operator's ``resume``): the schedule's origin moves so that schedule time
        continues from where the team paused. Refused while :meth:`preflight_problems` finds any, or a robot's
        agent reports its link lost (it would ignore the resume); returns the reasons (empty when the resume
        was sent)."""
        with self._lock:
            links = [f"{r}: its agent's link to the robot is down ({why}): resume once the agent reports it back"
                     for r, why in sorted(self.link_lost.items())]
        problems = links + self.preflight_problems()
        if problems:
            for p in problems:
                log.warning("server: resume refused: %s", p)
            return problems
        paused = self.paused_at()
        fields = {}
        if paused is not None:
            self.t0 = self.now() - paused
            fields["t0"] = self.t0
            log.warning("server: resume at schedule time %.2f s", paused)
        self.group_stopped = None
        self._paused_at = None
        with self._lock:      # what the robots said before the resume is over (they report again)
            self.states = {r: st for r, st in self.states.items() if st[0] not in DOWN_STATES}
            self.status_bodies.clear()
        self.command("resume", "*", **fields)
        return []

    def preflight_problems(self) -> list[str]:
        """Why the run may not start yet: every agent's failed checks, a configuration or code differing from
        the server's; before the start also a robot whose marker the camera has not seen within
        ``marker_window_s`` and the camera's own problems (``camera_check``). Each names the machine (or the
        camera), the robot and the fix."""
        if not self.preflight:
            return []
        out: list[str] = []
        before_start = self.t0 is None
        now = self.mono()
        with self._lock:
            reports = dict(self.reports)
            seen = dict(self.marker_seen)
        for r in self.schedule.robots:
            if self.camera_required and before_start:
                out.extend(self._marker_problem(r, seen.get(r), now))
            rep = reports.get(r)
            if rep is None:
                out.append(f"{r}: no preflight report yet: start its agent (rhlf run CONFIG --role agent --robot {r})"
                           " on its machine, on the same bus")
                continue
            out.extend(rep.get("problems", []))
            where = f"{r} on {rep.get('machine') or '?'}"
            if rep.get("config_hash") != self.config_hash:
                out.append(f"{where}: its configuration file differs from the server's on {self.machine}: copy the "
                           f"server's file to {rep.get('machine') or 'that machine'}")
            if rep.get("code_version") != self.code_version:
                out.append(f"{where}: code version {rep.get('code_version')!r} differs from the server's "
                           f"{self.code_version!r}: install the same version on both machines")
        if self.camera_check is not None and before_start:
            out.extend(self.camera_check())
        if not self._schedule_known:
            with self._lock:
                silent = [r for r in self.schedule.followers if r not in self._reported_schedules]
            out.append(f"the schedule the team runs is not known yet: no status from {', '.join(silent)}")
        return out

    def _marker_problem(self, robot: str, seen_at: float | None, now: float) -> list[str]:
        """Robot's marker not seen by the camera within ``marker_window_s`` of ``now`` (s, ``mono``)."""
        if seen_at is not None and now - seen_at <= self.marker_window_s + 1e-9:
            return []
        cams = ", ".join(self.camera_ids) if self.camera_ids else f"the camera on {self.machine}"
        when = "yet" if seen_at is None else (f"for {now - seen_at:.1f} s (within {self.marker_window_s:g} s before "
                                              "the start)")
        return [f"{robot}: its marker not seen by {cams} {when}: put the robot in the camera's field of view with its "
                "marker uncovered"]

    def _heartbeat(self, now: float) -> None:
        """Send the heartbeats when due (``now``: s, ``mono``): on a grid of the period, a step within half a
        period of the due time sends. A loop stepping at the period wakes a little late by an amount that
        varies, so a step slightly less than a period after the previous one must still send (a strict
        period would skip it and leave a gap of two periods); a step more than half a period late moves the
        grid to it."""
        due, half = self._heartbeat_due, 0.5 * self.heartbeat_period_s
        if due is not None and now < due - half:
            return
        self._heartbeat_due = (now if due is None or now > due + half else due) + self.heartbeat_period_s
        with self._lock:
            echo = dict(self._echo)
        state = "waiting" if self.t0 is None else ("stopped" if self.group_stopped is not None else "running")
        for r in self.schedule.robots:     # one per robot, with its own echo: an agent's share stays one heartbeat
            self._send("heartbeat", {"target": r, "epoch": self.epoch, "state": state,
                                     "echo": {r: echo[r]} if r in echo else {},
                                     "config_hash": self.config_hash, "code_version": self.code_version})

    def step(self) -> None:
        """One server period (see the module docstring)."""
        now, mono = self.now(), self.mono()
        self._heartbeat(mono)
        if self.narrow is not None:
            self._narrow_step(now)
        fixes = list(self.camera_poll(now)) if self.camera_poll is not None else []
        with self._lock:
            fixes += self._fix_queue
            self._fix_queue = []
        for f in fixes:
            if f.robot in self.schedule.robots:
                self._send("fix", fix_body(f.robot, f.t_image, f.x, f.y, f.theta, f.std_m, f.std_rad))
                self.fixes_sent += 1
                with self._lock:
                    self.marker_seen[f.robot] = mono
        if not self._schedule_known:
            self._learn_schedule(now)
        in_force = (self.schedule, self.t0)
        if self._schedule_known and (self._formation_sent != in_force
                                     or now - self._last_formation >= self.formation_period_s - 1e-9):
            self._formation_sent = in_force
            self._send("formation", {"t0": self.t0 if self.t0 is not None else 0.0,
                                     "schedule": schedule_to_dict(self.schedule)})
            self._last_formation = now
        with self._lock:
            seen = dict(self.last_seen)
            postures = dict(self.postures)
            states = dict(self.states)
        if self.t0 is None and self.auto_start and all(r in seen for r in self.schedule.robots) \
                and self._schedule_known and self.paused_at() is None and not self.preflight_problems():
            self.start(now + self.start_delay_s)
        elif self.t0 is not None and now >= self.t0:
            # repeated, also while the group is stopped: a late or restarted agent learns the origin and holds,
            # so that the operator's one resume moves it with the others; while the team is paused, with the
            # schedule time it paused at, which the agent then reports as its own (a restarted group leader
            # must not make its rejoin time the team's pause point)
            paused = self.paused_at()
            self.command("start", t0=self.t0, **({"paused_at": paused} if paused is not None else {}))
        for r in self.schedule.robots:
            age = mono - seen[r] if r in seen else (now - self.t0 if self.t0 is not None else 0.0)
            if r not in self.lost and self.t0 is not None and age > self.lost_after_s:
                self.lost.add(r)
                self.lost_events.append((now, r, f"lost: no posture for {age:.1f} s"))
                log.warning("server: robot %s lost (no posture for %.1f s)", r, age)
            elif r in self.lost and age <= self.lost_after_s:
                self.lost.discard(r)
                self.lost_events.append((now, r, "back"))
                log.warning("server: robot %s back", r)
        gl = self.schedule.group_leader
        st = states.get(gl)
        if self.t0 is not None and self.group_stopped is None and (gl in self.lost or (st and st[0] in DOWN_STATES)):
            self.stop_group(f"group leader {gl} " + ("lost" if gl in self.lost else f"{st[0]}: {st[1]}"))
        with self._lock:
            asking = [(r, b.get("reason", "")) for r, b in self.status_bodies.items() if b.get("team_stop")]
        if asking and self.group_stopped is None:
            self.stop_group("; ".join(f"{r}: {why}" for r, why in asking))
        self._announce_hold()
        if self.neighbour_radius_m is not None and self.t0 is not None:
            self._send_neighbours(postures, seen, mono)
        ts = self.schedule_time()
        self._send("team", {"postures": postures, "lost": sorted(self.lost),
                            "formation": self.schedule.formation_at(max(ts, 0.0)).name if ts is not None else None})

    def _send_neighbours(self, postures: dict, seen: dict, mono: float) -> None:
        """To each robot, its teammates within ``neighbour_radius_m`` but its leaders (whose postures it hears
        itself), from their postures received within ``lost_after_s``; an empty list once when none is left."""
        if self._leaders is None or self._leaders[0] != self.schedule:
            self._leaders = (self.schedule,
                             {r: frozenset(leaders_over(self.schedule, r)) for r in self.schedule.robots})
        leaders = self._leaders[1]
        fresh = {r: b for r, b in postures.items() if mono - seen[r] <= self.lost_after_s}
        reach = self.neighbour_radius_m
        for r, b in fresh.items():
            near = {o: q for o, q in fresh.items() if o != r and o not in leaders.get(r, ())
                    and math.hypot(q["x"] - b["x"], q["y"] - b["y"]) <= reach}
            if near or self._near_sent.get(r):
                self._send("neighbours", neighbours_body(r, near))
            self._near_sent[r] = bool(near)

    def _learn_schedule(self, now: float) -> None:
        """Once every follower has reported the schedule it runs: continue the newest one the narrow-passage
        switch explains (a restarted server mid-valley keeps the team's column; a new team reports the
        configured schedule, which changes nothing)."""
        with self._lock:
            reported = dict(self._reported_schedules)
        if any(r not in reported for r in self.schedule.followers):
            return
        self._schedule_known = True
        forms = {e.formation.name: e.formation for e in self.narrow.base.entries}
        forms[self.narrow.column.name] = self.narrow.column
        runs = []
        for entries in reported.values():
            try:
                sched = schedule_from_entries(entries, forms)
            except FormationError:
                continue
            if self.narrow.explains(sched):
                runs.append(sched)
        if not runs:
            log.warning("server: no follower reports a schedule of this server's configuration: "
                        "keeping the configured one")
            return
        newest = max(runs, key=lambda sc: (sc.entries[-1].t, len(sc.entries)))
        if newest != self.schedule:
            self.narrow.adopt(newest)
            self.schedule = newest
            name = newest.entries[-1].formation.name
            log.warning("server: the team runs formation %s since schedule time %.1f s (the agents' reports): "
                        "continuing from it", name, newest.entries[-1].t)
            self.lost_events.append((now, "*", f"formation {name} continued from the agents' reports"))

    def _narrow_step(self, now: float) -> None:
        """Feed the robots' room reports to the narrow-passage switch (a new schedule goes out in this step)."""
        ts = self.schedule_time()
        if ts is None or ts < 0.0 or self.group_stopped is not None or not self._schedule_known:
            return
        with self._lock:
            reports = room_reports(self.postures)
        new = self.narrow.update(ts, reports)
        if new is not None:
            self.schedule = new
            name = new.entries[-1].formation.name
            log.warning("server: room reports: the team switches to formation %s at schedule time %.1f s", name, ts)
            self.lost_events.append((now, "*", f"formation {name} from the robots' room reports"))

    def waiting_for(self) -> list[str]:
        """The robots of the schedule not heard from yet (the automatic start waits for every one, and for
        :meth:`preflight_problems` to be none)."""
        with self._lock:
            return [r for r in self.schedule.robots if r not in self.last_seen]

    def start(self, t0: float) -> None:
        """Start the schedule: schedule time 0 is team time ``t0`` (s)."""
        self.t0 = t0
        log.info("server: start, schedule time 0 at %.2f s", t0)
        self.command("start", t0=t0)
