"""Every way out of a real-time run stops the robots: SIGINT, SIGTERM, SIGHUP and SIGQUIT sent to a real
``rhlf run`` process (every role) stop its robots (zero velocity, motors off, CLOSE) before it exits with
128 + the signal's number; an exception in a control cycle closes that robot; a robot connected before a later
start-up step fails is closed too. The robots are a TCP emulator in this process (real time), so the test sees
what each robot received."""
from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

import pytest

from aria_link.client import Robot
from aria_link.emulator import Emulator, RobotSpec

from test_client_helpers import wait_until

pytestmark = pytest.mark.realtime      # real processes, real-time TCP emulator

POSES = {"R1": (0.5, 1.5, 0.0), "R2": (0.0, 2.5, -1.5707963), "R3": (0.5, 0.0, 1.5707963)}
PROFILES = {"R1": "amigo-sh", "R2": "p3dx-sh", "R3": "p3dx-sh"}


@contextmanager
def tcp_robots(profiles: dict | None = None):
    """The lab's three robots on TCP ports of an emulator running in real time here (``profiles``: the
    emulated robots' profiles by name, default :data:`PROFILES`)."""
    profiles = {**PROFILES, **(profiles or {})}
    emu = Emulator([RobotSpec(profiles[n], name=n, pose=p) for n, p in POSES.items()], "tcp", tcp_port=0)
    try:
        yield emu
    finally:
        emu.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lab_config(tmp_path: Path, emu: Emulator, bus: str, extra: str = "") -> Path:
    """A lab configuration for ``emu``'s robots (camera none; ``bus``: inprocess or zenoh on a free port;
    ``extra``: more TOML at the end)."""
    port = _free_port()
    robots = "".join(f'[robots.{n}]\nport = "{emu.urls[n]}"\nprofile = "{PROFILES[n]}"\n' for n in POSES)
    bus_table = (f'backend = "zenoh"\nlisten = ["tcp/127.0.0.1:{port}"]\nconnect = ["tcp/127.0.0.1:{port}"]\n'
                 if bus == "zenoh" else 'backend = "inprocess"\n')
    cfg = tmp_path / "lab.toml"
    cfg.write_text(f'[team]\nname = "sig{os.getpid()}"\nclock = "real"\nlog_dir = "{tmp_path / "logs"}"\n'
                   f'[scenario]\nfile = "switch"\ngains = "paper"\n[camera]\nsource = "none"\n'
                   f'[bus]\n{bus_table}{robots}{extra}')
    return cfg


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _default_signals() -> None:
    # a test run started in the background has SIGINT/SIGHUP ignored, and a child would inherit that (and
    # rightly leave an ignored signal ignored); the program under test is started from a terminal
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGTERM, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_DFL)


def start_run(cfg: Path, tmp_path: Path, *role: str) -> subprocess.Popen:
    tag = "-".join(role) or "all"
    err = open(tmp_path / f"{tag}.err", "w")
    cmd = [sys.executable, "-m", "aria_tools.rhlf_cli", "run", str(cfg), "--duration", "120", *role]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                            preexec_fn=_default_signals, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    proc.err_path = tmp_path / f"{tag}.err"
    err.close()
    return proc


def stderr_of(proc) -> str:
    return proc.err_path.read_text()


def closed_by_client(robot) -> bool:
    """The robot was stopped and closed by its client (ENABLE 0 then CLOSE), not by the watchdog."""
    names = [(c.name, c.arg) for c in robot.commands]
    return ("ENABLE", 0) in names and names[-1][0] == "CLOSE" and robot.firmware.state == "closed" \
        and not robot.body.enabled and robot.firmware.stats.watchdog_trips == 0


def stop_with(proc, sig: int, robots: list, tmp_path: Path) -> str:
    """Send ``sig``; check the exit status and that every one of ``robots`` was stopped and closed; return
    the program's last line."""
    proc.send_signal(sig)
    try:
        rc = proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"no exit after {signal.Signals(sig).name}: {stderr_of(proc)[-2000:]}")
    err = stderr_of(proc)
    assert rc == 128 + sig, err[-2000:]
    for r in robots:
        assert wait_until(lambda: closed_by_client(r), 10), (r.name, [c.name for c in r.commands[-5:]])
        assert wait_until(lambda: r.true_velocity == (0.0, 0.0), 10), r.name
    return err.strip().splitlines()[-1]


