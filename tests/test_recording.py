"""MCAP recordings of a run: every channel, one message per control cycle per robot, each decoding against its
schema; the ROS 2 encodings; the run's metadata; the run log's rows; the raw link replayed by aria-replay as a
capture of the same session is."""
from __future__ import annotations

import json
import logging
import sys

import numpy as np
import pytest

pytest.importorskip("mcap")
pytest.importorskip("mcap_ros2")
jsonschema = pytest.importorskip("jsonschema")

from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from aria_link.link import CaptureWriter  # noqa: E402
from rhlf.formation.scenario import load_scenario  # noqa: E402
from rhlf.recording import reader  # noqa: E402
from rhlf.recording.meta import run_metadata  # noqa: E402
from rhlf.recording.tap import RunRecording  # noqa: E402
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings  # noqa: E402
from rhlf.runtime.recorder import closing_recording  # noqa: E402
from rhlf.runtime.runlog import RunLog, read_run_csv  # noqa: E402

DURATION_S = 6.0
ROBOTS = ("R1", "R2", "R3")
PER_CYCLE = ("control",)
ESTIMATED = ("estimate", "pose")       # every cycle once the camera has initialised the estimator
OTHER = ("sip", "fix", "state", "link", "clock")


class _Tee:
    """A link capture that goes to two captures at once (the recording's and a capture file)."""

    def __init__(self, *captures) -> None:
        self.captures = captures

    def __getattr__(self, name):
        def call(*a):
            for c in self.captures:
                getattr(c, name)(*a)
        return call


class _TeeRecording(RunRecording):
    """Also writes R2's link to a capture file, to compare the replays of the same session."""

    def __init__(self, *a, capture_path, **k) -> None:
        super().__init__(*a, **k)
        self.capture_file = CaptureWriter(capture_path)

    def link(self, robot):
        tap = super().link(robot)
        return _Tee(tap, self.capture_file) if robot == "R2" else tap


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("recording")
    scenario = load_scenario("switch")
    meta = run_metadata("test", "switch", "constant", "leader", scenario.dt, seeds={"emulator": 1, "camera": 1})
    rec = _TeeRecording(out / "run.mcap", lambda: 0.0, ros2_channels=True, metadata={"run": meta},
                        capture_path=out / "R2.cap")
    with closing_recording(rec), RunLog(out / "run.csv") as runlog, \
            EmulatedTeam(scenario, TeamSettings(gains="constant"), runlog, recording=rec) as team:
        team.run(DURATION_S)
        logging.getLogger("rhlf.test").warning("a warning during the run")
        team_now = team.clock.now()
        cycles = {n: a.cycles for n, a in team.agents.items()}
        missed = {n: a.missed_sips for n, a in team.agents.items()}
    rec.capture_file.close()
    return out, cycles, missed, rec, team_now


def _summary(path):
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    counts = {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()}
    return s, counts


def test_every_channel_one_message_per_cycle_per_robot(run):
    out, cycles, missed, rec, team_now = run
    _, counts = _summary(out / "run.mcap")
    assert rec.dropped == 0 and rec.errors == 0 and rec.recorder.errors == 0
    for n in ROBOTS:
        assert cycles[n] > 10 * DURATION_S
        for ch in PER_CYCLE:
            assert counts[f"/{n}/{ch}"] == cycles[n], (n, ch)
        assert counts[f"/{n}/sip"] == cycles[n] - missed[n]
        seqs = [it.message["seq"] for it in reader.messages(out / "run.mcap", [f"/{n}/sip"])]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "each SIP once, by its number"
        assert counts[f"/{n}/estimate"] == counts[f"/{n}/pose"] == counts[f"/ros/{n}/odom"]
        assert cycles[n] - 10 < counts[f"/{n}/estimate"] < cycles[n]     # the first cycles before the first fix
        assert counts[f"/ros/{n}/cmd_vel"] == cycles[n]
        estimated = {it.t for it in reader.messages(out / "run.mcap", [f"/{n}/estimate"])}
        started = [it.t for it in reader.messages(out / "run.mcap", [f"/{n}/control"])
                   if it.message["t_schedule"] is not None]
        assert len(started) > 10 * DURATION_S and set(started) <= estimated
        for ch in OTHER:
            assert counts.get(f"/{n}/{ch}", 0) > 0, (n, ch)
    for n in ("R2", "R3"):                       # followers track: a desired posture every cycle of the run
        assert counts[f"/{n}/desired"] >= 10 * DURATION_S
    assert counts["/tf"] == counts["/scene"] == sum(counts[f"/{n}/estimate"] for n in ROBOTS)
    for kind in ("posture/R1", "status/R2", "fix/server", "heartbeat/server", "team/server", "formation/server",
                 "preflight/R3", "command/server"):
        assert counts.get(f"/bus/{kind}", 0) > 0, kind
    assert counts["/log"] >= 1
    logged = [it for it in reader.messages(out / "run.mcap", ["/log"]) if it.message["name"] == "rhlf.test"]
    assert len(logged) == 1 and logged[0].message["message"] == "a warning during the run"
    assert logged[0].t == pytest.approx(team_now, abs=0.2)          # on team time, the team's clock

