"""Lab configuration: the examples load, and every invalid field fails before anything moves, named."""
from __future__ import annotations

import copy
import sys
from pathlib import Path

import pytest

from rhlf.runtime.config import ConfigError, is_loopback_endpoint, lab_config_from_dict, load_lab_config, \
    read_leader_file

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

BASE = {
    "team": {"name": "t", "clock": "virtual"},
    "scenario": {"file": "switch", "gains": "paper"},
    "camera": {"source": "emulated"},
    "bus": {"backend": "inprocess"},
    "robots": {"R1": {"port": "emu://R1", "profile": "amigo-sh"}, "R2": {"port": "emu://R2"},
               "R3": {"port": "emu://R3"}},
}


def _cfg(**changes):
    d = copy.deepcopy(BASE)
    for path, value in changes.items():
        keys = path.split("__")
        node = d
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        if value is _DELETE:
            node.pop(keys[-1])
        else:
            node[keys[-1]] = value
    return d


_DELETE = object()


def test_emulated_example_loads():
    cfg = load_lab_config(EXAMPLES / "lab-emulated.toml")
    assert cfg.emulated and cfg.clock == "virtual" and cfg.gains == "paper"
    assert list(cfg.robots) == ["R1", "R2", "R3"] and cfg.scenario.name == "switch"
    assert cfg.prefix == "rhlf/emulated"
    assert cfg.log_dir.endswith("runs/lab-emulated")


def test_zenoh_example_is_loopback():
    cfg = load_lab_config(EXAMPLES / "lab-emulated-zenoh.toml")
    assert cfg.bus.backend == "zenoh"
    assert all(is_loopback_endpoint(e) for e in cfg.bus.server.listen + cfg.bus.agent.connect)
    assert cfg.bus.agent.listen == ()          # agents never listen


def test_tcp_emulator_example_loads():
    cfg = load_lab_config(EXAMPLES / "lab-tcp-emulator.toml")
    assert not cfg.emulated and cfg.camera.source == "none" and cfg.robots["R3"].port == "socket://127.0.0.1:8103"


def test_three_robot_example_validates_with_its_files_present(tmp_path):
    d = tomllib.loads((EXAMPLES / "lab-three-robots.toml").read_text())
    for k in ("tls_root_ca", "tls_certificate", "tls_private_key", "dictionary_file"):
        f = tmp_path / Path(d["bus"][k]).name
        f.write_text("x")
        d["bus"][k] = str(f)
    cfg = lab_config_from_dict(d, tmp_path)
    assert not cfg.emulated and cfg.camera.source == "udp"
    assert cfg.bus.server.listen == ("tls/192.168.50.10:7447",) and cfg.bus.agent.user == "rhlf-lab"
    assert cfg.bus.server.dictionary_file and cfg.robots["R2"].host == "r2-pc"
    assert cfg.calibration["R2"].directory == Path("/var/lib/rhlf/calibration")
    # as shipped, the files do not exist on this machine: the first one is named
    with pytest.raises(ConfigError, match=r"^bus\.tls_root_ca: no such file"):
        lab_config_from_dict(tomllib.loads((EXAMPLES / "lab-three-robots.toml").read_text()), EXAMPLES)


def test_defaults_are_loopback_for_zenoh():
    cfg = lab_config_from_dict(_cfg(bus={"backend": "zenoh"}))
    assert cfg.bus.server.listen == ("tcp/127.0.0.1:7447",) and cfg.bus.agent.connect == ("tcp/127.0.0.1:7447",)


@pytest.mark.parametrize("changes, field", [
    ({"scenario__gains": "fastest"}, "scenario.gains"),
    ({"scenario__file": "nowhere"}, "scenario.file"),
    ({"scenario__file": "missing.toml"}, "scenario.file"),
    ({"scenario": _DELETE}, "scenario"),
    ({"scenario__bearing": "sideways"}, "scenario.bearing"),
    ({"robots__R3": _DELETE}, "robots.R3"),
    ({"robots__R4": {"port": "emu://R4"}}, "robots.R4"),
    ({"robots__R2__port": "http://robot"}, "robots.R2.port"),
    ({"robots__R2__port": "ttyUSB0"}, "robots.R2.port"),
    ({"robots__R3__port": "emu://R2"}, "robots.R3.port"),
    ({"robots__R2__profile": "roomba"}, "robots.R2.profile"),
    ({"robots__R2__baud": 1234}, "robots.R2.baud"),
    ({"robots__R2__speed": 3}, "robots.R2.speed"),
    ({"team__stale_after_s": 0.0}, "team.stale_after_s"),
    ({"team__stale_after_s": 0.05}, "team.stale_after_s"),
    ({"team__lost_after_s": 0.4}, "team.lost_after_s"),
    ({"team__clock": "sundial"}, "team.clock"),
    ({"team__server_id": "R1"}, "team.server_id"),
    ({"team__name": "my team"}, "team.name"),
    ({"team__duration_s": -1}, "team.duration_s"),
    ({"team__colour": "red"}, "team.colour"),
    ({"team__telemetry": "yes"}, "team.telemetry"),
    ({"camera__source": "kinect"}, "camera.source"),
    ({"scenario__error_noise": [0.01]}, "scenario.error_noise"),
    ({"scenario__error_noise": [0.01, -1]}, "scenario.error_noise"),
    ({"camera__frame_rate_hz": 0}, "camera.frame_rate_hz"),
    ({"camera__udp_port": 70000}, "camera.udp_port"),
    ({"camera__udp_host": "camera.lab"}, "camera.udp_host"),
    ({"leader__source": "joystick"}, "leader.source"),
    ({"leader__source": "file"}, "leader.file"),
    ({"bus__backend": "mqtt"}, "bus.backend"),
    ({"bus__listen": ["127.0.0.1:7447"]}, "bus.listen[0]"),
    ({"bus__connect": ["tcp/127.0.0.1:99999"]}, "bus.connect[0]"),
    ({"bus__listen": ["tcp/0.0.0.0:7447"]}, "bus.listen[0]"),
    ({"bus__listen": ["tls/127.0.0.1:7447"]}, "bus.tls_certificate"),
    ({"bus__connect": ["tls/127.0.0.1:7447"]}, "bus.tls_root_ca"),
    ({"bus__user": "u"}, "bus.password"),
    ({"bus__tls_root_ca": "/no/such/ca.pem"}, "bus.tls_root_ca"),
    ({"bus__connect_of": {"R9": ["tcp/127.0.0.1:7448"]}}, "bus.connect_of.R9"),
    ({"bus__connect_of": {"R2": ["127.0.0.1:7448"]}}, "bus.connect_of.R2[0]"),
    ({"bus__connect_of": {"R2": []}}, "bus.connect_of.R2"),
    ({"bus__connect_of": {"R2": ["tls/10.0.2.1:7447"]}}, "bus.connect_of.R2"),
    ({"bus__connect_of": ["tcp/127.0.0.1:7448"]}, "bus.connect_of"),
    ({"emulator__faults": {"R9": "corrupt=0.01"}}, "emulator.faults.R9"),
    ({"emulator__faults": {"R2": "explode=1"}}, "emulator.faults.R2"),
    ({"emulator__sip_phases": "random"}, "emulator.sip_phases"),
    ({"extra": {}}, "extra"),
])
def test_invalid_field_is_named(changes, field):
    with pytest.raises(ConfigError) as err:
        lab_config_from_dict(_cfg(**changes))
    assert err.value.field == field
    assert str(err.value).startswith(field + ":")


