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
    assert (s["unconfirmed_expired"], s["expired"]) == (9, 10)  # 1..9 from the tail (may have arrived), 10..19 held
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


def test_the_outbox_window_default_is_the_fusion_servers():
    """Agents may not import fusion_server: the window is their own config field, with the same default."""
    from fusion_server.tracker_config import TrackerConfig

    assert OutboxConfig().window_s == TrackerConfig().window_s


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
    assert st["up"] is False and st["down_s"] == pytest.approx(1.0) and st["outages"] == 1
    assert st["start_wait_s"] == pytest.approx(3.0)  # counted from the start, and not an outage
    end = w.state(now=t0 + 8.5)
    assert end["up"] is True and end["last_outage_s"] == pytest.approx(2.5) and end["since_up_s"] == pytest.approx(1.0)
    assert end["total_down_s"] == pytest.approx(2.5) and end["outages"] == 1
    assert "waiting for the router at tcp/127.0.0.1:7999" in waiting_line(cfg)


def test_the_monitor_says_which_agent_was_cut_off_and_what_its_outbox_did():
    from fusion_server.monitor.health import agent_items, link_view

    row = {"agent": "cam1", "online": True, "state": "ready", "last_status_rx_t": 99.9,
           "link": link_view({"outages": 1, "last_outage_s": 6.2, "since_up_s": 12.0}, {"sent": 30, "expired": 27})}
    items = agent_items(row, now=100.0)
    assert [(i["kind"], i["level"]) for i in items] == [("outage", "info")]
    assert items[0]["text"] == "cam1 was cut off from the bus for 6.2 s, 12 s ago: 30 kept measurements sent, 27 too old (counted)"
    row["link"]["since_up_s"] = 61.0  # long ago: no longer shown
    assert agent_items(row, now=100.0) == []
    assert link_view("junk", None) is None and link_view({"last_outage_s": "x"}, 3)["last_outage_s"] is None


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


# -- real processes ----------------------------------------------------------------------------------------

import os  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import yaml  # noqa: E402

from common import codec  # noqa: E402
from common.messages import AgentStatus, Measurement  # noqa: E402
from tests.conftest import ROOT, child_env, free_port, stop, wait_tcp, wait_until  # noqa: E402
from tests.spine._bus import STARTED  # noqa: E402

SITE = "test"
#: the test bus: quick retries (a reconnect within 0.5 s of the router's return) and a short lease (a cut
#: cable noticed within 1.5 s)
FAST = {"retry_init_s": 0.1, "retry_max_s": 0.5, "lease_s": 1.5}


class Proc:
    """A process under test: its stdout lines (with arrival time) collected by a thread, stderr in a file."""

    def __init__(self, args: list[str], log: Path, prefix: list[str] | None = None):
        self.log = log
        self.lines: list[tuple[float, str]] = []
        self.proc = subprocess.Popen([*(prefix or []), sys.executable, *args], env=child_env(), cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=open(log, "w"), text=True)
        STARTED.append(self.proc)
        self.pid = self.proc.pid
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append((time.time(), line.strip()))

    def measurements(self) -> list[dict]:
        return [json.loads(line) for _, line in list(self.lines) if line.startswith("{")]

    def log_text(self) -> str:
        return self.log.read_text()


def probe(tmp: Path, agent: str, endpoint: str, mode: str = "peer", prefix=None, bus: dict | None = None,
          **node) -> Proc:
    cfg = tmp / f"{agent}.yaml"
    cfg.write_text(yaml.safe_dump({"agent_id": agent, "site": SITE, "status_period_s": 0.25,
                                   "bus": {"mode": mode, "connect": [endpoint], **(FAST if bus is None else bus)},
                                   **node}))
    return Proc(["-m", "tests.spine.probe_agent", "--config", str(cfg), "--mode", "publish", "--period-s", "0.1"],
                tmp / f"{agent}.log", prefix)


def start_router(endpoint: str, log: Path, bus: dict | None = None) -> subprocess.Popen:
    """``dps router`` listening on ``endpoint`` (``bus``: more BusConfig fields, e.g. its lease)."""
    args = ["-m", "common.cli", "router", "--listen", endpoint]
    if bus:
        cfg = log.with_suffix(".yaml")
        cfg.write_text(yaml.safe_dump({"bus": {"mode": "router", "listen": [endpoint], **bus}}))
        args += ["--config", str(cfg)]
    proc = subprocess.Popen([sys.executable, *args], env=child_env(),
                            cwd=ROOT, stdout=open(log, "a"), stderr=subprocess.STDOUT)
    STARTED.append(proc)
    return proc


