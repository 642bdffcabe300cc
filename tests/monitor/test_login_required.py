"""``anonymous_view: false``: nothing of the site without a login (viewer or operator), in HTTP, on the
WebSocket and in the page; the page itself and the login stay reachable."""

from __future__ import annotations

import json

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from tests.monitor.conftest import OPERATOR, USERS, Client

MONITOR_EXTRA = {"anonymous_view": False}


def test_nothing_without_a_login(monitor):
    anon = Client(monitor.url)
    for path in ("/api/state", "/api/health", "/api/image/cam1/thumbnail", "/api/tracks/1/audio.wav"):
        status, body = anon.request("GET", path)
        assert status == 401 and "log in" in body["detail"], path
    import urllib.request

    assert b"login-form" in urllib.request.urlopen(monitor.url + "/").read()  # the page and its login: open
    assert anon.request("GET", "/api/whoami")[1]["may_view"] is False
    url = monitor.url.replace("http", "ws") + "/ws"
    with pytest.raises(InvalidStatus) as e:
        connect(url, open_timeout=5)
    assert e.value.response.status_code == 403
    v = Client(monitor.url)
    v.login("victor")
    assert v.request("GET", "/api/state")[0] == 200 and v.request("GET", "/api/whoami")[1]["may_view"] is True
    cookie = "; ".join(f"{c.name}={c.value}" for c in v.jar)
    with connect(url, additional_headers={"Cookie": cookie}, open_timeout=5) as ws:
        assert json.loads(ws.recv(5))["type"] == "snapshot"
    assert Client(monitor.url).request("GET", "/api/state", headers={"X-DPS-Token": OPERATOR["token"]})[0] == 200


def test_page_shows_the_site_only_after_login(browser, monitor):
    ctx = browser.new_context(viewport={"width": 1200, "height": 800}, bypass_csp=True)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    try:
        pg.goto(monitor.url + "/")
        pg.wait_for_function("document.getElementById('st-ws').textContent === 'page: log in to see the site'")
        pg.wait_for_timeout(1500)
        assert pg.evaluate("window.dps.view === null && !window.dps.connected && window.dps.wsOpens === undefined")
        pg.fill("#login-name", "victor")
        pg.fill("#login-password", USERS["victor"][1])
        pg.click("#login-btn")
        pg.wait_for_function("window.dps.view !== null && window.dps.connected", timeout=10000)
        assert pg.inner_text("#role-badge") == "viewer victor"
        pg.click("#logout-btn")
        pg.wait_for_function("!window.dps.connected && window.dps.ws === null", timeout=10000)
        pg.wait_for_timeout(1500)
        assert pg.evaluate("!window.dps.connected && window.dps.wsOpens === 1")  # no reconnect after logout
    finally:
        ctx.close()
    assert not errors, errors