def test_every_message_decodes_against_its_schema(run):
    out, *_ = run
    with open(out / "run.mcap", "rb") as f:
        rd = make_reader(f)
        checked: dict = {}
        for schema, channel, msg in rd.iter_messages():
            if channel.message_encoding != "json":
                continue
            assert schema.encoding == "jsonschema"
            if schema.name not in checked:
                body = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(body)
                checked[schema.name] = jsonschema.Draft202012Validator(body)
            checked[schema.name].validate(json.loads(msg.data))
    assert {"foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.Log", "rhlf.Sip",
            "rhlf.Control", "rhlf.Estimate", "rhlf.Fix", "rhlf.State", "rhlf.LinkBytes", "rhlf.ClockOffset",
            "rhlf.BusMessage"} <= set(checked)


def test_ros2_channels_decode_with_mcap_ros2(run):
    out, *_ = run
    est = {round(it.t, 6): it.message for it in reader.messages(out / "run.mcap", ["/R2/estimate"])}
    ctl = {round(it.t, 6): it.message for it in reader.messages(out / "run.mcap", ["/R2/control"])}
    factory = DecoderFactory()
    odoms = twists = 0
    with open(out / "run.mcap", "rb") as f:
        for schema, channel, msg, ros in make_reader(f, decoder_factories=[factory]).iter_decoded_messages(
                topics=["/ros/R2/odom", "/ros/R2/cmd_vel"]):
            key = round(msg.log_time / 1e9, 6)
            if channel.topic.endswith("odom"):
                e = est[key]
                assert ros.pose.pose.position.x == pytest.approx(e["x"])
                half = np.arctan2(ros.pose.pose.orientation.z, ros.pose.pose.orientation.w)
                assert np.cos(2 * half - e["theta"]) == pytest.approx(1.0)
                assert ros.pose.covariance[0] == pytest.approx(e["covariance"][0])
                assert ros.pose.covariance[35] == pytest.approx(e["covariance"][8])
                assert ros.child_frame_id == "R2"
                odoms += 1
            else:
                assert ros.linear.x == pytest.approx(ctl[key]["v_cmd"])
                assert ros.angular.z == pytest.approx(ctl[key]["w_cmd"])
                twists += 1
    assert odoms > 50 and twists > 50


def test_metadata_names_the_run_and_the_robots(run):
    out, *_ = run
    meta = reader.metadata(out / "run.mcap")
    assert meta["run"]["scenario"] == "switch" and meta["run"]["gains"] == "constant"
    assert "+" in meta["run"]["code_version"]
    assert json.loads(meta["run"]["seeds"]) == {"emulator": 1, "camera": 1}
    assert meta["robot/R2"]["serial_number"] == "EMU-R2" and meta["robot/R2"]["role"] == "follower"
    assert meta["robot/R1"]["role"] == "leader" and meta["robot/R1"]["robot_type"]


