"""The monitor over HTTPS (issue 20, item 5): ``tls: self_signed`` makes a certificate naming the monitor's
addresses, ``tls: {cert, key}`` serves a given one; the session cookie is Secure, HSTS is sent, wss works, and
plain HTTP gets no page. The client verifies the certificate with Python's ssl module (an independent peer)."""

from __future__ import annotations

import http.client
import json
import ssl
import stat
import subprocess
from pathlib import Path

import pytest
import yaml
from websockets.sync.client import connect

from tests.conftest import free_port, spawn, stop, wait_tcp, wait_until
from tests.monitor.conftest import SITE, USERS, add_user


def start(mod_router: str, d: Path, tls) -> tuple[subprocess.Popen, int]:
    port = free_port()
    cfg = {"agent_id": "monitor_tls", "site": SITE, "bus": {"mode": "client", "connect": [mod_router]},
           "tls": tls, "status_period_s": 0.5}
    path = d / "monitor.yaml"
    path.write_text(yaml.safe_dump(cfg))
    add_user(path, "alice", *USERS["alice"])
    proc = spawn(["-m", "fusion_server.monitor.server", "--config", str(path), "--port", str(port)],
                 stdout=open(d / "monitor.out", "w"), stderr=subprocess.STDOUT)
    wait_tcp(port, 30)
    return proc, port


def https(port: int, ca: Path, method: str = "GET", path: str = "/api/state", body: dict | None = None,
          headers: dict | None = None) -> tuple[int, http.client.HTTPMessage, bytes]:
    ctx = ssl.create_default_context(cafile=str(ca))  # verifies the chain and that it names 127.0.0.1
    c = http.client.HTTPSConnection("127.0.0.1", port, context=ctx, timeout=10)
    try:
        c.request(method, path, body=None if body is None else json.dumps(body),
                  headers={"Content-Type": "application/json", **(headers or {})})
        r = c.getresponse()
        return r.status, r.headers, r.read()
    finally:
        c.close()


@pytest.fixture(scope="module")
def self_signed_monitor(mod_router, tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    proc, port = start(mod_router, d, "self_signed")
    ca = d / "monitor_tls" / "cert.pem"
    wait_until(lambda: ca.exists(), 20, "the self-signed certificate")
    wait_until(lambda: https(port, ca)[0] == 200, 20, "the monitor over HTTPS")
    yield port, ca, d
    stop(proc)


def test_self_signed_certificate_names_the_monitor(self_signed_monitor):
    port, ca, d = self_signed_monitor
    from cryptography import x509

    cert = x509.load_pem_x509_certificate(ca.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} >= {"127.0.0.1", "::1"}
    assert stat.S_IMODE((d / "monitor_tls" / "key.pem").stat().st_mode) == 0o600
    status, headers, body = https(port, ca, path="/")
    assert status == 200 and b"DPS monitoring station" in body
    assert headers["Strict-Transport-Security"].startswith("max-age=")
    with pytest.raises(ssl.SSLCertVerificationError):  # not trusted without its certificate
        http.client.HTTPSConnection("127.0.0.1", port, context=ssl.create_default_context(), timeout=5).request(
            "GET", "/")


def test_session_cookie_is_secure_over_https(self_signed_monitor):
    port, ca, _ = self_signed_monitor
    status, headers, body = https(port, ca, "POST", "/api/login", {"name": "alice", "password": USERS["alice"][1]})
    assert status == 200 and json.loads(body)["role"] == "operator"
    cookie = next(h for h in headers.get_all("Set-Cookie") if h.startswith("dps_session="))
    attrs = {a.strip().lower() for a in cookie.split(";")[1:]}
    assert {"secure", "httponly", "samesite=strict"} <= attrs


def test_wss_and_no_plain_http(self_signed_monitor):
    port, ca, _ = self_signed_monitor
    ctx = ssl.create_default_context(cafile=str(ca))
    with connect(f"wss://127.0.0.1:{port}/ws", ssl=ctx, origin=f"https://127.0.0.1:{port}", open_timeout=5) as ws:
        assert json.loads(ws.recv(5))["type"] == "snapshot"
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    with pytest.raises((http.client.HTTPException, ConnectionError, OSError)):
        c.request("GET", "/api/state")
        r = c.getresponse()
        assert r.status != 200
        raise http.client.HTTPException(f"plain HTTP answered {r.status}")


def test_given_certificate_is_served(mod_router, tmp_path):
    from fusion_server.monitor.tls import self_signed

    cert, key = self_signed(tmp_path / "site", ["127.0.0.1", "localhost"])  # stands in for the site's
    d = tmp_path / "mon"
    d.mkdir()
    proc, port = start(mod_router, d, {"cert": str(cert), "key": str(key)})
    try:
        wait_until(lambda: https(port, cert)[0] == 200, 20, "the monitor over HTTPS with the given certificate")
        assert not (d / "monitor_tls").exists()
    finally:
        stop(proc)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"tls": {"cert": "missing.pem", "key": "missing.key"}}))
    p = spawn(["-m", "fusion_server.monitor.server", "--config", str(bad), "--port", str(free_port())],
              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 2 and "tls.cert" in out
