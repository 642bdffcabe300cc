"""The monitor's door against a real monitor process (issue 20, item 5): Host and Origin checked (DNS
rebinding, cross-site WebSocket), security headers, bounded WebSocket clients and idle ones dropped, request
bodies bounded, and every robot-command argument validated before anything reaches the bus."""

from __future__ import annotations

import contextlib
import http.client
import json
import socket
import time

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from tests.monitor.conftest import OPERATOR, wait_until

OP = {"X-DPS-Token": OPERATOR["token"]}
SITE_HOST = "monitor.site.test"
MONITOR_EXTRA = {"max_browsers": 3, "ws_idle_s": 2.0, "allowed_hosts": [SITE_HOST, "proxy.site.test:443"]}


def port_of(monitor) -> int:
    return int(monitor.url.rsplit(":", 1)[1])


def raw(monitor, method: str, path: str, headers: dict, body: bytes | None = None) -> tuple[int, dict, bytes]:
    """One request with exactly these headers (http.client adds Host only when not given)."""
    c = http.client.HTTPConnection("127.0.0.1", port_of(monitor), timeout=10)
    try:
        c.putrequest(method, path, skip_host="Host" in headers, skip_accept_encoding=True)
        for k, v in headers.items():
            c.putheader(k, v)
        if body is not None:
            c.putheader("Content-Length", str(len(body)))
        c.endheaders(body)
        r = c.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    finally:
        c.close()


def test_security_headers(monitor):
    for path in ("/", "/api/state", "/static/app.js", "/api/image/nobody/x"):
        status, h, _ = raw(monitor, "GET", path, {})
        assert status in (200, 404), path
        csp = h["content-security-policy"]
        assert "script-src 'self'" in csp and "unsafe-inline" not in csp and "frame-ancestors 'none'" in csp
        assert h["x-content-type-options"] == "nosniff" and h["x-frame-options"] == "DENY"
        assert h["referrer-policy"] == "no-referrer"
    _, _, page = raw(monitor, "GET", "/", {})
    assert b"<script>" not in page and b" on" not in page.replace(b" one", b"")  # no inline script or handler


def test_host_header_must_name_the_site(monitor):
    p = port_of(monitor)
    for host in (f"127.0.0.1:{p}", f"localhost:{p}", f"{SITE_HOST}:{p}", "proxy.site.test:443"):
        assert raw(monitor, "GET", "/api/state", {"Host": host})[0] == 200, host
    for host in (f"evil.example:{p}", "evil.example", f"127.0.0.1:{p + 1}", SITE_HOST, f"{SITE_HOST}.evil:{p}",
                 "", f"127.0.0.1:{p}@evil"):
        status, _, body = raw(monitor, "GET", "/api/state", {"Host": host})
        assert status == 403 and b"host" in body, host
    # HTTP/1.0 without any Host header
    s = socket.create_connection(("127.0.0.1", p), timeout=5)
    s.sendall(b"GET /api/state HTTP/1.0\r\n\r\n")
    assert s.recv(100).split(b" ")[1] == b"403"
    s.close()
    assert monitor.state()["status"]["rejected"].get("bad_host", 0) >= 8


def test_cross_site_origin_is_refused(monitor, cmd_watcher):
    p = port_of(monitor)
    ws_url = f"ws://127.0.0.1:{p}/ws"
    with pytest.raises(InvalidStatus) as e:
        connect(ws_url, origin="http://evil.example", open_timeout=5)
    assert e.value.response.status_code == 403
    for origin in (f"http://127.0.0.1:{p}", f"http://{SITE_HOST}:{p}", None):
        with connect(ws_url, origin=origin, open_timeout=5) as ws:
            assert json.loads(ws.recv(5))["type"] == "snapshot"
    body = json.dumps({"action": "stop"}).encode()
    status, _, _ = raw(monitor, "POST", "/api/robot/command",
                       {**OP, "Content-Type": "application/json", "Origin": "http://evil.example"}, body)
    assert status == 403
    status, _, reply = raw(monitor, "POST", "/api/robot/command",
                           {**OP, "Content-Type": "application/json", "Origin": f"http://127.0.0.1:{p}"}, body)
    assert status == 200
    rid = json.loads(reply)["request_id"]
    wait_until(lambda: cmd_watcher.messages(), 10, "the same-site command on the bus")
    assert [c.request_id for c in cmd_watcher.messages()] == [rid]  # the cross-site one never reached it


def test_websocket_clients_are_bounded_and_idle_ones_dropped(monitor):
    url = monitor.url.replace("http", "ws") + "/ws"
    stack = contextlib.ExitStack()
    socks = [stack.enter_context(connect(url, open_timeout=5)) for _ in range(3)]
    for ws in socks:
        assert json.loads(ws.recv(5))["type"] == "snapshot"
    with pytest.raises(InvalidStatus) as e:
        connect(url, open_timeout=5)
    assert e.value.response.status_code == 403
    # two stay silent, one pings like the page: after ws_idle_s (2 s) the silent ones are closed
    t0 = time.monotonic()
    closed = set()
    while time.monotonic() - t0 < 6 and len(closed) < 2:
        socks[0].send('{"type":"ping"}')
        for i, ws in enumerate(socks[1:], 1):
            if i not in closed:
                try:
                    while True:
                        ws.recv(0.3)
                except TimeoutError:
                    pass
                except Exception:  # ConnectionClosed
                    closed.add(i)
    dt = time.monotonic() - t0
    assert closed == {1, 2} and dt < 4.5, (closed, dt)
    socks[0].send('{"type":"ping"}')
    socks[0].recv(5)  # still served (batches keep coming: the 1 Hz status)
    with connect(url, open_timeout=5) as ws:  # a slot is free again
        assert json.loads(ws.recv(5))["type"] == "snapshot"
    stack.close()


