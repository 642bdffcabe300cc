"""Identity and authorization on the bus (issue 20 item 4): a real ``dps router`` with mutual TLS and Zenoh access
control built from the site PKI (``dps pki``), real client sessions and real agent processes holding certificates.

Every message a test publishes carries who really sent it (``legit`` or ``forged``), so a subscriber can tell a
forged message that got through from an honest one; each test also shows the legitimate traffic arriving (an
access control that blocked everything would fail them).
"""

from __future__ import annotations

import json
import logging
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
import zenoh
from cryptography import x509

from common import acl, pki
from common.bus import INSECURE_WARNING, NO_TLS_WARNING, BusConfig, Keys, open_session, security_warning
from common.codec import from_json_line
from common.router import RouterConfig
from tests.conftest import ROOT, child_env, free_port, spawn, stop, wait_tcp, wait_until
from tests.spine._bus import start_probe

SITE = "test"
K = Keys(SITE)
#: certificate name -> roles of the test site
PEOPLE = {"router": ["router"], "arr1": ["acoustic"], "cam1": ["vision"], "fusion": ["fusion"],
          "monitor": ["monitor"], "rob1": ["robot"], "guard1": ["operator"]}


@pytest.fixture(scope="module")
def pki_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("pki")
    pki.init(d)
    for name, roles in PEOPLE.items():
        pki.issue(d, name, roles, known_roles=set(acl.ROLES))
    return d


class SecureRouter:
    def __init__(self, port: int, proc: subprocess.Popen, pki_dir: Path):
        self.port = port
        self.proc = proc
        self.pki_dir = pki_dir
        self.endpoint = f"tls/127.0.0.1:{port}"

    def bus(self, name: str | None, ca: Path | None = None) -> dict:
        """Bus section of a client holding ``name``'s certificate (``ca``: another CA file)."""
        bus = pki.client_bus(self.pki_dir, name, self.endpoint, timeout_s=5)
        if ca is not None:
            bus["tls"]["ca"] = str(ca)
        return bus

    def session(self, name: str) -> zenoh.Session:
        return open_session(BusConfig(**self.bus(name)))


