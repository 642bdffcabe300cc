"""The monitoring station in headless Debian chromium, against real processes on a real Zenoh router.

Processes: a router (``dps router``), the monitor (``python -m fusion_server.monitor.server``), and test
publishers (``tests/monitor/publisher.py``: tracks on known circles, measurements, images, events).
"""

from __future__ import annotations

import json
import math
import os
import signal
import time

import numpy as np
import pytest

from common.messages import RobotReply
from tests.monitor.conftest import OPERATOR, SITE, USERS, artifact, wait_until

N_TRACKS = 3


@pytest.fixture(scope="module")
def scene(publishers, monitor, tmp_path_factory):
    truth = tmp_path_factory.mktemp("truth") / "truth.jsonl"
    publishers.start("cam1", "--tracks", str(N_TRACKS), "--rate-hz", "10", "--robot", "--truth-file", str(truth))
    wait_until(lambda: len(monitor.state()["tracks"]) >= N_TRACKS + 1, 20, "tracks at the monitor")
    return truth


def drawn_tracks(page) -> dict[int, tuple[float, float, str]]:
    raw = page.get_attribute("#map", "data-tracks") or "[]"
    return {i: (x, y, s) for i, x, y, s in json.loads(raw)}


def pixel_at_site(page, x_m: float, y_m: float) -> list[int]:
    """RGBA of the canvas pixel at site point (x_m, y_m), read in the page."""
    return page.evaluate(
        """([x, y]) => { const c = document.getElementById('map'), g = c.getContext('2d');
             const dpr = window.devicePixelRatio || 1, [px, py] = window.dps.toScreen(x, y);
             return Array.from(g.getImageData(Math.round(px * dpr), Math.round(py * dpr), 1, 1).data); }""",
        [x_m, y_m])


def brightest_near_site(page, x_m: float, y_m: float) -> list[int]:
    """RGBA of the brightest canvas pixel in the 3 x 3 block around site point (x_m, y_m): a 1.2 px line drawn
    through the point covers at least one of them fully, whatever its antialiasing at the centre pixel."""
    return page.evaluate(
        """([x, y]) => { const c = document.getElementById('map'), g = c.getContext('2d');
             const dpr = window.devicePixelRatio || 1, [px, py] = window.dps.toScreen(x, y);
             const d = g.getImageData(Math.round(px * dpr) - 1, Math.round(py * dpr) - 1, 3, 3).data;
             let best = [0, 0, 0, 0];
             for (let i = 0; i < d.length; i += 4) if (d[i] + d[i + 1] + d[i + 2] > best[0] + best[1] + best[2])
               best = [d[i], d[i + 1], d[i + 2], d[i + 3]];
             return best; }""",
        [x_m, y_m])


def track_on_screen(page, tid: int) -> list[float]:
    """CSS-pixel position of track ``tid`` on the map canvas, as the page maps it."""
    return page.evaluate("(id) => { const t = window.dps.view.tracks[String(id)]; "
                         "return window.dps.toScreen(t.x_m, t.y_m); }", tid)


def wait_draws(page, n: int = 2) -> None:
    d0 = int(page.get_attribute("#map", "data-draws") or 0)
    page.wait_for_function(f"+document.getElementById('map').dataset.draws >= {d0 + n}")


