"""The Zenoh team bus on loopback: plain TCP, TLS with a throwaway certificate, user/password, validation."""
from __future__ import annotations

import ipaddress
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from rhlf.runtime.messages import Message, posture_body

zenoh = pytest.importorskip("zenoh", reason="the Zenoh bus needs the 'team' extra (pip install eclipse-zenoh)")

from rhlf.runtime.zenoh_bus import ZenohBus, ZenohSettings  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _posture(seq: int) -> Message:
    return Message("posture", "R1", seq, 0.1 * seq, posture_body("R1", 0.1 * seq, 1.0, 2.0, 0.0, 0.1, 0.0))


def _exchange(pub: ZenohBus, sub: ZenohBus, timeout_s: float = 5.0) -> list[Message]:
    """Publish postures until the subscriber has one (the subscription needs a moment to propagate)."""
    got: list[Message] = []
    arrived = threading.Event()

    def on(msg):
        got.append(msg)
        arrived.set()

    sub.subscribe("posture", on)
    deadline = time.monotonic() + timeout_s
    seq = 0
    while not arrived.is_set() and time.monotonic() < deadline:
        pub.publish(_posture(seq))
        seq += 1
        arrived.wait(0.05)
    return got


def _listening_addresses(port: int) -> set[str]:
    """The local addresses with a TCP socket listening on ``port``, read from the kernel's socket tables
    (Linux /proc/net/tcp and tcp6; the test skips where they do not exist)."""
    found = set()
    tables = [(Path("/proc/net/tcp"), 4), (Path("/proc/net/tcp6"), 16)]
    if not tables[0][0].exists():
        pytest.skip("no /proc/net/tcp to read the listening sockets from")
    for table, size in tables:
        if not table.exists():
            continue
        for line in table.read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            host, hex_port = local.split(":")
            if state != "0A" or int(hex_port, 16) != port:           # 0A: LISTEN
                continue
            raw = bytes.fromhex(host)                                # 32-bit words in host (little-endian) order
            found.add(str(ipaddress.ip_address(b"".join(raw[i:i + 4][::-1] for i in range(0, size, 4)))))
    return found


def test_tcp_loopback_delivery_and_validation():
    port = _free_port()
    server = ZenohBus(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)), prefix="rhlf/t1")
    agent = ZenohBus(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",)), prefix="rhlf/t1")
    try:
        got = _exchange(server, agent)
        assert got and got[0].body["x"] == 1.0
        n = agent.stats.rejected
        server.publish_raw("posture", "R1", b"\x00garbage")
        server.publish_raw("posture", "R1", b'{"v": 99}')
        deadline = time.monotonic() + 5
        while agent.stats.rejected < n + 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert agent.stats.rejected == n + 2
        assert any("unknown message version #" in r for r in agent.stats.reasons)
    finally:
        agent.close()
        server.close()


def test_the_listener_binds_only_its_configured_address():
    port = _free_port()
    server = ZenohBus(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)), prefix="rhlf/t0")
    agent = ZenohBus(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",)), prefix="rhlf/t0")
    try:
        assert _listening_addresses(port) == {"127.0.0.1"}
        assert _listening_addresses(_free_port()) == set()
    finally:
        agent.close()
        server.close()


def _throwaway_ca_and_cert(folder: Path) -> dict[str, str]:
    """A CA and a localhost/127.0.0.1 server certificate signed by it, made with the cryptography package or
    the openssl program (skips the test with the reason when neither exists)."""
    try:
        return _certs_with_cryptography(folder)
    except ImportError:
        pass
    if shutil.which("openssl") is None:
        pytest.skip("neither the 'cryptography' package nor the 'openssl' program is available to make a test "
                    "certificate")
    ca_key, ca, key, csr, crt, ext = (str(folder / n) for n in ("ca.key", "ca.pem", "srv.key", "srv.csr", "srv.pem",
                                                                  "ext.cnf"))
    Path(ext).write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run = lambda *a: subprocess.run(["openssl", *a], check=True, capture_output=True)  # noqa: E731
    run("req", "-x509", *ec, "-keyout", ca_key, "-out", ca, "-days", "1", "-subj", "/CN=rhlf throwaway CA")
    run("req", *ec, "-keyout", key, "-out", csr, "-subj", "/CN=localhost")
    run("x509", "-req", "-in", csr, "-CA", ca, "-CAkey", ca_key, "-CAcreateserial", "-out", crt, "-days", "1",
        "-extfile", ext)
    return {"ca": ca, "cert": crt, "key": key}


def _certs_with_cryptography(folder: Path) -> dict[str, str]:
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "rhlf throwaway CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now)
          .not_valid_after(now + datetime.timedelta(days=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True).sign(ca_key, hashes.SHA256()))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")]))
            .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now).not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                                        x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                           critical=False).sign(ca_key, hashes.SHA256()))
    paths = {"ca": folder / "ca.pem", "cert": folder / "srv.pem", "key": folder / "srv.key"}
    paths["ca"].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    paths["cert"].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    paths["key"].write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                               serialization.NoEncryption()))
    return {k: str(v) for k, v in paths.items()}