class Watch:
    """The test's own bus client: every measurement and status of the site, with arrival times."""

    def __init__(self, endpoint: str):
        self.session = open_session(BusConfig(mode="client", connect=[endpoint], **FAST), wait=True)
        self.meas: list[tuple[float, Measurement]] = []
        self.status: list[tuple[float, AgentStatus]] = []
        self.lock = threading.Lock()

        def on(sample) -> None:
            msg = codec.decode(sample.payload.to_bytes(), limits=codec.FILE_LIMITS)
            with self.lock:
                (self.meas if isinstance(msg, Measurement) else self.status).append((time.time(), msg))

        self.subs = [self.session.declare_subscriber(f"dps/{SITE}/meas/*", on),
                     self.session.declare_subscriber(f"dps/{SITE}/status/*", on)]

    def first_after(self, t0: float, agent: str, what: str = "status") -> float | None:
        with self.lock:
            items = self.meas if what == "meas" else self.status
            return next((t - t0 for t, m in items if t >= t0 and m.agent == agent), None)

    def last_status(self, agent: str) -> AgentStatus | None:
        with self.lock:
            return next((m for _, m in reversed(self.status) if m.agent == agent), None)

    def seqs(self, agent: str, since: float = 0.0) -> list[int]:
        with self.lock:
            return [m.seq for t, m in self.meas if m.agent == agent and t >= since]

    def close(self) -> None:
        self.session.close()