def test_tracks_appear_on_the_map_and_move(page, scene):
    page.wait_for_function(f"JSON.parse(document.getElementById('map').dataset.tracks || '[]').length > {N_TRACKS}")
    # Same frame: the positions the canvas was drawn with, and its pixels there (a filled track dot). Another
    # track's label may cover a dot while two tracks cross, so each dot must show in one of a few frames.
    frame_js = """() => { const c = document.getElementById('map'), g = c.getContext('2d');
        const dpr = window.devicePixelRatio || 1;
        return JSON.parse(c.dataset.tracks).map(([id, x, y, s]) => { const [px, py] = window.dps.toScreen(x, y);
          const rgba = Array.from(g.getImageData(Math.round(px * dpr), Math.round(py * dpr), 1, 1).data);
          return [id, x, y, s, rgba]; }); }"""
    first = page.evaluate(frame_js)
    by_id = {r[0]: r for r in first}
    assert set(range(1, N_TRACKS + 1)) <= set(by_id) and 900 in by_id

    def red_dot(rgba) -> bool:  # confirmed tracks: filled dot #ff6a5a under the centre
        r, g, b, _ = rgba
        return abs(r - 255) < 30 and abs(g - 106) < 40 and abs(b - 90) < 40

    seen = {tid: red_dot(by_id[tid][4]) for tid in (1, 2)}
    for _ in range(10):
        if all(seen.values()):
            break
        wait_draws(page, 3)
        for r in page.evaluate(frame_js):
            if r[0] in seen:
                seen[r[0]] = seen[r[0]] or red_dot(r[4])
    assert all(seen.values()), (seen, by_id)
    assert by_id[3][3] == "tentative"
    # Independent truth: every drawn trail point lies on its publisher's circle (radius 1 m, mm rounding).
    view = page.evaluate("window.dps.view.tracks")
    for tid in range(1, N_TRACKS + 1):
        i = tid - 1
        cx = 1.5 + (1.5 * i) % 5.0
        cy = 3.0 + 0.4 * (i % 3) - 0.4
        trail = np.array(view[str(tid)]["trail"])
        assert len(trail) >= 3
        radius = np.hypot(trail[:, 0] - cx, trail[:, 1] - cy)
        np.testing.assert_allclose(radius, 1.0, atol=2e-3)
    # ... and the displayed state is exactly what was published at that capture time.
    truth = {(r["id"], r["t"]): r for r in map(json.loads, scene.read_text().splitlines()) if r}
    for tid in range(1, N_TRACKS + 1):
        tr = view[str(tid)]
        rec = truth[(tid, tr["t"])]
        assert (tr["x_m"], tr["y_m"]) == pytest.approx((rec["x_m"], rec["y_m"]), abs=1e-9)
    shot1 = page.locator("#map").screenshot()
    # the drawn tracks move: 0.5 rad/s on a 1 m circle is a 0.3 m chord after 0.6 s (deadline 10 s)
    start = json.dumps({str(tid): by_id[tid][1:3] for tid in range(1, N_TRACKS + 1)})
    page.wait_for_function(
        """(start) => { const now = Object.fromEntries(JSON.parse(document.getElementById('map').dataset.tracks)
             .map(([id, x, y]) => [String(id), [x, y]]));
           return Object.entries(start).every(([id, [x, y]]) => now[id] && Math.hypot(now[id][0] - x, now[id][1] - y) > 0.3); }""",
        arg=json.loads(start), timeout=10000)
    later = drawn_tracks(page)
    for tid in range(1, N_TRACKS + 1):
        assert math.dist(by_id[tid][1:3], later[tid][:2]) > 0.3, (tid, by_id[tid], later[tid])
    shot2 = page.locator("#map").screenshot()
    assert shot1 != shot2
    page.screenshot(path=str(artifact("monitor.png")))


def test_raw_bearing_ray_drawn_at_sensor_heading_plus_z(page, scene):
    # cam1_mic sits at (2, 3) with heading 0.5 rad and reports z = 0.3 rad: the ray's site angle is 0.8 rad.
    page.wait_for_selector("#raw-cam1_mic")
    a = 0.8
    on_ray = [(2.0 + r * math.cos(a), 3.0 + r * math.sin(a)) for r in (1.6, 2.2, 2.6)]
    off_ray = [(2.0 + r * math.cos(a + 0.5), 3.0 + r * math.sin(a + 0.5)) for r in (1.6, 2.2, 2.6)]
    before = [brightest_near_site(page, *p) for p in on_ray]
    page.check("#raw-cam1_mic")
    wait_draws(page)
    after = [brightest_near_site(page, *p) for p in on_ray]
    off = [brightest_near_site(page, *p) for p in off_ray]

    def orange(px):  # the ray colour rgb(233, 162, 59), dimmed by antialiasing on a 1-px line
        r, g, b = px[:3]
        return r > 1.2 * g and g > 1.5 * b and r - b > 60

    assert not any(orange(px) for px in before), before
    assert all(orange(px) for px in after), after
    assert not any(orange(px) for px in off), off
    page.check("#raw-cam1")
    wait_draws(page)
    assert page.evaluate("window.dps.rawOn['cam1'] && window.dps.rawOn['cam1_mic']")