def deep(n: int) -> bytes:
    return b'{"action": "goto_point", "args": ' + b"[" * n + b"]" * n + b"}"


@pytest.mark.parametrize("body,field", [
    ({"action": "goto_point", "args": {"x_m": 1e308, "y_m": 1.0}}, "args.x_m/y_m"),
    ({"action": "goto_point", "args": {"x_m": 2.0, "y_m": -40.0}}, "outside the site"),
    ({"action": "goto_point", "args": {"x_m": True, "y_m": 1.0}}, "args.x_m"),
    ({"action": "goto_point", "args": {"x_m": 10**400, "y_m": 1.0}}, "args.x_m"),
    ({"action": "patrol", "args": {"waypoints": [[1.0, 1.0], [1e308, 2.0]]}}, "args.waypoints[1]"),
    ({"action": "patrol", "args": {"waypoints": [[1.0, 1.0]] * 201}}, "args.waypoints"),
    ({"action": "patrol", "args": {"waypoints": [[1.0, 1.0, 3.0]]}}, "args.waypoints[0]"),
    ({"action": "nudge", "args": {"dx_m": 1e308, "dy_m": 0}}, "args.dx_m/dy_m"),
    ({"action": "goto_track", "args": {"track_id": 10**30}}, "args.track_id"),
    ({"action": "goto_track", "args": {"track_id": -1}}, "args.track_id"),
    ({"action": "look_at", "args": {}}, "args.bearing_deg"),
    ({"action": "look_at", "args": {"bearing_deg": 1e308}}, "args.bearing_deg"),
    ({"action": ["stop"]}, "action"),
    ({"action": "stop", "args": [1]}, "args"),
])
def test_bad_arguments_give_400_naming_the_field(monitor, body, field):
    status, reply = monitor.post("/api/robot/command", body, OP)
    assert status == 400 and field in reply["detail"], (body, status, reply)


def test_deep_large_and_non_finite_bodies(monitor, cmd_watcher):
    hdr = {**OP, "Content-Type": "application/json"}
    status, _, reply = raw(monitor, "POST", "/api/robot/command", hdr, deep(5000))
    assert status == 400 and b"nested" in reply
    status, _, reply = raw(monitor, "POST", "/api/robot/command", hdr,
                           b'{"action": "goto_point", "args": {"x_m": NaN, "y_m": Infinity}}')
    assert status == 400 and b"body" in reply
    status, _, reply = raw(monitor, "POST", "/api/robot/command", hdr, b'{"action": "stop", "pad": "' +
                           b"x" * 100_000 + b'"}')
    assert status == 413
    # without a token the body is not even read: 403, never 500, and fast
    t0 = time.monotonic()
    status, _, _ = raw(monitor, "POST", "/api/robot/command", {"Content-Type": "application/json"}, deep(200_000))
    assert status == 403 and time.monotonic() - t0 < 2
    status, _, _ = raw(monitor, "POST", "/api/robot/command", hdr, b"\xff\xfe not json")
    assert status == 400
    time.sleep(0.5)
    assert cmd_watcher.messages() == []  # none of them reached the robot


def test_wav_seconds_is_bounded(monitor):
    for q in ("seconds=1e308", "seconds=inf", "seconds=-1", "seconds=nan", "seconds=0"):
        status, reply = monitor.get(f"/api/tracks/7/audio.wav?{q}")
        assert status == 400 and "seconds" in reply["detail"], q
    status, reply = monitor.get("/api/tracks/99999999999999999999999999/audio.wav")
    assert status in (400, 404, 422)


def test_page_runs_under_its_csp(browser, monitor):
    """The page itself needs nothing its Content-Security-Policy forbids (no inline script or style, no eval),
    and keeps its WebSocket although the server drops clients silent for 2 s here (it pings at ws_ping_s)."""
    ctx = browser.new_context(viewport={"width": 1200, "height": 800})  # CSP enforced
    pg = ctx.new_page()
    problems: list[str] = []
    pg.on("console", lambda m: "Content Security Policy" in m.text and problems.append(m.text))
    pg.on("pageerror", lambda e: problems.append(str(e)))
    try:
        pg.goto(monitor.url + "/")
        pg.evaluate("() => { window.__csp = []; document.addEventListener('securitypolicyviolation', "
                    "(e) => window.__csp.push(e.violatedDirective + ' ' + e.blockedURI)); }")
        pg.wait_for_function("() => window.dps && window.dps.view !== null && window.dps.connected")
        time.sleep(3.0)  # > ws_idle_s
        assert pg.evaluate("() => window.dps.connected && window.dps.draws > 0 && window.dps.ws.readyState === 1")
        assert pg.evaluate("() => window.dps.wsOpens") == 1  # the same connection all along
        assert pg.evaluate("() => window.__csp") == [] and problems == []
    finally:
        ctx.close()


def test_look_at_reaches_the_robot_with_its_bearing(monitor, cmd_watcher):
    """The head's ``look_at`` (issue 23): a site-frame bearing passes the checks and is published as given."""
    status, reply = monitor.post("/api/robot/command", {"action": "look_at", "args": {"bearing_deg": 30.5}}, OP)
    assert status == 200, reply
    wait_until(lambda: any(getattr(m, "action", "") == "look_at" for m in cmd_watcher.messages()), 10, "look_at")
    cmd = next(m for m in cmd_watcher.messages() if getattr(m, "action", "") == "look_at")
    assert cmd.args == {"bearing_deg": 30.5}
