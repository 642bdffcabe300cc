"""Real router + peers on loopback: measurements cross processes intact; liveliness follows processes."""

from __future__ import annotations

import json
import subprocess
import signal
import time

import zenoh

from common.bus import Keys
from tests.conftest import stop
from tests.spine._bus import start_probe, bus_session, write_config


def test_measurement_published_by_one_process_arrives_equal_in_another(router, tmp_path):
    out = tmp_path / "received.jsonl"
    rx = start_probe(write_config(tmp_path / "rx.yaml", "rx", router.bus()), "receive", "--out", str(out))
    tx = start_probe(write_config(tmp_path / "tx.yaml", "tx", router.bus()), "publish", "--period-s", "0.05")
    try:
        sent = {}
        deadline = time.monotonic() + 20
        while len(sent) < 40 and time.monotonic() < deadline:
            d = json.loads(tx.stdout.readline())
            sent[d["seq"]] = d
        time.sleep(1.0)
    finally:
        stop(tx)
        stop(rx)
    received = [json.loads(line) for line in out.read_text().splitlines()]
    received = [r for r in received if r["seq"] in sent]  # the publisher went on after we stopped reading
    assert len(sent) == 40
    assert len(received) >= 30, f"only {len(received)} of the 40 messages arrived"
    for r in received:
        assert r == sent[r["seq"]], f"message {r['seq']} changed on the way"


def test_liveliness_appears_on_start_and_disappears_on_kill_9(router, tmp_path):
    events: list[tuple[float, str, bool]] = []
    with bus_session(router) as s:
        s.liveliness().declare_subscriber(
            Keys("test").alive_all,
            lambda smp: events.append((time.monotonic(), str(smp.key_expr), smp.kind == zenoh.SampleKind.PUT)),
            history=True,
        )
        proc = start_probe(write_config(tmp_path / "a.yaml", "agent-7", router.bus()), "publish")
        deadline = time.monotonic() + 10
        while not any(k.endswith("/agent-7") and alive for _, k, alive in events) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert any(k == "dps/test/alive/agent-7" and alive for _, k, alive in events), events
        t_kill = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        while not any(k.endswith("/agent-7") and not alive for _, k, alive in events) and time.monotonic() < t_kill + 15:
            time.sleep(0.05)
        gone = [t for t, k, alive in events if k.endswith("/agent-7") and not alive]
        assert gone, "liveliness token of the killed agent never disappeared"
        assert gone[0] - t_kill < 12.0


def test_two_routers_join_two_machines_worth_of_agents(tmp_path):
    """The several-machines layout: agents on router B reach agents on router A (routers connected)."""
    from tests.conftest import free_port, spawn, wait_tcp

    pa, pb = free_port(), free_port()
    ra = spawn(["-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{pa}"], stdout=subprocess.DEVNULL)
    wait_tcp(pa)
    rb = spawn(["-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{pb}", "--connect", f"tcp/127.0.0.1:{pa}"],
               stdout=subprocess.DEVNULL)
    wait_tcp(pb)
    out = tmp_path / "rx.jsonl"
    client = lambda port: {"mode": "client", "connect": [f"tcp/127.0.0.1:{port}"]}  # noqa: E731
    rx = start_probe(write_config(tmp_path / "rx.yaml", "rx", client(pa)), "receive", "--out", str(out))
    tx = start_probe(write_config(tmp_path / "tx.yaml", "tx", client(pb)), "publish", "--period-s", "0.05")
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (not out.exists() or len(out.read_text().splitlines()) < 10):
            time.sleep(0.1)
    finally:
        for p in (tx, rx, rb, ra):
            stop(p)
    got = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(got) >= 10 and all(g["agent"] == "tx" for g in got)