def test_images_panel_shows_closeup_with_score_and_thumbnail(page, scene):
    closeup, thumb = "figure[data-key='robot/closeup']", "figure[data-key='cam1/thumbnail']"
    for fig in (closeup, thumb):
        page.wait_for_function(f"document.querySelector(\"{fig} img\")?.naturalWidth === 128")
    assert "match 0.87" in page.inner_text(f"{closeup} figcaption")
    assert "#1" in page.inner_text(f"{closeup} figcaption")
    assert "cam1 thumbnail" in page.inner_text(f"{thumb} figcaption")
    # the close-up comes first in the panel
    assert page.evaluate("document.querySelector('#images figure').dataset.key") == "robot/closeup"


def test_event_click_selects_and_centres_its_track(page, scene):
    page.wait_for_selector("#events li[data-track-id='1'], #events li[data-track-id='2']", timeout=15000)
    li = page.locator("#events li[data-track-id='1'], #events li[data-track-id='2']").first
    tid = int(li.get_attribute("data-track-id"))
    li.click()
    assert page.evaluate("window.dps.selected") == tid
    sel = track_on_screen(page, tid)
    box = page.locator("#map").bounding_box()
    # centred at the click; the track keeps walking (0.5 m/s) so allow a few cm on screen
    assert abs(sel[0] - box["width"] / 2) < 40 and abs(sel[1] - box["height"] / 2) < 40
    assert f"#{tid}" in page.inner_text("#selected-info")


def test_click_on_a_lost_track_event_shows_where_it_ended(page, scene, publishers):
    publishers.start("cam3", "--tracks", "1", "--id-base", "50", "--lose-after-s", "1.5")
    row = "#events li[data-kind='track_lost'][data-track-id='50']"
    page.wait_for_selector(row, timeout=20000)
    page.wait_for_function("window.dps.view.lost['50'] && !window.dps.view.tracks['50']")
    page.click(row)
    last = page.evaluate("window.dps.view.lost['50']")
    assert page.evaluate("window.dps.selected") == 50
    assert "#50 lost at" in page.inner_text("#selected-info")
    x, y = track_xy = page.evaluate("(t) => window.dps.toScreen(t.x_m, t.y_m)", last)
    box = page.locator("#map").bounding_box()
    assert abs(x - box["width"] / 2) < 2 and abs(y - box["height"] / 2) < 2, track_xy  # centred on its end
    assert len(last["trail"]) >= 3


def test_zoom_and_pan(page, scene):
    box = page.locator("#map").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    s0 = page.evaluate("window.dps.cam.s")
    page.mouse.move(cx, cy)
    page.mouse.wheel(0, -400)
    page.wait_for_function(f"window.dps.cam.s > {s0 * 1.2}")
    ox0 = page.evaluate("window.dps.cam.ox")
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 60, cy, steps=5)
    page.mouse.move(cx + 120, cy, steps=5)
    page.mouse.up()
    dpr = page.evaluate("window.devicePixelRatio")
    assert page.evaluate("window.dps.cam.ox") - ox0 == pytest.approx(120 * dpr, abs=2)


def test_viewer_cannot_command_the_robot(page, scene, monitor, cmd_watcher):
    assert monitor.get("/api/whoami")[1]["role"] == "viewer"
    page.click("#btn-patrol")
    page.wait_for_function("document.getElementById('cmd-state').dataset.state === 'refused'")
    page.click("#btn-stop")
    page.wait_for_function("document.getElementById('cmd-state').textContent.startsWith('stop: refused')")
    status, body = monitor.post("/api/robot/command", {"action": "stop"})
    assert status == 403 and "operator" in body["detail"]
    status, _ = monitor.post("/api/robot/command", {"action": "stop"}, {"X-DPS-Token": "guess-guess"})
    assert status == 403
    status, _ = monitor.post("/api/robot/command", {"action": "home"}, {"Authorization": "Bearer nope-nope"})
    assert status == 403
    # barrier: an operator's command sent after the refused ones; once it is on the bus, anything the refused
    # requests had published would have arrived before it (same monitor, same router, in order)
    status, body = monitor.post("/api/robot/command", {"action": "stop"}, {"X-DPS-Token": OPERATOR["token"]})
    assert status == 200
    wait_until(lambda: cmd_watcher.messages(), 10, "the operator's command on the bus")
    assert [c.request_id for c in cmd_watcher.messages()] == [body["request_id"]]  # nothing else reached the bus
    log = [json.loads(line) for line in monitor.command_log.read_text().splitlines()]
    assert log[-1]["request_id"] == body["request_id"] and log[:-1] and all("refused" in r for r in log[:-1])