@pytest.mark.realtime  # the refused peer gets as long as the admitted one took, in wall time
def test_tls_and_password_on_loopback(tmp_path):
    certs = _throwaway_ca_and_cert(tmp_path)
    creds = tmp_path / "credentials.txt"
    creds.write_text("server:server-pw\nagent-r2:r2-pw\n")
    port = _free_port()
    endpoint = f"tls/localhost:{port}"
    server = ZenohBus(ZenohSettings(listen=(endpoint,), tls_root_ca=certs["ca"], tls_certificate=certs["cert"],
                                    tls_private_key=certs["key"], user="server", password="server-pw",
                                    dictionary_file=str(creds)), prefix="rhlf/tls")
    good = ZenohBus(ZenohSettings(connect=(endpoint,), tls_root_ca=certs["ca"], user="agent-r2", password="r2-pw"),
                    prefix="rhlf/tls")
    bad = ZenohBus(ZenohSettings(connect=(endpoint,), tls_root_ca=certs["ca"], user="agent-r2", password="guess"),
                   prefix="rhlf/tls")
    try:
        assert _exchange(server, good), "an authenticated TLS peer must receive the team's messages"
        # the good peer's exchange took a few rounds; the impostor had the same time and more to connect
        assert _exchange(server, bad, timeout_s=1.5) == [], "a peer with a wrong password must see nothing"
        assert bad.peers() == 0
    finally:
        for b in (bad, good, server):
            b.close()


@pytest.mark.realtime  # the refused peer gets as long as the admitted one took, in wall time
def test_tls_without_the_ca_is_refused(tmp_path):
    """A peer without the CA opens its session (the refusal is the TLS handshake's) and is never admitted, while
    the same settings with the CA are: the CA is the only difference."""
    certs = _throwaway_ca_and_cert(tmp_path)
    port = _free_port()
    endpoint = f"tls/localhost:{port}"
    server = ZenohBus(ZenohSettings(listen=(endpoint,), tls_certificate=certs["cert"], tls_private_key=certs["key"],
                                    tls_root_ca=certs["ca"]), prefix="rhlf/tls2")
    friend = ZenohBus(ZenohSettings(connect=(endpoint,), tls_root_ca=certs["ca"]), prefix="rhlf/tls2")
    stranger = ZenohBus(ZenohSettings(connect=(endpoint,)), prefix="rhlf/tls2")
    try:
        assert _exchange(server, friend), "with the CA the same endpoint must deliver"
        assert friend.peers() == 1
        assert _exchange(server, stranger, timeout_s=1.5) == [], "without the CA nothing may arrive"
        assert stranger.peers() == 0
    finally:
        for b in (stranger, friend, server):
            b.close()


def _until(bus: ZenohBus, publish, wanted, timeout_s: float = 5.0) -> bool:
    """Publish with ``publish(seq)`` until ``wanted()`` holds (the subscriptions need a moment to propagate)."""
    deadline = time.monotonic() + timeout_s
    seq = 0
    while not wanted() and time.monotonic() < deadline:
        seq += 1
        publish(seq)
        time.sleep(0.02)
    return wanted()


