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
from tests.monitor.conftest import OPERATOR, SITE, artifact, wait_until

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
    time.sleep(1.5)
    wait_draws(page)
    later = drawn_tracks(page)
    for tid in range(1, N_TRACKS + 1):
        moved = math.dist(by_id[tid][1:3], later[tid][:2])
        assert moved > 0.3, (tid, by_id[tid], later[tid])  # 0.5 rad/s on a 1 m circle for >= 1.5 s
    shot2 = page.locator("#map").screenshot()
    assert shot1 != shot2
    page.screenshot(path=str(artifact("monitor.png")))


def test_raw_bearing_ray_drawn_at_sensor_heading_plus_z(page, scene):
    # cam1_mic sits at (2, 3) with heading 0.5 rad and reports z = 0.3 rad: the ray's site angle is 0.8 rad.
    page.wait_for_selector("#raw-cam1_mic")
    a = 0.8
    on_ray = [(2.0 + r * math.cos(a), 3.0 + r * math.sin(a)) for r in (1.6, 2.2, 2.6)]
    off_ray = [(2.0 + r * math.cos(a + 0.5), 3.0 + r * math.sin(a + 0.5)) for r in (1.6, 2.2, 2.6)]
    before = [pixel_at_site(page, *p) for p in on_ray]
    page.check("#raw-cam1_mic")
    wait_draws(page)
    after = [pixel_at_site(page, *p) for p in on_ray]
    off = [pixel_at_site(page, *p) for p in off_ray]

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
    time.sleep(1.0)
    assert cmd_watcher.messages() == []  # nothing reached the bus
    log = [json.loads(line) for line in monitor.command_log.read_text().splitlines()]
    assert log and all("refused" in r for r in log)


def test_operator_go_to_track_publishes_the_command(page, scene, monitor, cmd_watcher):
    page.fill("#login-token", OPERATOR["token"])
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


def test_killed_agent_shows_offline(page, publishers, monitor):
    victim = publishers.start("victim", "--no-tracks", "--rate-hz", "5")
    row = "#agents tr[data-agent='victim']"
    page.wait_for_selector(f"{row}[data-online='true']", timeout=20000)
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait(5)
    page.wait_for_selector(f"{row}[data-online='false']", timeout=10000)  # liveliness token gone
    assert "offline" in page.get_attribute(row, "class")