def test_operator_go_to_track_publishes_the_command(page, scene, monitor, cmd_watcher):
    page.fill("#login-name", "alice")
    page.fill("#login-password", USERS["alice"][1])
    page.click("#login-btn")
    page.wait_for_function("document.getElementById('role-badge').textContent === 'operator alice'")
    # click the (slowly moving) tracks until track 1 is selected
    box = page.locator("#map").bounding_box()
    for _ in range(10):
        x, y = track_on_screen(page, 1)
        page.mouse.click(box["x"] + x, box["y"] + y)
        if page.evaluate("window.dps.selected") == 1:
            break
    assert page.evaluate("window.dps.selected") == 1
    page.click("#btn-goto")
    wait_until(lambda: cmd_watcher.messages(), 10, "command on the bus")
    cmd = cmd_watcher.messages()[0]
    assert type(cmd).__name__ == "RobotCommand"
    assert cmd.action == "goto_track" and cmd.sender == "monitor" and cmd.args == {"track_id": 1}
    page.wait_for_function("document.getElementById('cmd-state').dataset.state === 'sent'")
    # The robot's side of the protocol: replies matched by request_id drive the shown state until done.
    key = f"dps/{SITE}/robot/robot/reply"
    for state, prog in (("accepted", 0.0), ("running", 0.4)):
        cmd_watcher.put(key, RobotReply(request_id=cmd.request_id, t=time.time(), state=state, progress=prog))
        page.wait_for_function(f"document.getElementById('cmd-state').dataset.state === '{state}'")
    assert "40 %" in page.inner_text("#cmd-state")
    cmd_watcher.put(key, RobotReply(request_id=cmd.request_id, t=time.time(), state="done", detail="arrived"))
    page.wait_for_function("document.getElementById('cmd-state').dataset.state === 'done'")
    assert "arrived" in page.inner_text("#cmd-state")
    # logged with who sent it
    log = [json.loads(line) for line in monitor.command_log.read_text().splitlines()]
    sent = [r for r in log if r.get("request_id") == cmd.request_id]
    assert sent and sent[0]["operator"] == "alice" and sent[0]["action"] == "goto_track"
    # ... and on the timeline, through the bus (the monitor's robot_command Event names the operator)
    page.wait_for_selector("#events li[data-kind='robot_command']:has-text('alice: goto_track track_id=1')")
    # the raw request with the token works too; a nudge is clamped to nudge_max_m
    status, body = monitor.post("/api/robot/command", {"action": "nudge", "args": {"dx_m": 3.0, "dy_m": 4.0}},
                                {"X-DPS-Token": OPERATOR["token"]})
    assert status == 200 and math.hypot(body["args"]["dx_m"], body["args"]["dy_m"]) == pytest.approx(1.0)
    status, body = monitor.post("/api/robot/command", {"action": "dance"}, {"X-DPS-Token": OPERATOR["token"]})
    assert status == 400 and "action" in body["detail"]


ROW = "#agents tr[data-agent='{}']"


def flip_time(page, agent: str, online: bool, after: float, timeout_s: float) -> float:
    """UNIX time at which the page's agents table first showed ``agent`` with ``online`` after ``after``
    (recorded by the page when it rendered the change, so the test's polling delay does not count)."""
    js = "([a, on, t0]) => window.dps.agentFlips.filter((f) => f.agent === a && f.online === on && f.t >= t0)"
    page.wait_for_function(js + ".length > 0", arg=[agent, online, after], timeout=timeout_s * 1000)
    return page.evaluate(js + "[0].t", [agent, online, after])


def test_killed_agent_shows_offline_within_2_s(page, publishers, monitor):
    victim = publishers.start("victim", "--no-tracks", "--rate-hz", "5")
    row = ROW.format("victim")
    page.wait_for_selector(f"{row}[data-online='true']", timeout=20000)
    assert page.get_attribute(row, "data-display") == "online"
    os.kill(victim.pid, signal.SIGKILL)
    t_kill = time.time()
    victim.wait(5)
    t_off = flip_time(page, "victim", False, t_kill - 0.05, 10)
    print(f"victim: offline shown {t_off - t_kill:.2f} s after kill -9")
    assert t_off - t_kill <= 2.0, f"offline shown {t_off - t_kill:.2f} s after kill -9"
    assert "offline" in page.get_attribute(row, "class")
    page.wait_for_selector("#health .h-item[data-agent='victim'][data-kind='offline']", timeout=5000)
    assert page.inner_text("#health .h-item[data-agent='victim']").startswith("victim is offline: no status for")