def test_tracks_are_the_run_logs_rows(run):
    out, *_ = run
    got = reader.tracks(out / "run.mcap")
    want = read_run_csv(out / "run.csv")
    assert set(got) == set(want) == set(ROBOTS)
    for n in ROBOTS:
        g, w = got[n], want[n]
        assert g.role == w.role
        assert len(g.t) == len(w.t)
        for col in ("t", "x", "y", "theta", "v_cmd", "w_cmd", "e_x", "e_y", "k_x", "x_d", "x_true"):
            np.testing.assert_allclose(g[col], w[col], rtol=1e-5, atol=1e-6, equal_nan=True, err_msg=f"{n} {col}")
        assert list(g["state"]) == list(w["state"])


def test_aria_replay_of_the_recording_gives_the_captures_summary(run, capsys):
    from aria_tools.replay import main
    out, *_ = run
    assert main([str(out / "R2.cap")]) == 0
    cap = capsys.readouterr().out.splitlines()
    assert main([str(out / "run.mcap"), "--link", "R2"]) == 0
    rec = capsys.readouterr().out.splitlines()
    assert cap[0].endswith(" SIPs") and int(cap[0].split()[-2]) > 50
    assert rec[0].split()[-2:] == cap[0].split()[-2:]
    assert rec[1:] == cap[1:]
    assert main([str(out / "run.mcap"), "--link", "R2", "--json"]) == 0
    rec_json = capsys.readouterr().out
    assert main([str(out / "R2.cap"), "--json"]) == 0
    assert rec_json == capsys.readouterr().out


def test_aria_replay_names_the_missing_link(run, capsys):
    from aria_tools.replay import main
    out, *_ = run
    assert main([str(out / "run.mcap")]) == 1
    assert "links of R1, R2, R3 recorded; name one" in capsys.readouterr().err
    assert main([str(out / "run.mcap"), "--link", "R9"]) == 1
    assert "no link of robot 'R9'" in capsys.readouterr().err


def test_a_full_queue_drops_and_counts_never_blocks(tmp_path):
    from rhlf.recording.writer import McapRecorder
    rec = McapRecorder(tmp_path / "x.mcap", queue_messages=4)
    msg = {"t": 0.0, "robot": "R", "state": "running", "text": ""}
    with rec._lock:                          # the writer thread is stuck on its first message meanwhile
        for i in range(20):
            rec.write("/a", "rhlf.State", float(i), msg)
    rec.close()
    assert rec.dropped in (15, 16)
    assert rec.messages == 20 - rec.dropped
    assert reader.topics(tmp_path / "x.mcap") == {"/a": rec.messages}


def test_export_mat_round_trips_through_loadmat(run, tmp_path):
    from scipy.io import loadmat
    from aria_tools.rhlf_cli import main
    out, *_ = run
    assert main(["export", str(out / "run.mcap"), "--mat", "--out", str(tmp_path / "run.mat")]) == 0
    mat = loadmat(tmp_path / "run.mat", simplify_cells=True)
    tracks = reader.tracks(out / "run.mcap")
    for n in ROBOTS:
        got = mat[n]
        assert got["robot"] == n and set(got["role"]) == {tracks[n].role}
        for col in ("t", "x", "y", "theta", "v_cmd", "w_cmd", "e_x", "e_y", "e_theta", "k_x", "k_theta", "x_d"):
            np.testing.assert_array_equal(got[col], tracks[n][col], err_msg=f"{n} {col}")
        assert list(got["state"]) == list(tracks[n]["state"])
    assert mat["run"]["scenario"] == "switch" and mat["run"]["gains"] == "constant"


def test_export_csv_is_a_run_log(run, tmp_path):
    from aria_tools.rhlf_cli import main
    out, *_ = run
    assert main(["export", str(out / "run.mcap"), "--csv", "--out", str(tmp_path / "run.csv")]) == 0
    got, want = read_run_csv(tmp_path / "run.csv"), read_run_csv(out / "run.csv")
    for n in ROBOTS:
        for col in ("t", "x", "e_y", "k_theta", "w_cmd"):
            np.testing.assert_allclose(got[n][col], want[n][col], rtol=1e-5, atol=1e-6, equal_nan=True)