def test_agents_started_before_the_router_deliver_once_it_starts(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    early = [probe(tmp_path, "early_peer", ep, "peer"), probe(tmp_path, "early_client", ep, "client")]
    quitter = probe(tmp_path, "quitter", ep, "client")
    time.sleep(5.0)  # 5 s without a router: nobody dies
    assert all(p.proc.poll() is None for p in early), [p.log_text()[-2000:] for p in early]
    quitter.proc.terminate()  # a stop while waiting for the router ends the wait cleanly
    assert quitter.proc.wait(10) == 0 and "stopped while waiting for the router at " + ep in quitter.log_text()
    router = start_router(ep, tmp_path / "router.log")
    wait_tcp(port)
    t_up = time.time()
    watch = Watch(ep)
    try:
        for p in early:
            agent = p.log.stem
            wait_until(lambda: watch.first_after(t_up, agent, "meas") is not None, 15, f"{agent}'s measurements")
            text = p.log_text()
            assert text.count("waiting for the router at " + ep) == 1, text[-3000:]  # said once, with the endpoint
            assert "Traceback" not in text
        delays = {p.log.stem: round(watch.first_after(t_up, p.log.stem, "meas"), 2) for p in early}
        print("first measurement after the router started, s:", delays)
        assert max(delays.values()) < 5.0, delays
        # the client's measurements of before the router existed were never published (it waited in open);
        # the peer's were kept: those of the last window_s (3 s) before it could deliver arrive, oldest first
        st = wait_until(lambda: (s := watch.last_status("early_peer")) and s.extra["outbox"]["sent"] and s, 5,
                        "early_peer's status after its flush")
        ob = st.extra["outbox"]
        made = {m["seq"]: m["t"] for m in early[0].measurements()}
        peer_seqs = watch.seqs("early_peer")
        t_flush = t_up + watch.first_after(t_up, "early_peer", "meas")
        window_s = 3.0
        old = {q for q, t in made.items() if t < t_flush - window_s - 0.3}
        recent = {q for q, t in made.items() if t_flush - window_s + 0.3 <= t < t_flush}
        assert peer_seqs[: len(recent)] == sorted(peer_seqs[: len(recent)])  # the kept ones first, oldest first
        assert recent <= set(peer_seqs) and not old & set(peer_seqs)
        assert len(old) <= ob["expired"] + ob["unconfirmed_expired"] and ob["sent"] >= len(recent) >= 20
        assert st.extra["link"]["outages"] == 0 and st.extra["link"]["start_wait_s"] > 2.5  # a first link: no outage
    finally:
        watch.close()
        for p in early:
            stop(p.proc)
        stop(router)


def _http_json(url: str):
    import urllib.request

    with urllib.request.urlopen(url, timeout=3) as r:
        return json.loads(r.read())


def test_router_kill_9_and_restart_every_process_delivers_again_within_5_s(tmp_path):
    port, http = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = start_router(ep, tmp_path / "router.log")
    wait_tcp(port)
    procs = {"cam_peer": probe(tmp_path, "cam_peer", ep, "peer"), "cam_client": probe(tmp_path, "cam_client", ep, "client")}
    for name, mode, args in (
        ("fusion", "client", ["-m", "common.cli", "fusion", "run"]),
        ("monitor", "client", ["-m", "fusion_server.monitor.server", "--port", str(http)]),
    ):
        cfg = tmp_path / f"{name}.yaml"
        cfg.write_text(yaml.safe_dump({"agent_id": name, "site": SITE, "status_period_s": 0.25,
                                       "bus": {"mode": mode, "connect": [ep], **FAST}}))
        procs[name] = Proc([*args, "--config", str(cfg)], tmp_path / f"{name}.log")
    watch = Watch(ep)
    try:
        wait_tcp(http, 30)
        t_start = time.time()

        def fusion_heard(since: float) -> bool:  # the fusion server's status counts measurements of both probes
            st = [m for t, m in list(watch.status) if m.agent == "fusion" and t >= since]
            per = st[-1].extra.get("agents", {}) if st else {}
            return all(per.get(a, {}).get("measurements", 0) > 0 for a in ("cam_peer", "cam_client"))

        wait_until(lambda: all(watch.first_after(t_start - 30, a) is not None for a in procs), 30, "every status")
        pids = {a: p.pid for a, p in procs.items()}

        router.send_signal(signal.SIGKILL)
        router.wait(5)
        t_kill = time.time()
        # during the outage the monitor says it has no bus (its own link)
        health = f"http://127.0.0.1:{http}/api/health"
        wait_until(lambda: any(i["kind"] == "bus" for i in _http_json(health)["items"]), 10,
                   "the monitor showing its own outage")
        time.sleep(max(0.0, 2.0 - (time.time() - t_kill)))  # 2 s outage
        router = start_router(ep, tmp_path / "router.log")
        wait_tcp(port)
        t_up = time.time()
        wait_until(lambda: all(watch.first_after(t_up, a) is not None for a in procs), 15, "every status again")
        wait_until(lambda: all(watch.first_after(t_up, a, "meas") is not None for a in ("cam_peer", "cam_client")),
                   15, "the measurements again")
        wait_until(lambda: fusion_heard(t_up + 0.5), 15, "the fusion server hearing both probes again")
        delays = {a: round(watch.first_after(t_up, a), 2) for a in procs}
        print("first status after the router's restart, s:", delays)
        assert max(delays.values()) < 5.0, delays
        assert {a: p.pid for a, p in procs.items()} == pids and all(p.proc.poll() is None for p in procs.values())
        for a, p in procs.items():
            assert "Traceback" not in p.log_text(), (a, p.log_text()[-3000:])
        st = watch.last_status("cam_client")
        assert st.extra["link"]["outages"] == 1 and st.extra["link"]["last_outage_s"] > 1.0
        # the monitor is back on the bus and shows each client's outage (per agent)
        items = wait_until(lambda: [i for i in _http_json(health)["items"] if i["kind"] in ("outage", "bus")]
                           if not any(i["kind"] == "bus" for i in _http_json(health)["items"]) else None, 10,
                           "the monitor's health after the outage")
        assert {"cam_client", "fusion"} <= {i["agent"] for i in items if i["kind"] == "outage"}, items
    finally:
        watch.close()
        for p in procs.values():
            stop(p.proc)
        stop(router)


class NetNs:
    """A network namespace joined to this one by a veth pair: the agent inside reaches the router only through
    the cable we cut (the host end set down: carrier lost, packets go nowhere, no reset is sent)."""

    def __init__(self) -> None:
        n = os.getpid() % 100000
        self.name, self.host_if, self.ns_if = f"dpsr{n}", f"dpsh{n}", f"dpsn{n}"
        b = 20 + os.getpid() % 200
        self.host_ip, self.ns_ip = f"10.{b}.77.1", f"10.{b}.77.2"
        self.prefix = ["ip", "netns", "exec", self.name]

    @staticmethod
    def _ip(*args: str) -> None:
        subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)

    def __enter__(self) -> NetNs:
        self._ip("netns", "add", self.name)
        try:
            self._ip("link", "add", self.host_if, "type", "veth", "peer", "name", self.ns_if)
            self._ip("link", "set", self.ns_if, "netns", self.name)
            self._ip("addr", "add", f"{self.host_ip}/30", "dev", self.host_if)
            self._ip("link", "set", self.host_if, "up")
            self._ip("netns", "exec", self.name, "ip", "addr", "add", f"{self.ns_ip}/30", "dev", self.ns_if)
            self._ip("netns", "exec", self.name, "ip", "link", "set", self.ns_if, "up")
            self._ip("netns", "exec", self.name, "ip", "link", "set", "lo", "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def cut(self) -> None:
        self._ip("link", "set", self.host_if, "down")

    def restore(self) -> None:
        self._ip("link", "set", self.host_if, "up")

    def __exit__(self, *exc) -> None:
        subprocess.run(["ip", "link", "del", self.host_if], capture_output=True, timeout=10)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True, timeout=10)