def driving(robot) -> bool:
    return abs(robot.true_velocity[0]) > 0.05


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT],
                         ids=lambda s: signal.Signals(s).name)
def test_each_signal_stops_every_robot_of_a_whole_team_process(tmp_path, sig):
    with tcp_robots() as emu:
        proc = start_run(lab_config(tmp_path, emu, "inprocess"), tmp_path)
        try:
            assert wait_until(lambda: driving(emu["R1"]) or proc.poll() is not None, 90), "the leader drives"
            assert proc.poll() is None, stderr_of(proc)[-2000:]
            last = stop_with(proc, sig, emu.robots, tmp_path)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert last == (f"rhlf run: stopped by {signal.Signals(sig).name}: R1, R2, R3 stopped (zero velocity, "
                    f"motors off, connection closed)")


def test_signals_stop_each_process_of_the_lab_layout(tmp_path):
    """Server and one agent per robot, each its own process on the Zenoh bus: a signal to an agent stops its
    own robot, whatever the others do; a signal to the server tells the rest to stop."""
    pytest.importorskip("zenoh", reason="the lab layout's bus is Zenoh (the 'team' extra)")
    with tcp_robots() as emu:
        cfg = lab_config(tmp_path, emu, "zenoh")
        server = start_run(cfg, tmp_path, "--role", "server")
        # the agents connect to the server's listener: start them once it listens (hardware.md's order)
        port = int(re.search(r'listen = \["tcp/127\.0\.0\.1:(\d+)"\]', cfg.read_text()).group(1))
        assert wait_until(lambda: _listening(port) or server.poll() is not None, 60), "the server listens"
        agents = {n: start_run(cfg, tmp_path, "--role", "agent", "--robot", n) for n in POSES}
        procs = [server, *agents.values()]
        try:
            assert wait_until(lambda: driving(emu["R1"]) or any(p.poll() is not None for p in procs), 120)
            assert all(p.poll() is None for p in procs), [stderr_of(p)[-1000:] for p in procs]
            for name, sig in (("R2", signal.SIGHUP), ("R1", signal.SIGTERM), ("R3", signal.SIGQUIT)):
                assert emu[name].firmware.state == "open"
                last = stop_with(agents[name], sig, [emu[name]], tmp_path)
                assert last == (f"rhlf run: stopped by {signal.Signals(sig).name}: {name} stopped (zero velocity, "
                                f"motors off, connection closed)")
            assert emu["R3"].firmware.state == "closed"
            last = stop_with(server, signal.SIGINT, [], tmp_path)
            assert last == "rhlf run: stopped by SIGINT: the group server told every robot to stop"
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()


# ------------------------------------------------------------------ in-process failures

def _agent(emu: Emulator, name: str, core, control_in_reader: bool):
    from rhlf.runtime.agent import AgentSettings, RobotAgent
    from rhlf.runtime.bus import InProcessBus, InProcessHub

    robot = Robot.connect(emu.urls[name], handle_signals=False, name=name)
    settings = AgentSettings(control_in_reader=control_in_reader)
    return RobotAgent(name, robot, InProcessBus(InProcessHub()), core, settings)