def test_export_names_what_is_wrong(tmp_path, capsys):
    from aria_tools.rhlf_cli import main
    assert main(["export", str(tmp_path / "none.mcap"), "--csv"]) == 2
    assert f"no recording {tmp_path / 'none.mcap'}" in capsys.readouterr().err
    (tmp_path / "text.mcap").write_text("not mcap")
    assert main(["export", str(tmp_path / "text.mcap"), "--mat"]) == 2
    assert "is not an MCAP recording" in capsys.readouterr().err


def test_plot_draws_the_demos_figures_from_a_recording(run, tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from aria_tools.rhlf_cli import main
    from rhlf.runtime import plots
    out, *_ = run
    seen = []
    real = plots.plot_run
    monkeypatch.setattr("rhlf.recording.export.plot_run", lambda *a, **k: seen.append(a) or real(*a, **k))
    assert main(["plot", str(out / "run.mcap"), "--out", str(tmp_path)]) == 0
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert names == ["run_errors.png", "run_gains.png", "run_relations.png", "run_trajectories.png"]
    assert all(p.stat().st_size > 10_000 for p in tmp_path.glob("*.png"))
    scenario, tracks = seen[0][0], seen[0][1]
    assert scenario.name == "switch" and set(tracks) == set(ROBOTS)


def test_simulate_record_writes_the_simulation_as_a_recording(tmp_path, capsys):
    from aria_tools.rhlf_cli import main
    from rhlf.sim.simulator import simulate
    path = tmp_path / "sim.mcap"
    assert main(["simulate", "switch", "--gains", "constant", "--duration", "8", "--record", str(path)]) == 0
    capsys.readouterr()
    sim = simulate(load_scenario("switch"), "constant", duration=8.0)
    tracks = reader.tracks(path)
    assert set(tracks) == set(sim.poses)
    np.testing.assert_allclose(tracks["R2"]["x"], sim.poses["R2"][:, 0])
    e = sim.logs["R3"].arrays()["e"]
    np.testing.assert_allclose(tracks["R3"]["e_y"], e[:, 1])
    counts = reader.topics(path)
    assert counts["/R2/control"] == counts["/R2/pose"] == len(sim.t)
    assert counts["/scene"] == len(sim.t) and counts["/tf"] == 3 * len(sim.t)
    assert reader.metadata(path)["run"]["process"] == "simulate"


def test_the_shipped_layout_draws_recorded_channels(run):
    from pathlib import Path
    out, *_ = run
    layout = json.loads((Path(__file__).resolve().parents[1] / "docs" / "layouts" /
                         "rhlf-floor-and-errors.json").read_text())
    panels = layout["configById"]
    used = {p["value"].split(".")[0] for cfg in panels.values() for p in cfg.get("paths", [])}
    used |= set(panels["3D!floor"]["topics"]) | {panels["Log!log"]["topicToRender"],
                                                 panels["RawMessages!state"]["topicPath"]}
    fields = {p["value"].split(".", 1)[1] for cfg in panels.values() for p in cfg.get("paths", [])}
    recorded = reader.topics(out / "run.mcap")
    assert used <= set(recorded), used - set(recorded)
    control = next(it.message for it in reader.messages(out / "run.mcap", ["/R2/control"])
                   if it.message["t_schedule"] is not None)
    assert fields <= set(control)


def test_without_the_record_extra_a_demo_runs_and_says_so_once(tmp_path, monkeypatch, caplog):
    from rhlf.runtime import recorder
    from rhlf.runtime.demo import format_report, paper_experiments, run_experiment
    monkeypatch.setattr(recorder, "recording_available", lambda: False)
    monkeypatch.setattr(recorder, "_hinted", False)
    with caplog.at_level(logging.WARNING, logger="rhlf.runtime.recorder"):
        r = run_experiment(paper_experiments()[0], tmp_path, duration_s=1.0, plots=False)
        assert recorder.open_recording(tmp_path / "x.mcap", {}) is None
    assert r.recording is None and not list(tmp_path.glob("*.mcap")) and r.log_path.is_file()
    hints = [m for m in caplog.messages if "record extra" in m]
    assert len(hints) == 1 and "pip install" in hints[0]
    monkeypatch.undo()
    r = run_experiment(paper_experiments()[0], tmp_path, duration_s=1.0, plots=False)
    assert r.recording == tmp_path / "A_switch_constant.mcap" and r.recording.is_file()
    assert "recordings: A_switch_constant.mcap" in format_report([r], tmp_path, 1.0)


def test_collect_fetches_from_the_configs_hosts_with_scp(run, tmp_path, monkeypatch):
    import os
    import stat
    from rhlf.recording.merge import Source, fetch, parse_source, sources_from_config
    from rhlf.recording.reader import RecordingError
    from rhlf.runtime.config import lab_config_from_dict
    out, *_ = run
    calls = tmp_path / "calls"
    fake = tmp_path / "bin" / "scp"          # stands in for OpenSSH's scp: copies HOST:PATH from this machine
    fake.parent.mkdir()
    fake.write_text(f"""#!{sys.executable}
import shutil, sys
args = sys.argv[1:]
open({str(calls)!r}, "a").write(" ".join(args) + "\\n")
host, path = args[-2].split(":", 1)
if host == "down":
    sys.stderr.write("ssh: connect to host down port 22: No route to host\\n")
    sys.exit(1)
shutil.copy(path, args[-1])
""")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    cfg = lab_config_from_dict({"team": {"name": "lab"}, "scenario": {"file": "switch", "gains": "constant"},
                                "camera": {"source": "none"},
                                "robots": {"R1": {"port": "/dev/ttyUSB0"},
                                           "R2": {"port": "/dev/ttyUSB0", "host": "robot2"},
                                           "R3": {"port": "/dev/ttyUSB1", "host": "localhost"}}})
    srcs = sources_from_config(cfg, "logs")
    assert [str(s) for s in srcs] == ["logs/lab_server.mcap", "logs/lab_R1.mcap", "robot2:logs/lab_R2.mcap",
                                      "logs/lab_R3.mcap"]
    assert parse_source("user@r2-pc:rhlf-run/lab_R2.mcap") == Source("rhlf-run/lab_R2.mcap", "user@r2-pc")
    assert parse_source(str(out / "run.mcap")) == Source(str(out / "run.mcap"))
    got = fetch([Source(str(out / "run.mcap"), "robot2")], tmp_path / "fetched")
    assert got[0].read_bytes() == (out / "run.mcap").read_bytes()
    assert "BatchMode=yes" in calls.read_text() and f"robot2:{out / 'run.mcap'}" in calls.read_text()
    with pytest.raises(RecordingError, match="down:x.mcap: scp failed: ssh: connect to host down"):
        fetch([Source("x.mcap", "down")], tmp_path / "fetched")


def test_demo_ros2_option_records_the_ros2_channels(tmp_path, monkeypatch, capsys):
    from aria_tools.rhlf_cli import main
    from rhlf.runtime import recorder
    monkeypatch.setattr(recorder, "options", recorder.RecordingOptions())
    assert main(["demo", "--only", "A", "--duration", "2", "--ros2", "--no-plots", "--quiet",
                 "--out", str(tmp_path)]) == 0
    assert "recordings: A_switch_constant.mcap" in capsys.readouterr().out
    counts = reader.topics(tmp_path / "A_switch_constant.mcap")
    assert counts["/ros/R2/cmd_vel"] == counts["/R2/control"] and counts["/ros/R3/odom"] == counts["/R3/estimate"]


def test_view_needs_the_zenoh_bus(capsys):
    from pathlib import Path
    from aria_tools.rhlf_cli import main
    pytest.importorskip("foxglove")
    cfg = Path(__file__).resolve().parents[1] / "examples" / "lab-emulated.toml"
    assert main(["view", str(cfg)]) == 2
    assert "a viewer in another process needs the Zenoh bus" in capsys.readouterr().err
