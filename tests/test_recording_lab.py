"""Recordings in the lab layout, in real time: the robots on a TCP emulator in this process, the group server, each
agent and the viewer separate processes on a loopback Zenoh bus. A WebSocket client subscribed to ``rhlf view``
receives every channel while the run goes on; ``rhlf collect`` merges the processes' recordings into one
time-ordered file."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("zenoh", reason="the lab layout needs the Zenoh bus (the 'team' extra)")
pytest.importorskip("mcap")
pytest.importorskip("foxglove")
pytest.importorskip("websockets.sync.client")

from aria_link.emulator import RobotSpec  # noqa: E402
from rhlf.recording import reader  # noqa: E402

from foxglove_client import FoxgloveClient  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from lab_setup import LabProcesses, column_scenario  # noqa: E402

pytestmark = [pytest.mark.realtime, pytest.mark.skipif(os.name != "posix", reason="needs POSIX signals")]

DURATION_S = 12.0         # the server repeats the formation every 5 s: twice while the viewer watches
SCENARIO = column_scenario([("R1", 1.0), ("R2", 0.0)], 60.0, 0.1)
#: What the viewer must serve while the team runs (every channel the bus feeds).
LIVE = {"/R1/pose", "/R2/pose", "/R1/estimate", "/R2/estimate", "/tf", "/scene", "/R1/state", "/R2/state",
        "/R1/clock", "/R2/clock", "/bus/heartbeat/server", "/bus/posture/R1", "/bus/posture/R2", "/bus/team/server",
        "/bus/command/server", "/bus/status/R2", "/bus/preflight/R1", "/bus/clock/R2", "/bus/formation/server"}
#: What the agents' telemetry feeds: the recording's own channels, live.
TELEMETRY = {"/R1/control", "/R2/control", "/R1/sip", "/R2/sip", "/R2/desired", "/bus/telemetry/R2"}
LIVE |= TELEMETRY


class Lab(LabProcesses):
    def __init__(self, tmp: Path) -> None:
        super().__init__(tmp, [RobotSpec("amigo-sh", name="R1", pose=(1.0, 0.0, 0.0)),
                               RobotSpec("p3dx-sh", name="R2", pose=(0.0, 0.0, 0.0))], SCENARIO, "rec",
                         log_dir=tmp / "logs")
        self.tmp = tmp
        self.out = tmp / "logs"


class LabClient(FoxgloveClient):
    """Also counts the ``/R2/control`` messages with tracking errors (numbers) and keeps the ids of the entities
    ``/scene`` drew."""

    def __init__(self, url: str) -> None:
        self.tracking = 0
        self.scene: set[str] = set()
        super().__init__(url)

    def on_message(self, topic: str, message: dict) -> None:
        if topic == "/R2/control" and all(isinstance(message.get(k), float) for k in ("e_x", "e_y", "e_theta", "k_x")):
            self.tracking += 1
        if topic == "/scene":
            self.scene.update(e["id"] for e in message["entities"])


@pytest.fixture(scope="module")
def lab_run(tmp_path_factory):
    lab = Lab(tmp_path_factory.mktemp("reclab"))
    client = None
    try:
        server = lab.start("run", str(lab.cfg), "--role", "server", "--duration", str(DURATION_S))
        lab.wait(lambda: server.poll() is not None or lab.listening(), 60, "the server's bus listening")
        viewer = lab.start("view", str(lab.cfg), "--port", "0")     # a client of the server's Zenoh router
        agents = [lab.start("run", str(lab.cfg), "--role", "agent", "--robot", r, "--duration", str(DURATION_S))
                  for r in ("R1", "R2")]
        lab.wait(lambda: re.search(r"live on ws://127\.0\.0\.1:(\d+)", lab.text(viewer)) or viewer.poll() is not None,
                 60, "the viewer serving")
        assert viewer.poll() is None, lab.text(viewer)
        port = int(re.search(r"live on ws://127\.0\.0\.1:(\d+)", lab.text(viewer)).group(1))
        client = LabClient(f"ws://127.0.0.1:{port}")
        lab.wait(lambda: (TELEMETRY <= set(client.received) and client.tracking >= 5
                          and "R2/desired" in client.scene) or any(a.poll() is not None for a in agents), 90,
                 "the agents' telemetry received")
        lab.live_client = {"schemas": dict(client.schemas), "last": dict(client.last), "tracking": client.tracking,
                           "scene": set(client.scene),
                           "running": all(a.poll() is None for a in agents)}
        lab.wait(lambda: LIVE <= set(client.received) or any(a.poll() is not None for a in agents), 90,
                 "every live channel received")
        live = dict(client.received)
        running = all(a.poll() is None for a in agents)
        try:
            lab.wait(lambda: all(p.poll() is not None for p in [server, *agents]), 60, "the run's end")
        except AssertionError:      # a loaded machine held the team (its schedule paused): stop it as an operator
            for p in [server, *agents]:
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            lab.wait(lambda: all(p.poll() is not None for p in [server, *agents]), 60, "the stop")
        codes = [p.returncode for p in [server, *agents]]
        yield lab, live, running, codes, client.decoded_ok
    finally:
        if client is not None:
            client.close()
        lab.close()


def test_a_websocket_client_of_rhlf_view_receives_every_channel_while_the_run_goes_on(lab_run):
    lab, live, running, codes, decoded_ok = lab_run
    missing = LIVE - set(live)
    assert not missing, f"channels not received live: {sorted(missing)}"
    assert running, "the channels arrived while the agents were still running"
    assert decoded_ok
    assert live["/R2/pose"] >= 5


def test_rhlf_view_serves_the_agents_telemetry_as_the_recordings_channels(lab_run):
    lab, *_ = lab_run
    got = lab.live_client
    assert got["running"] and got["tracking"] >= 5, "no /R2/control with tracking errors while the run went on"
    assert {"R1/body", "R2/body", "R2/desired"} <= got["scene"], "the floor view: bodies and the desired posture"
    from rhlf.recording.schemas import SCHEMAS
    jsonschema = pytest.importorskip("jsonschema")
    for topic, schema in (("/R2/control", "rhlf.Control"), ("/R2/sip", "rhlf.Sip"), ("/R1/control", "rhlf.Control")):
        assert got["schemas"][topic] == schema     # the recording's schema: a recording's layout works live
        jsonschema.validate(got["last"][topic], SCHEMAS[schema])
    control, sip = got["last"]["/R2/control"], got["last"]["/R2/sip"]
    assert control["role"] == "follower" and control["k_x"] > 0 and abs(control["e_x"]) < 1.0
    assert 10.0 < sip["battery"] < 15.0 and len(sip["sonar"]) >= 8


def test_every_process_wrote_its_recording(lab_run):
    lab, _, _, codes, _ = lab_run
    assert set(codes) <= {0, 128 + signal.SIGTERM}, [lab.text(p)[-2000:] for p in lab.procs[1:]]
    names = sorted(p.name for p in lab.out.glob("*.mcap"))
    assert names == ["rec_R1.mcap", "rec_R2.mcap", "rec_server.mcap"]
    r2 = reader.topics(lab.out / "rec_R2.mcap")
    assert r2["/R2/control"] >= 10 * DURATION_S * 0.8 and r2["/R2/link"] > r2["/R2/control"]
    assert reader.metadata(lab.out / "rec_R2.mcap")["run"]["process"] == "agent R2"
    server = reader.topics(lab.out / "rec_server.mcap")
    assert server["/bus/posture/R2"] >= 10 * DURATION_S * 0.8 and "/R2/control" not in server


def _collect(lab, *args):
    return subprocess.run([sys.executable, "-m", "aria_tools.rhlf_cli", "collect", str(lab.cfg), *args],
                          capture_output=True, text=True, timeout=300)


def test_rhlf_collect_merges_the_processes_recordings_into_one_time_ordered_file(lab_run):
    lab, *_ = lab_run
    merged = lab.tmp / "merged.mcap"
    done = _collect(lab, "--from", str(lab.out / "rec_server.mcap"), "--from", str(lab.out / "rec_R1.mcap"),
                    "--from", str(lab.out / "rec_R2.mcap"), "--out", str(merged))
    assert done.returncode == 0, done.stderr
    inputs = {n: reader.topics(lab.out / f"rec_{n}.mcap") for n in ("server", "R1", "R2")}
    got = reader.topics(merged)
    for topic in set().union(*inputs.values()):     # /tf, /scene, /log: one channel of every process's messages
        assert got[topic] == sum(c.get(topic, 0) for c in inputs.values()), topic
    assert {"/R1/control", "/R2/control", "/R2/link", "/bus/posture/R2"} <= set(got)
    times = [it.t for it in reader.messages(merged, time_order=False)]       # as the file holds them
    assert times == sorted(times) and len(times) == sum(got.values())
    meta = reader.metadata(merged)
    assert "collected" in meta and meta["run"]["scenario"].endswith("line.toml")
    assert set(reader.tracks(merged)) == {"R1", "R2"}
    default = _collect(lab)                     # where the configuration's processes write: the log folder
    assert default.returncode == 0, default.stderr
    assert reader.topics(lab.out / "rec_collected.mcap") == got


def test_rhlf_collect_names_a_missing_recording(lab_run, tmp_path):
    lab, *_ = lab_run
    done = _collect(lab, "--from", str(tmp_path / "nothing.mcap"))
    assert done.returncode == 1 and f"no recording {tmp_path / 'nothing.mcap'}" in done.stderr