def test_real_robot_rules():
    with pytest.raises(ConfigError, match=r"^team\.clock: virtual time needs every robot emulated"):
        lab_config_from_dict(_cfg(robots__R2__port="/dev/ttyUSB0"))
    with pytest.raises(ConfigError, match=r"^camera\.source: the emulated camera"):
        lab_config_from_dict(_cfg(robots__R2__port="/dev/ttyUSB0", team__clock="real"))
    cfg = lab_config_from_dict(_cfg(robots__R2__port="/dev/ttyUSB0", team__clock="real", camera__source="udp"))
    assert not cfg.robots["R2"].emulated and cfg.robots["R3"].emulated


def test_same_device_on_different_hosts_is_fine():
    d = _cfg(team__clock="real", camera__source="udp", robots__R2={"port": "/dev/pioneer", "host": "r2-pc"},
             robots__R3={"port": "/dev/pioneer", "host": "r3-pc"})
    assert lab_config_from_dict(d).robots["R3"].port == "/dev/pioneer"
    d["robots"]["R3"]["host"] = "r2-pc"
    with pytest.raises(ConfigError, match=r"^robots\.R3\.port: /dev/pioneer is already the port of R2 on r2-pc"):
        lab_config_from_dict(d)


def test_plaintext_network_needs_explicit_consent():
    cfg = lab_config_from_dict(_cfg(bus={"backend": "zenoh", "listen": ["tcp/192.168.1.5:7447"],
                                         "allow_plaintext_network": True}))
    assert cfg.bus.server.listen == ("tcp/192.168.1.5:7447",)


def test_fault_spec_is_passed_on():
    cfg = lab_config_from_dict(_cfg(emulator={"seed": 4, "faults": {"R2": "corrupt=0.01,unplug=1@5"}}))
    assert cfg.emulator_faults == {"R2": "corrupt=0.01,unplug=1@5"} and cfg.emulator_seed == 4
    assert cfg.emulator_sip_phases == "spread", "real robots' SIP cycles are not in phase"
    assert lab_config_from_dict(_cfg(emulator={"sip_phases": "aligned"})).emulator_sip_phases == "aligned"


def test_leader_file(tmp_path):
    f = tmp_path / "leader.csv"
    f.write_text("t_s, v_mps, w_radps\n0, 0.1, 0\n5, 0.1, 0.2  # turn\n8, 0, 0\n")
    cfg = lab_config_from_dict(_cfg(leader={"source": "file", "file": "leader.csv"}), tmp_path)
    assert cfg.leader_program.command(1.0) == (0.1, 0.0)
    assert cfg.leader_program.command(6.0) == (0.1, 0.2)
    assert cfg.leader_program.command(9.0) == (0.0, 0.0)
    f.write_text("0, 0.1, 0\n0, 0.2, 0\n")
    with pytest.raises(ConfigError, match="times must increase"):
        read_leader_file(f)
    f.write_text("0, 0.1\n1, 0, 0\n")
    with pytest.raises(ConfigError, match="line 1"):
        read_leader_file(f)


def test_team_key(tmp_path):
    (tmp_path / "short.key").write_text("abc")
    with pytest.raises(ConfigError, match=r"^bus\.team_key_file: the team key must have at least 16 bytes"):
        lab_config_from_dict(_cfg(bus__team_key_file="short.key"), tmp_path)
    (tmp_path / "team.key").write_text("0123456789abcdef0123\n")
    assert lab_config_from_dict(_cfg(bus__team_key_file="team.key"), tmp_path).bus.team_key == b"0123456789abcdef0123"


def test_unreadable_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_lab_config(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("[team\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_lab_config(tmp_path / "bad.toml")
