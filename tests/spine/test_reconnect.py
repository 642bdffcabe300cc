"""Reconnect, never die (issue 22 item 1): the outage buffer, the link watch, and real processes that start
before the router, outlive its kill -9 and a cut link."""

from __future__ import annotations

import json
import logging

import pytest
import zenoh

from common.bus import BusConfig, LinkWatch, Stopped, open_session, waiting_line, zenoh_config
from common.outbox import LATEST, MEASUREMENT, Outbox, OutboxConfig

# -- the outage buffer (pure) ------------------------------------------------------------------------------


def _m(i: int) -> bytes:
    return f"m{i}".encode()


def test_outbox_sends_what_is_inside_the_window_oldest_first_and_counts_the_rest():
    ob = Outbox(OutboxConfig(window_s=3.0), tail_s=1.0)
    # link up: 10 measurements at 10 Hz (t = 100.0 .. 100.9), published at monotonic 0.0 .. 0.9
    for i in range(10):
        ob.sent("k", 100.0 + 0.1 * i, _m(i), now_mono=0.1 * i)
    # noticed down at monotonic 1.05: the last tail_s = 1 s of them (t >= 100.05, i.e. 1..9) may be lost
    assert ob.link_down(now_mono=1.05) == 9
    # 40 more during the outage (t = 101.0 .. 104.9), out of order in pairs: sent sorted by t
    for i in range(10, 50, 2):
        ob.hold(MEASUREMENT, "k", 100.0 + 0.1 * (i + 1), _m(i + 1), now_mono=1.0)
        ob.hold(MEASUREMENT, "k", 100.0 + 0.1 * i, _m(i), now_mono=1.0)
    # link back at bus time 105.0: the window keeps t >= 102.0 (i >= 20)
    out = ob.take(now_t=105.0)
    assert [p for _, p in out] == [_m(i) for i in range(20, 50)]
    s = ob.summary()
    assert s["expired"] == 9 + 10  # 1..9 from the tail and 10..19 held
    assert (s["held"], s["unconfirmed"], s["sent"], s["queued"]) == (40, 9, 30, 0)


def test_outbox_is_bounded_images_newest_only_and_disabled_drops():
    ob = Outbox(OutboxConfig(window_s=10.0, max_messages=5), tail_s=1.0)
    ob.link_down(now_mono=0.0)
    for i in range(8):
        ob.hold(MEASUREMENT, "m", 100.0 + i, _m(i), now_mono=0.0)
        ob.hold(LATEST, "img", 100.0 + i, b"jpeg%d" % i, now_mono=0.0)
    out = ob.take(now_t=108.0)
    assert [p for _, p in out] == [_m(i) for i in range(3, 8)] + [b"jpeg7"]
    s = ob.summary()
    assert (s["overflow"], s["replaced"], s["sent_latest"]) == (3, 7, 1)
    off = Outbox(OutboxConfig(enabled=False), tail_s=1.0)
    off.sent("m", 1.0, b"x", now_mono=0.0)
    assert off.link_down(now_mono=0.1) == 0
    off.hold(MEASUREMENT, "m", 1.0, b"x", now_mono=0.1)
    assert off.take(now_t=1.0) == [] and off.summary()["dropped"] == 1


def test_outbox_max_bytes_and_tail_expiry():
    ob = Outbox(OutboxConfig(window_s=100.0, max_bytes=1024), tail_s=0.5)
    ob.sent("m", 1.0, b"a" * 10, now_mono=0.0)
    ob.sent("m", 2.0, b"b" * 10, now_mono=1.0)  # the first left the tail (older than 0.5 s)
    assert ob.link_down(now_mono=1.2) == 1
    for i in range(5):
        ob.hold(MEASUREMENT, "m", 3.0 + i, bytes([65 + i]) * 300, now_mono=1.2)
    out = ob.take(now_t=10.0)
    assert sum(len(p) for _, p in out) <= 1024 and ob.summary()["overflow"] == 3  # 10 + 5*300 bytes -> 3 out


# -- the link watch (pure: chosen observations) ------------------------------------------------------------


def test_link_watch_logs_once_per_outage_and_reports_it(caplog):
    cfg = BusConfig(connect=["tcp/127.0.0.1:7999"])
    changes = []
    w = LinkWatch(None, cfg, on_change=changes.append, grace_s=1.0, counts=lambda: (0, 0))
    t0 = w._t0
    with caplog.at_level(logging.INFO, logger="dps.bus"):
        w.poll(0, 0, t0 + 0.5)  # within the grace: undecided, silent
        assert w.up is None and changes == []
        for k in range(10):  # waiting at start: said once
            w.poll(0, 0, t0 + 1.0 + 0.1 * k)
        w.poll(1, 0, t0 + 3.0)  # the router appears
        w.poll(1, 2, t0 + 3.1)
        for k in range(10):  # cut: said once more
            w.poll(0, 0, t0 + 5.0 + 0.1 * k)
        st = w.state(now=t0 + 6.0)
        w.poll(0, 1, t0 + 7.5)  # back through a peer
    waits = [r.getMessage() for r in caplog.records if "waiting for the router at tcp/127.0.0.1:7999" in r.getMessage()]
    assert len(waits) == 2, waits
    assert changes == [False, True, False, True]
    assert st["up"] is False and st["down_s"] == pytest.approx(1.0) and st["outages"] == 2
    end = w.state(now=t0 + 8.5)
    assert end["up"] is True and end["last_outage_s"] == pytest.approx(2.5) and end["since_up_s"] == pytest.approx(1.0)
    assert end["total_down_s"] == pytest.approx(3.0 + 2.5)  # the start-up wait counts from the start
    assert "waiting for the router at tcp/127.0.0.1:7999" in waiting_line(cfg)


# -- bus configuration -------------------------------------------------------------------------------------


def test_zenoh_connect_retry_and_lease_come_from_the_bus_config():
    cfg = BusConfig(connect=["tcp/127.0.0.1:7999"], retry_init_s=0.5, retry_max_s=4.0, lease_s=2.0)
    zc = json.loads(str(zenoh_config(cfg, connect_timeout_s=1.5)))
    assert zc["connect"]["retry"] == {"period_init_ms": 500, "period_max_ms": 4000, "period_increase_factor": 2}
    assert zc["connect"]["timeout_ms"] == 1500
    assert zc["transport"]["link"]["tx"]["lease"] == 2000
    with pytest.raises(ValueError, match="retry_max_s"):
        BusConfig(retry_init_s=3.0, retry_max_s=1.0)


def test_a_client_without_router_waits_says_so_once_and_stops_on_request(caplog):
    import threading

    from tests.conftest import free_port

    cfg = BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{free_port()}"], retry_init_s=0.1, retry_max_s=0.2)
    with pytest.raises(zenoh.ZError):  # without wait: the old behaviour, an error at once
        open_session(cfg)
    stop = threading.Event()
    threading.Timer(1.5, stop.set).start()
    with caplog.at_level(logging.INFO, logger="dps.bus"), pytest.raises(Stopped):
        open_session(cfg, wait=True, stop=stop)
    waits = [r for r in caplog.records if "waiting for the router" in r.getMessage()]
    assert len(waits) == 1 and cfg.connect[0] in waits[0].getMessage()