@pytest.fixture(scope="module")
def secure_router(pki_dir):
    port = free_port()
    proc = spawn(["-m", "common.cli", "router", "--pki", str(pki_dir), "--site", SITE,
                  "--listen", f"tls/127.0.0.1:{port}"], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert "access control for 7 names on site 'test'" in line, line
    wait_tcp(port)
    yield SecureRouter(port, proc, pki_dir)
    assert proc.poll() is None, "the router died during the tests"
    stop(proc)


class Inbox:
    """What one session's subscriber received: (key, payload) pairs."""

    def __init__(self, session: zenoh.Session, key: str, liveliness: bool = False):
        self.items: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

        def handler(sample: zenoh.Sample) -> None:
            with self.lock:
                self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

        if liveliness:
            self.sub = session.liveliness().declare_subscriber(key, handler, history=True)
        else:
            self.sub = session.declare_subscriber(key, handler)

    def payloads(self, key: str | None = None) -> list[bytes]:
        with self.lock:
            return [p for k, p in self.items if key is None or k == key]

    def keys(self) -> set[str]:
        with self.lock:
            return {k for k, _ in self.items}


def _burst(pairs: list[tuple[zenoh.Session, str, bytes]], n: int = 5, period_s: float = 0.1) -> None:
    for _ in range(n):
        for s, key, payload in pairs:
            s.put(key, payload)
        time.sleep(period_s)


# ------------------------------------------------------------------------------------------------ the PKI
def test_pki_writes_private_keys_0600_and_certificates_chain_to_the_site_ca(pki_dir):
    ca = x509.load_pem_x509_certificate((pki_dir / "ca.crt").read_bytes())
    assert stat.S_IMODE(os.stat(pki_dir / "ca.key").st_mode) == 0o600
    for name in PEOPLE:
        assert stat.S_IMODE(os.stat(pki_dir / f"{name}.key").st_mode) == 0o600, name
        cert = x509.load_pem_x509_certificate((pki_dir / f"{name}.crt").read_bytes())
        cert.verify_directly_issued_by(ca)  # raises if the signature or issuer does not match
        assert pki.common_name(pki_dir / f"{name}.crt") == name
    assert pki.load_roster(pki_dir / "roster.yaml") == PEOPLE
    # the router's certificate names the addresses clients connect to; an agent's names none
    san = x509.load_pem_x509_certificate((pki_dir / "router.crt").read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    with pytest.raises(pki.PkiError, match="already has a CA"):
        pki.init(pki_dir)
    with pytest.raises(pki.PkiError, match="unknown role"):
        pki.issue(pki_dir, "x1", ["janitor"], known_roles=set(acl.ROLES))


def test_dps_pki_command_issues_a_certificate(tmp_path):
    d = tmp_path / "site"
    for args in (["init", str(d)], ["issue", "mic7", "--role", "acoustic", "--dir", str(d)]):
        p = spawn(["-m", "common.cli", "pki", *args], stdout=subprocess.PIPE, text=True)
        out, _ = p.communicate(timeout=60)
        assert p.returncode == 0, out
    assert stat.S_IMODE(os.stat(d / "mic7.key").st_mode) == 0o600
    assert yaml.safe_load((d / "roster.yaml").read_text())["principals"] == {"mic7": ["acoustic"]}


# ------------------------------------------------------------------------------------------------ config
def test_tls_config_refuses_what_would_bypass_the_router(pki_dir, secure_router):
    good = secure_router.bus("arr1")
    BusConfig(**good)
    with pytest.raises(ValueError, match="mode must be 'client'"):
        BusConfig(**{**good, "mode": "peer"})
    with pytest.raises(ValueError, match="every endpoint must be tls"):
        BusConfig(**{**good, "connect": ["tcp/127.0.0.1:7447"]})
    with pytest.raises(ValueError, match="contradict"):
        BusConfig(**{**good, "insecure": True})
    # missing or loose files are found when the session opens (a sample config validates anywhere)
    with pytest.raises(ValueError, match="bus.tls.key: no such file"):
        open_session(BusConfig(**{**good, "tls": {**good["tls"], "key": str(pki_dir / "nobody.key")}}))
    loose = pki_dir / "loose.key"
    loose.write_bytes((pki_dir / "arr1.key").read_bytes())
    os.chmod(loose, 0o644)
    with pytest.raises(ValueError, match="readable by others"):
        open_session(BusConfig(**{**good, "tls": {**good["tls"], "key": str(loose)}}))
    with pytest.raises(ValueError, match="access_control needs bus.tls"):
        RouterConfig(access_control={"principals": {"a": ["vision"]}})


def test_plain_bus_warns_loudly(router, caplog):
    assert security_warning(BusConfig(**router.bus())) == NO_TLS_WARNING
    assert "insecure mode is on" in security_warning(BusConfig(**router.bus(), insecure=True))
    with caplog.at_level(logging.WARNING, logger="dps.bus"):
        open_session(BusConfig(**router.bus(), insecure=True)).close()
    assert INSECURE_WARNING in caplog.text
    # the router process says it too, on its stderr
    port = free_port()
    p = spawn(["-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_tcp(port)
    finally:
        stop(p)
    assert NO_TLS_WARNING in p.stderr.read()


# ------------------------------------------------------------------------------------------------ who may join
def test_a_peer_without_a_site_certificate_cannot_connect(secure_router, tmp_path):
    ep = secure_router.endpoint
    d = secure_router.pki_dir
    # TLS without a client certificate: the router demands one (mutual TLS)
    zc = zenoh.Config()
    zc.insert_json5("mode", '"client"')
    zc.insert_json5("connect/endpoints", f'["{ep}"]')
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("transport/link/tls/root_ca_certificate", f'"{d / "ca.crt"}"')
    with pytest.raises(zenoh.ZError):
        zenoh.open(zc)
    # plain TCP to the router's port: no TLS, no session
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_plain_client(f"tcp/127.0.0.1:{secure_router.port}"))
    # a certificate from another CA (same name, "arr1"): refused
    other = tmp_path / "other"
    pki.init(other)
    pki.issue(other, "arr1", ["acoustic"])
    with pytest.raises(zenoh.ZError):
        open_session(BusConfig(mode="client", connect=[ep], timeout_s=5, tls={
            "ca": str(d / "ca.crt"), "cert": str(other / "arr1.crt"), "key": str(other / "arr1.key")}))
    # the site's own certificate gets in
    s = secure_router.session("arr1")
    try:
        assert any(True for _ in s.info.routers_zid()), "connected but sees no router"
    finally:
        s.close()


def zenoh_plain_client(endpoint: str) -> zenoh.Config:
    zc = zenoh.Config()
    zc.insert_json5("mode", '"client"')
    zc.insert_json5("connect/endpoints", f'["{endpoint}"]')
    zc.insert_json5("scouting/multicast/enabled", "false")
    return zc


# ------------------------------------------------------------------------------------------------ what it may do
def test_acoustic_certificate_cannot_publish_for_vision_fusion_or_monitor(secure_router):
    names = ["arr1", "cam1", "fusion", "monitor", "rob1"]
    s = {n: secure_router.session(n) for n in names}
    try:
        meas = Inbox(s["fusion"], K.measurements_all)
        tracks = Inbox(s["monitor"], K.tracks)
        cmds = Inbox(s["rob1"], K.robot_cmd("rob1"))
        alive = Inbox(s["monitor"], K.alive_all, liveliness=True)
        time.sleep(1.0)  # let the subscriptions reach the router
        tok_own = s["arr1"].liveliness().declare_token(K.alive("arr1"))
        tok_forged = s["arr1"].liveliness().declare_token(K.alive("cam1"))
        _burst([
            (s["arr1"], K.measurement("cam1"), b"forged"),
            (s["arr1"], K.tracks, b"forged"),
            (s["arr1"], K.robot_cmd("rob1"), b"forged"),
            (s["arr1"], K.measurement("arr1"), b"legit"),
            (s["cam1"], K.measurement("cam1"), b"legit"),
            (s["fusion"], K.tracks, b"legit"),
            (s["monitor"], K.robot_cmd("rob1"), b"legit"),
        ])
        # the legitimate publishers get through ...
        wait_until(lambda: len(cmds.payloads()) >= 5 and len(tracks.payloads()) >= 5
                   and len(meas.payloads(K.measurement("cam1"))) >= 5
                   and len(meas.payloads(K.measurement("arr1"))) >= 5, 10, "the legitimate messages")
        wait_until(lambda: K.alive("arr1") in alive.keys(), 10, "arr1's liveliness token")
        time.sleep(0.5)  # anything forged still in flight arrives now
        # ... and nothing forged arrives anywhere
        assert set(meas.payloads(K.measurement("cam1"))) == {b"legit"}
        assert set(meas.payloads(K.measurement("arr1"))) == {b"legit"}
        assert set(tracks.payloads()) == {b"legit"}
        assert set(cmds.payloads()) == {b"legit"}
        assert K.alive("cam1") not in alive.keys()
        del tok_own, tok_forged
    finally:
        for x in s.values():
            x.close()


def test_acoustic_certificate_cannot_subscribe_to_images(secure_router):
    s = {n: secure_router.session(n) for n in ["arr1", "cam1", "monitor"]}
    try:
        spy_images = Inbox(s["arr1"], K.images_all)
        spy_all = Inbox(s["arr1"], "dps/**")
        spy_one = Inbox(s["arr1"], K.image("cam1"))
        mon = Inbox(s["monitor"], K.images_all)
        tracks_ok = Inbox(s["arr1"], K.tracks)  # what an acoustic agent may read, as a control
        fusion = secure_router.session("fusion")
        try:
            time.sleep(1.0)
            _burst([(s["cam1"], K.image("cam1"), b"jpeg"), (fusion, K.tracks, b"legit")])
            wait_until(lambda: len(mon.payloads()) >= 5 and len(tracks_ok.payloads()) >= 5, 10,
                       "images at the monitor and tracks at the acoustic agent")
            time.sleep(0.5)
        finally:
            fusion.close()
        assert spy_images.payloads() == [] and spy_one.payloads() == []
        # a subscription to everything is refused as a whole: it sees only what the session may read anyway
        # (the tracks its allowed subscription brings in, delivered to every matching local subscriber)
        assert spy_all.keys() <= {K.tracks}, spy_all.keys()
    finally:
        for x in s.values():
            x.close()


def test_agent_processes_with_certificates(secure_router, tmp_path):
    """Real agent processes (the production Node skeleton) over TLS: the honest acoustic agent's measurements reach
    the fusion-side receiver; a process holding arr1's certificate but configured as cam1 refuses to start, naming
    the mismatch (a raw session doing the same is refused by the router: the tests above)."""
    def config(agent_id: str, cert_of: str) -> Path:
        p = tmp_path / f"{agent_id}-{cert_of}.yaml"
        p.write_text(yaml.safe_dump({"agent_id": agent_id, "site": SITE, "bus": secure_router.bus(cert_of)}))
        return p

    out = tmp_path / "received.jsonl"
    start_probe(config("fusion", "fusion"), "receive", "--out", str(out))
    time.sleep(1.0)
    start_probe(config("arr1", "arr1"), "publish", "--period-s", "0.1")
    forged = subprocess.run([sys.executable, "-m", "tests.spine.probe_agent", "--config", str(config("cam1", "arr1")),
                             "--mode", "publish"], capture_output=True, text=True, timeout=60, cwd=ROOT,
                            env=child_env())
    assert forged.returncode == 2, forged.stdout + forged.stderr
    assert "names 'arr1', not this process's agent_id 'cam1'" in forged.stderr, forged.stderr

    def agents() -> list[str]:
        if not out.exists():
            return []
        return [from_json_line(line).agent for line in out.read_text().splitlines() if line.strip()]

    wait_until(lambda: agents().count("arr1") >= 10, 20, "the honest agent's measurements")
    time.sleep(1.0)
    assert set(agents()) == {"arr1"}, f"a forged measurement got through: {set(agents())}"


def test_two_machine_sample_matches_the_role_table():
    """deploy/two-machines/zenohd.json5 (for the official zenohd) holds the access control dps router builds for
    the roster its README gives, and its processes join as TLS clients."""
    d = ROOT / "deploy" / "two-machines"
    roster = {"arr1": ["acoustic"], "cam1": ["vision"], "fusion": ["fusion"], "guard1": ["operator"],
              "monitor": ["monitor"], "robot": ["robot"], "router": ["router"]}
    shipped = zenoh.Config.from_json5((d / "zenohd.json5").read_text())
    built = zenoh.Config()  # through zenoh too, so both have its defaults filled in
    built.insert_json5("access_control", json.dumps(acl.zenoh_access_control("warehouse", roster)))
    assert json.loads(shipped.get_json("access_control")) == json.loads(built.get_json("access_control"))
    assert json.loads(shipped.get_json("transport/link/protocols")) == ["tls"]
    from common.config import read_mapping

    for f in ("fusion.yaml", "monitor.yaml", "vision.yaml"):  # (their site file gives the bus section)
        bus = BusConfig(**read_mapping(d / f)["bus"])
        assert bus.tls is not None and bus.mode == "client" and all(e.startswith("tls/") for e in bus.connect), f
    assert RouterConfig(**read_mapping(d / "router.yaml")).access_control is not None


def test_operator_command_line_tools_join_the_secured_router(secure_router, tmp_path):
    """``dps robot send`` and ``dps acoustic record`` with an operator's certificate (``--pki DIR --agent-id
    guard1``): the command reaches the robot's key, and the beamformed audio of the acoustic agent is recorded."""
    import sys

    import numpy as np

    from common import codec
    from common.messages import AudioChunk, RobotCommand
    from tests.conftest import child_env

    robot = secure_router.session("rob1")
    inbox = Inbox(robot, K.robot_cmd("rob1"))
    arr = secure_router.session("arr1")
    rec = spawn(["-m", "common.cli", "acoustic", "record", "--pki", str(secure_router.pki_dir), "--agent-id", "guard1",
                 "--connect", secure_router.endpoint, "--site", SITE, "--out", str(tmp_path / "wav"),
                 "--duration", "8"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(2.5)  # the recorder joins over TLS and subscribes
        cmd = subprocess.run([sys.executable, "-m", "common.cli", "robot", "send", "stop", "--robot", "rob1",
                              "--site", SITE, "--pki", str(secure_router.pki_dir), "--agent-id", "guard1",
                              "--connect", secure_router.endpoint, "--timeout-s", "2"],
                             capture_output=True, text=True, timeout=60, env=child_env(), cwd=ROOT)
        assert "sent stop" in cmd.stdout, cmd.stdout + cmd.stderr
        wait_until(lambda: inbox.payloads(), 10, "the operator's command at the robot")
        msg = codec.decode(inbox.payloads()[0], RobotCommand)
        assert msg.action == "stop" and msg.sender == "guard1"
        pcm = (np.sin(np.arange(1600) * 0.2) * 8000).astype("<i2").tobytes()
        for k in range(20):
            arr.put(K.audio("arr1"), codec.encode(AudioChunk(agent="arr1", t=time.time(), track_id=5,
                                                              rate_hz=16000, pcm=pcm)))
            time.sleep(0.1)
        out, _ = rec.communicate(timeout=30)
    finally:
        stop(rec)
        robot.close()
        arr.close()
    assert rec.returncode == 0, out
    wavs = list((tmp_path / "wav").glob("arr1_track5*.wav"))
    assert wavs and wavs[0].stat().st_size > 20 * 1600, out