def test_stopped_agent_shows_offline_within_2_s_and_its_track_stale(page, publishers, monitor):
    """SIGSTOP: the liveliness token lingers for Zenoh's 10 s lease; the statuses stop at once."""
    p = publishers.start("sleeper", "--tracks", "1", "--id-base", "80", "--at", "1.0,5.3", "--rate-hz", "10")
    row = ROW.format("sleeper")
    page.wait_for_selector(f"{row}[data-online='true']", timeout=20000)
    page.wait_for_function("window.dps.view.tracks['80'] && window.dps.trackStyle(window.dps.view.tracks['80']) === 'confirmed'",
                           timeout=10000)
    os.kill(p.pid, signal.SIGSTOP)
    try:
        t_stop = time.time()
        t_off = flip_time(page, "sleeper", False, t_stop - 0.05, 10)
        print(f"sleeper: offline shown {t_off - t_stop:.2f} s after SIGSTOP")
        assert t_off - t_stop <= 2.0, f"offline shown {t_off - t_stop:.2f} s after SIGSTOP"
        assert page.get_attribute(row, "data-display") == "offline"
        # its track is no longer republished: drawn stale (never as confirmed), then dropped
        page.wait_for_function("JSON.parse(document.getElementById('map').dataset.trackInfo || '{}')['80']?.style === 'stale'",
                               timeout=5000)
        assert "stale" in page.evaluate("JSON.parse(document.getElementById('map').dataset.trackInfo)['80'].label")
        page.wait_for_function("!window.dps.view.tracks['80']", timeout=15000)  # track_timeout_s 6 s
        st = monitor.get("/api/health")[1]
        assert st["agents"]["sleeper"]["online"] is False
        assert any(i["agent"] == "sleeper" and i["kind"] == "offline" for i in st["items"])
    finally:
        os.kill(p.pid, signal.SIGCONT)
    t_cont = time.time()
    flip_time(page, "sleeper", True, t_cont - 0.05, 10)
    page.wait_for_selector(f"{row}[data-online='true']", timeout=5000)
    page.wait_for_function("window.dps.view.tracks['80'] && window.dps.trackStyle(window.dps.view.tracks['80']) === 'confirmed'",
                           timeout=10000)


def test_failed_agent_named_with_its_reason(page, publishers, monitor):
    p = publishers.start("array1", "--no-tracks", "--state", "failed", "--reason", "espeak-ng missing",
                         "--exit-after-s", "1.5")
    item = "#health .h-item[data-agent='array1'][data-kind='failed']"
    page.wait_for_selector(item, timeout=20000)
    assert page.inner_text(item) == "array1 failed at start: espeak-ng missing"
    assert page.get_attribute("#health", "data-worst") == "bad"
    row = ROW.format("array1")
    assert page.get_attribute(row, "data-display") == "failed"
    assert "espeak-ng missing" in page.inner_text("#agents tr[data-reason-of='array1']")
    assert p.wait(20) == 1
    # the process has gone: still shown failed with its reason (not merely offline)
    page.wait_for_selector(f"{row}[data-online='false']", timeout=10000)
    assert page.inner_text(item) == "array1 failed at start: espeak-ng missing"
    assert page.get_attribute(row, "data-display") == "failed"
    items = monitor.get("/api/health")[1]["items"]
    assert {"level": "bad", "agent": "array1", "kind": "failed",
            "text": "array1 failed at start: espeak-ng missing"} in items
    assert monitor.state()["health"] == items or any(i["agent"] == "array1" for i in monitor.state()["health"])


