"""The monitor's event history (issue 22 item 4): events kept on disk in SQLite, shown after a page reload and after
a monitor restart, filtered by kind and time, each linked to the recording that covers its time (a real MCAP file
in the recordings directory); the page's history panel shows them as text (a real monitor process, a real router,
chromium)."""

from __future__ import annotations

import subprocess
import time

import pytest
import yaml

from tests.monitor.conftest import SITE, BusWatcher, Monitor, free_port, spawn, stop, wait_tcp, wait_until


def _write_mcap(path, t0_s: float) -> None:
    """A small real MCAP file (what dps record writes), one channel, a few messages from t0."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name="Event", encoding="jsonschema", data=b'{"type": "object"}')
        cid = w.register_channel(topic=f"dps/{SITE}/events", message_encoding="json", schema_id=sid)
        for k in range(3):
            ns = int((t0_s + k) * 1e9)
            w.add_message(channel_id=cid, log_time=ns, publish_time=ns, data=b'{"kind": "x"}')
        w.finish()


class _Proc:
    def __init__(self, cfg_path, port):
        self.cfg_path, self.port = cfg_path, port
        self.proc = None

    def start(self):
        self.out = open(self.cfg_path.with_suffix(".out"), "a")
        self.proc = spawn(["-m", "fusion_server.monitor.server", "--config", str(self.cfg_path), "--port",
                           str(self.port)], stdout=self.out, stderr=subprocess.STDOUT)
        wait_tcp(self.port, 30)
        m = Monitor(f"http://127.0.0.1:{self.port}", self.proc, {}, None)
        wait_until(lambda: m.get("/api/whoami")[0] == 200, 20, "monitor HTTP")
        return m

    def stop(self):
        stop(self.proc)
        self.out.close()


@pytest.fixture(scope="module")
def history_monitor(mod_router, tmp_path_factory):
    d = tmp_path_factory.mktemp("history")
    (d / "rec").mkdir()
    t0 = float(int(time.time() - 5))
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(t0))
    rec = d / "rec" / f"dps-{stamp}-0000.mcap"  # written by the test once the events are sent (a live recording)
    cfg = {"agent_id": "monitor", "site": SITE, "bus": {"mode": "client", "connect": [mod_router]},
           "status_period_s": 0.5, "recordings_dir": "rec"}
    path = d / "monitor.yaml"
    path.write_text(yaml.safe_dump(cfg))
    p = _Proc(path, free_port())
    yield p, d, rec, t0
    if p.proc is not None and p.proc.poll() is None:
        p.stop()


def test_events_are_kept_on_disk_filtered_and_linked_to_the_recording(history_monitor, mod_router, browser):
    from common.messages import Event

    proc, d, rec, rec_t0 = history_monitor
    m = proc.start()
    w = BusWatcher(mod_router, f"dps/{SITE}/__none__")
    try:
        time.sleep(0.5)
        now = time.time()
        w.put(f"dps/{SITE}/events", Event(t=now - 100, kind="track_lost", track_id=4, text="old loss",
                                          source="fusion"))
        w.put(f"dps/{SITE}/events", Event(t=now, kind="intruder", track_id=7, text="<img src=x onerror=alert(1)>",
                                          source="fusion"))
        w.put(f"dps/{SITE}/events", Event(t=now + 0.1, kind="track_lost", track_id=7, text="lost #7",
                                          source="fusion"))
        wait_until(lambda: len(m.get("/api/events")[1]["items"]) >= 3, 15, "three events in the history")
    finally:
        w.close()
    time.sleep(1.1)
    _write_mcap(rec, rec_t0)  # the recording has been going since before the events, written up to now
    st, body = m.get("/api/events")
    assert st == 200 and body["stored"] is True
    assert [e["text"] for e in body["items"]][-3:] == ["old loss", "<img src=x onerror=alert(1)>", "lost #7"]
    assert {"intruder", "track_lost"} <= set(body["kinds"])
    by_text = {e["text"]: e for e in body["items"]}
    # the recording covers the recent events (from the start its name says to its last write), not the older one
    assert by_text["lost #7"]["recording"]["file"] == rec.name
    assert abs(by_text["lost #7"]["recording"]["offset_s"] - (now + 0.1 - rec_t0)) <= 0.15
    assert "recording" not in by_text["old loss"]
    # filters: kind, and time
    st, lost = m.get("/api/events?kind=track_lost")
    assert [e["text"] for e in lost["items"]] == ["old loss", "lost #7"]
    st, recent = m.get(f"/api/events?kind=track_lost&since={now - 60}")
    assert [e["text"] for e in recent["items"]] == ["lost #7"]
    assert m.get("/api/events?since=nan")[0] == 400
    # the recording is served by name only
    assert m.get("/api/recordings/..%2Fmonitor.yaml")[0] == 404

    # a restarted monitor still has them: in its live timeline and in the history
    proc.stop()
    assert (d / "monitor_events.sqlite").is_file()
    m = proc.start()
    assert [e["text"] for e in m.state()["events"]][-3:] == ["old loss", "<img src=x onerror=alert(1)>", "lost #7"]
    assert len(m.get("/api/events?kind=intruder")[1]["items"]) == 1

    # the page: the history panel lists them as text, with the link to the recording
    ctx = browser.new_context(viewport={"width": 1400, "height": 860}, bypass_csp=True)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.on("dialog", lambda dlg: errors.append("dialog: " + dlg.message))
    try:
        pg.goto(m.url + "/")
        pg.wait_for_function("window.dps && window.dps.view !== null && window.dps.connected")
        pg.click("#history summary")
        pg.wait_for_function("document.querySelectorAll('#history-list li').length >= 3")
        texts = pg.eval_on_selector_all("#history-list li", "els => els.map(e => e.textContent)")
        assert any("<img src=x onerror=alert(1)>" in t for t in texts)  # shown as text, not markup
        assert pg.eval_on_selector_all("#history-list img", "els => els.length") == 0
        href = pg.get_attribute("#history-list li a.rec", "href")
        assert href == f"/api/recordings/{rec.name}"
        pg.select_option("#history-kind", "intruder")
        pg.click("#history-show")
        pg.wait_for_function("document.querySelectorAll('#history-list li').length === 1")
        assert pg.text_content("#history-list li .k") == "intruder"
    finally:
        ctx.close()
    assert not errors, errors