@pytest.mark.parametrize("in_reader", [True, False], ids=["reader-thread", "control-thread"])
def test_an_exception_in_a_control_cycle_stops_and_closes_that_robot(in_reader):
    from rhlf.control.law import Limits
    from rhlf.formation.leader import LeaderProgram, Segment
    from rhlf.runtime.cores import LeaderCore

    class Faulty(LeaderCore):
        """Drives straight on, then a bug on the 15th cycle after the start."""
        calls = 0

        def decide(self, t, v, w, mono=None):
            if self.t0 is not None:
                Faulty.calls += 1
                if Faulty.calls == 15:
                    raise ZeroDivisionError("injected bug")
            return super().decide(t, v, w, mono)

    with tcp_robots() as emu:
        core = Faulty("R1", LeaderProgram((Segment(0.0, 100.0, 0.2, 0.0),)), Limits(v_max=0.3))
        agent = _agent(emu, "R1", core, in_reader)
        core.t0 = agent.robot.clock.now()
        try:
            assert wait_until(lambda: agent.closed, 30), "the agent closed itself"
        finally:
            agent.close()
        assert isinstance(agent.error, ZeroDivisionError)
        assert agent.state == "exited" and "injected bug" in agent.reason
        assert any(abs(c.arg or 0) > 0 for c in emu["R1"].commands if c.name == "VEL"), "it drove first"
        assert wait_until(lambda: closed_by_client(emu["R1"]), 10)
        assert wait_until(lambda: emu["R1"].true_velocity == (0.0, 0.0), 10)


@pytest.mark.parametrize("step", ["core", "bus"])
def test_a_robot_connected_before_a_failing_startup_step_is_closed(tmp_path, monkeypatch, step):
    from rhlf.runtime import lab
    from rhlf.runtime.config import load_lab_config

    def broken(*args, **kwargs):
        raise RuntimeError(f"injected {step} failure")

    if step == "core":
        real = lab.make_core
        monkeypatch.setattr(lab, "make_core", lambda name, *a, **k: broken() if name == "R2" else real(name, *a, **k))
    else:
        real_factory = lab.bus_factory

        def factory(cfg, hub=None):
            make = real_factory(cfg, hub)
            return lambda name: broken() if name == "R2" else make(name)
        monkeypatch.setattr(lab, "bus_factory", factory)
    with tcp_robots() as emu:
        cfg = load_lab_config(lab_config(tmp_path, emu, "inprocess"))
        with pytest.raises(RuntimeError, match=f"injected {step} failure"):
            lab.run_lab(cfg, "all", duration_s=5.0, stop=threading.Event())
        for name in ("R1", "R2"):      # R1 had its agent, R2 was connected when its start-up failed
            assert wait_until(lambda: emu[name].firmware.state == "closed" and not emu[name].body.enabled, 10), name
        assert emu["R3"].firmware.stats.opens == 0, "nothing after the failure was opened"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=lambda s: signal.Signals(s).name)
def test_a_signal_stops_the_demo_with_its_status(tmp_path, sig):
    import json

    err_path = tmp_path / "demo.err"
    with open(err_path, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "aria_tools.rhlf_cli", "demo", "--only", "A", "--no-plots",
                                 "--duration", "100000", "--out", str(tmp_path)], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=err, preexec_fn=_default_signals)
    try:
        assert wait_until(lambda: "t =  20.0" in err_path.read_text() or proc.poll() is not None, 120)
        proc.send_signal(sig)
        rc = proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = err_path.read_text()
    assert rc == 128 + sig, text[-2000:]
    assert text.strip().splitlines()[-1] == (f"rhlf demo: stopped by {signal.Signals(sig).name}; every robot "
                                             f"stopped; logs so far are in {tmp_path}")
    doc = json.loads((tmp_path / "summary.json").read_text())[0]
    assert doc["interrupted"] and doc["t_end"] >= 20.0


def test_the_runtime_takes_a_signal_over_from_the_client_that_connected_first():
    """A program's stop_signals block gets SIGTERM even when a robot client connected earlier installed its
    exit-on-signal handler (otherwise what the block does on a signal would depend on what ran before)."""
    from aria_link.client.safety import exit_on_signal
    from rhlf.runtime.signals import Interrupted, stop_signals

    before = signal.signal(signal.SIGTERM, exit_on_signal)
    try:
        with pytest.raises(Interrupted) as caught:
            with stop_signals():
                os.kill(os.getpid(), signal.SIGTERM)
                wait_until(lambda: False, 5.0)          # the handler raises here, at the next bytecode
        assert caught.value.signum == signal.SIGTERM
        assert signal.getsignal(signal.SIGTERM) is exit_on_signal, "the client's handler is back after the block"
    finally:
        signal.signal(signal.SIGTERM, before)