def test_the_router_forwards_a_follower_only_its_keys():
    from rhlf.runtime.bus_keys import agent_interest
    from rhlf.runtime.messages import fix_body

    port = _free_port()
    server = ZenohBus(ZenohSettings(mode="router", listen=(f"tcp/127.0.0.1:{port}",)), prefix="rhlf/k")
    r1, r2, r3 = (ZenohBus(ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",)), prefix="rhlf/k")
                  for _ in range(3))
    r3.set_interest(agent_interest("R3", ["R2"]))
    heard: list[tuple[str, str, str]] = []
    r3.subscribe(None, lambda m: heard.append((m.kind, m.sender, m.body.get("robot", ""))))

    def posture(bus, robot):
        return lambda seq: bus.publish(Message("posture", robot, seq, 0.1 * seq,
                                               posture_body(robot, 0.1 * seq, 0.0, 0.0, 0.0, 0.0, 0.0)))
    try:
        assert _until(r2, posture(r2, "R2"), lambda: ("posture", "R2", "R2") in heard)
        # what R3 must not hear, then R2's posture again: the same link and priority keep them in order
        for seq in range(1, 21):
            posture(r1, "R1")(seq)
            server.publish(Message("fix", "server", seq, 1.0, fix_body("R2", 0.9, 1.0, 2.0, 0.1)))
            r2.publish(Message("clock", "R2", 1000 + seq, 1.0, {"robot": "R2"}))
        server.publish(Message("fix", "server", 100, 1.0, fix_body("R3", 0.9, 1.0, 2.0, 0.1)))
        before = len(heard)
        assert _until(r2, posture(r2, "R2"), lambda: ("fix", "server", "R3") in heard and len(heard) > before + 1)
        assert {h for h in heard} == {("posture", "R2", "R2"), ("fix", "server", "R3")}
        assert r3.stats.received == len(heard) and r3.stats.rejected == 0, "nothing else crossed to R3's session"
    finally:
        for b in (r3, r2, r1, server):
            b.close()


def test_a_lab_of_two_subnets_through_two_routers():
    """The server's router on one "subnet", a second router (another subnet's, connected to the first) with an
    agent and a camera workstation on it, another agent on the server's router: every member hears across the
    routers what it needs, and only that."""
    from rhlf.runtime.config import lab_config_from_dict
    from rhlf.runtime.lab import bus_factory
    from rhlf.runtime.bus_keys import agent_interest
    from rhlf.runtime.messages import fix_body
    from rhlf.runtime.zenoh_bus import ZenohRouter

    a, b = _free_port(), _free_port()
    cfg = lab_config_from_dict({
        "team": {"name": "subnets"}, "scenario": {"file": "switch"},
        "camera": {"source": "vision", "ids": ["ceiling-2"]},
        "bus": {"backend": "zenoh", "listen": [f"tcp/127.0.0.1:{a}"], "connect": [f"tcp/127.0.0.1:{a}"],
                "connect_of": {"R3": [f"tcp/127.0.0.1:{b}"], "ceiling-2": [f"tcp/127.0.0.1:{b}"]}},
        "robots": {"R1": {"port": "socket://127.0.0.1:8101"}, "R2": {"port": "socket://127.0.0.1:8102"},
                   "R3": {"port": "socket://127.0.0.1:8103"}}})
    assert cfg.bus.member("R3").connect == (f"tcp/127.0.0.1:{b}",) and cfg.bus.member("R2").connect == (f"tcp/127.0.0.1:{a}",)
    make = bus_factory(cfg)
    server = make("server")
    router = ZenohRouter((f"tcp/127.0.0.1:{b}",), (f"tcp/127.0.0.1:{a}",))
    r2, r3, camera = make("R2"), make("R3"), make("ceiling-2")
    members = (r3, r2, camera, server)
    r2.set_interest(agent_interest("R2", ["R1"]))
    r3.set_interest(agent_interest("R3", ["R1", "R2"]))
    heard: dict[str, set] = {"R2": set(), "R3": set()}
    for name, bus in (("R2", r2), ("R3", r3)):
        bus.subscribe(None, lambda m, name=name: heard[name].add((m.kind, m.sender, m.body.get("robot", ""))))
    try:
        # R3, behind the second router, hears R2's posture from the server's subnet, its own fix from the camera
        # on its subnet and the server's command; R2 hears the command too, but neither R3's fix nor R2's posture
        assert _until(r2, lambda seq: r2.publish(Message("posture", "R2", seq, 0.1 * seq, posture_body(
            "R2", 0.1 * seq, 0.0, 0.0, 0.0, 0.0, 0.0))), lambda: ("posture", "R2", "R2") in heard["R3"])
        assert _until(camera, lambda seq: camera.publish(Message("fix", "ceiling-2", seq, 1.0, fix_body(
            "R3", 0.9, 1.0, 2.0, 0.1))), lambda: ("fix", "ceiling-2", "R3") in heard["R3"])
        assert _until(server, lambda seq: server.publish(Message("command", "server", seq, 1.0, {
            "target": "*", "action": "stop", "epoch": "e1"})),
            lambda: all(("command", "server", "") in h for h in heard.values()))
        assert heard["R2"] == {("command", "server", "")}
        assert heard["R3"] == {("posture", "R2", "R2"), ("fix", "ceiling-2", "R3"), ("command", "server", "")}
    finally:
        for bus in members:
            bus.close()
        router.close()