def _wait_tcp_at(host: str, port: int, timeout_s: float = 15.0) -> None:
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listening on {host}:{port}")


def test_a_cut_link_buffers_and_sends_what_is_still_inside_the_window_oldest_first(tmp_path):
    """The agent runs in its own network namespace; its only cable (a veth pair) is cut for 6 s, twice the
    fusion server's 3 s window: it keeps what it measures, and when the cable is back the measurements still
    inside the window arrive, oldest first, and the older ones are counted (expired), none silently lost."""
    window_s, cut_s = 3.0, 6.0
    with NetNs() as ns:
        port = free_port()
        ep = f"tcp/{ns.host_ip}:{port}"
        router = start_router(ep, tmp_path / "router.log")
        _wait_tcp_at(ns.host_ip, port)
        watch = Watch(ep)
        agent = probe(tmp_path, "cam_ns", ep, "client", prefix=ns.prefix, outbox={"window_s": window_s})
        try:
            wait_until(lambda: len(watch.seqs("cam_ns")) >= 20, 20, "measurements before the cut")
            t_cut = time.time()
            ns.cut()
            time.sleep(cut_s)
            t_restore = time.time()
            ns.restore()
            wait_until(lambda: watch.seqs("cam_ns", since=t_restore), 15, "measurements after the cut")
            time.sleep(1.5)
            made = {m["seq"]: m["t"] for m in agent.measurements()}
            with watch.lock:
                arrivals = [(t, m.seq) for t, m in watch.meas if m.agent == "cam_ns"]
            got = {s for _, s in arrivals}
            after = [s for t, s in arrivals if t >= t_restore]
            t_flush = min(t for t, _ in arrivals if t >= t_restore)
            st = wait_until(lambda: (s := watch.last_status("cam_ns")) and s.extra["link"]["outages"] >= 1 and s, 5,
                            "the agent's status after the outage")
            ob = st.extra["outbox"]
            print(f"cut {cut_s} s: made {len(made)}, arrived {len(got)}, kept {ob['held']} + {ob['unconfirmed']} "
                  f"unconfirmed, sent {ob['sent']}, expired {ob['expired']}; link {st.extra['link']}")
            # nothing measured before the cut (minus the unnoticed lease) was lost
            assert all(s in got for s, t in made.items() if t < t_cut - 0.5)
            # what was measured during the cut and still inside the window at the flush arrived, oldest first
            in_window = sorted(s for s, t in made.items() if t_flush - window_s + 0.3 <= t < t_restore)
            assert len(in_window) >= 15 and set(in_window) <= got, sorted(set(in_window) - got)
            resent = [s for s in after if made.get(s, 1e18) < t_restore]
            assert resent == sorted(resent) and len(resent) >= len(in_window)
            # the rest was counted, not sent: every missing one is older than the window, and counted as expired
            missing = sorted(set(made) - got)
            assert missing and all(made[s] < t_flush - window_s + 0.3 for s in missing if made[s] < t_restore)
            assert [s for s in missing if made[s] >= t_restore] == []
            # (those published once before the cut was noticed may have arrived: counted apart; the ones kept
            # during the known outage and too old were never sent: each of them is missing)
            assert ob["expired"] <= len(missing) <= ob["expired"] + ob["unconfirmed_expired"]
            assert ob["expired"] > 0
            assert ob["held"] >= (cut_s - 2.0) * 10 * 0.8  # 10 Hz while the outage was known (lease 1.5 s)
            text = agent.log_text()
            assert text.count("link lost") == 1 and "waiting for the router at " + ep in text, text[-3000:]
            assert agent.proc.poll() is None and "Traceback" not in text
        finally:
            watch.close()
            stop(agent.proc)
            stop(router)