def test_coasting_track_drawn_as_coasting_with_its_age(page, scene, publishers):
    pub = publishers.start("fus2", "--tracks", "1", "--id-base", "70", "--at", "6.0,5.2", "--coast", "--sva",
                           "--rate-hz", "10")
    info_js = "JSON.parse(document.getElementById('map').dataset.trackInfo || '{}')['70']"
    page.wait_for_function(f"{info_js}?.style === 'coasting' && {info_js}.age_s > 1.0", timeout=20000)
    age_js = "[window.dps.trackAge(window.dps.view.tracks['70']), Date.now() / 1000]"
    a1, w1 = page.evaluate(age_js)
    label = page.evaluate(f"{info_js}.label")
    assert label.startswith("#70 coasting ") and label.endswith(" s"), label
    wait_draws(page, 3)
    page.wait_for_function(f"{info_js}.age_s > {a1 + 1.0}", timeout=10000)
    a2, w2 = page.evaluate(age_js)
    # the age is the publisher's time since its start (attrs age_s) plus the time since reception: it grows
    # with the wall clock (jitter: the publication period 0.1 s and the server-offset estimate)
    assert a2 - a1 == pytest.approx(w2 - w1, abs=0.25)
    # drawn differently: a hollow, dashed amber marker (no filled dot), unlike a confirmed track
    centre = pixel_at_site(page, 6.0, 5.2)
    assert sum(centre[:3]) < 200, centre
    # and the selected text says it
    x, y = track_on_screen(page, 70)
    box = page.locator("#map").bounding_box()
    page.mouse.click(box["x"] + x, box["y"] + y)
    page.wait_for_function("window.dps.selected === 70")
    assert "coasting" in page.inner_text("#selected-info")
    # the three-pane SVA thumbnail shows one pane at a time, switches, and enlarges on a click
    fig = "figure[data-key='fus2/thumbnail']"
    page.wait_for_function(f"document.querySelector(\"{fig} img\")?.naturalWidth === 384", timeout=15000)
    assert page.get_attribute(fig, "data-pane") == "frame"
    assert page.locator(f"{fig} .panes button").all_inner_texts() == ["frame", "foreground", "history"]
    page.click(f"{fig} .panes button[data-pane='history']")
    assert page.get_attribute(fig, "data-pane") == "history"
    vbox = page.locator(f"{fig} .pane-view").bounding_box()
    assert vbox["width"] / vbox["height"] == pytest.approx(128 / 96, rel=0.05)  # one 128 x 96 pane, not three
    page.click(f"{fig} .pane-view")
    page.wait_for_selector("#lightbox:not([hidden])")
    lb = page.locator("#lightbox img").bounding_box()
    assert lb["width"] > 2 * vbox["width"]
    page.keyboard.press("Escape")
    page.wait_for_selector("#lightbox", state="hidden")
    pub.terminate()


def test_small_window_keeps_agents_and_events_reachable(browser, monitor, scene):
    ctx = browser.new_context(viewport={"width": 1400, "height": 860}, bypass_csp=True)  # eval in waits
    pg = ctx.new_page()
    try:
        pg.goto(monitor.url + "/")
        pg.wait_for_function("window.dps && window.dps.view !== null && window.dps.connected")
        pg.wait_for_selector("#agents tr[data-agent='cam1']", timeout=10000)
        pg.set_viewport_size({"width": 1024, "height": 700})
        # the map is refitted: the whole site plan is inside the canvas again
        pg.wait_for_function("+document.getElementById('map').dataset.fitW === document.getElementById('map').width")
        wait_draws(pg)
        cb = pg.locator("#map").bounding_box()
        x0, y0, x1, y1 = pg.evaluate("window.dps.view.site.bounds")
        for cx, cy in ((x0, y0), (x1, y1), (x0, y1), (x1, y0)):
            px, py = pg.evaluate("([x, y]) => window.dps.toScreen(x, y)", [cx, cy])
            assert 0 <= px <= cb["width"] and 0 <= py <= cb["height"], (cx, cy, px, py, cb)
        for sel in ("#agents-panel", "#events-panel", "#agents tr[data-agent='cam1']", "#events li"):
            loc = pg.locator(sel).first
            loc.evaluate("e => e.scrollIntoView({block: 'center'})")  # where a user scrolls it to read it
            b = loc.bounding_box()
            assert b and b["y"] >= 0 and b["y"] + min(b["height"], 40) <= 700 and b["x"] + 40 <= 1024, (sel, b)
            hit = pg.evaluate("([x, y, s]) => !!document.elementFromPoint(x, y)?.closest(s)",
                              [b["x"] + 10, b["y"] + min(b["height"], 40) / 2, sel.split(" ")[0]])
            assert hit, f"{sel} is covered"
        # the status bar wraps instead of cutting its items off, and names the fusion server once
        for sp in pg.locator("#statusbar span").all():
            if sp.inner_text():
                b = sp.bounding_box()
                assert b["x"] + b["width"] <= 1024 + 0.5 and b["y"] + b["height"] <= 700 + 0.5, (sp.inner_text(), b)
        assert "fusion fusion" not in pg.inner_text("#statusbar")
        pg.screenshot(path=str(artifact("monitor-1024x700.png")))
    finally:
        ctx.close()
