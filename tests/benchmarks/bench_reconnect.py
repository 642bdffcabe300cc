"""Reconnect times (issue 22, item 1): real router, real agent processes, three outages, side by side with Zenoh's
own defaults as the named peer (connect retry 1 s doubling to 4 s, lease 10 s) against DPS's bus defaults
(BusConfig: retry 0.25 s doubling to 1 s, lease 3 s), the router and the agents configured alike.

Rows (each measured on this machine, times from the moment the router accepts connections again, or the cable
is back, to the first measurement of the agent received by a watching client):

- ``before router``: the agent (a peer, and a client) started 3 s before the router;
- ``router kill -9``: the router killed and restarted on the same port after 2 s;
- ``cable cut``: the agent in its own network namespace, its veth cable down for 6 s (needs root; the row says
  so when it cannot run); also the time the cut went unnoticed (cut -> the agent's "link lost").

Floor: 5 s per row (the issue's "every process delivers again within 5 s"); the ratio is Zenoh defaults / DPS.
With Zenoh's 10 s lease a 6 s cut is never noticed ("-"): the old TCP connection simply resumes, so its
"cable cut" time is short, but nothing was kept for the fusion server meanwhile (tests/spine/test_reconnect.py
checks what DPS delivers after a cut).

    OMP_NUM_THREADS=1 .venv/bin/python tests/benchmarks/bench_reconnect.py
"""

from __future__ import annotations

import re
import signal
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.conftest import free_port, stop, wait_tcp  # noqa: E402
from tests.spine.test_reconnect import NetNs, Watch, _wait_tcp_at, probe, start_router  # noqa: E402

FLOOR_S = 5.0
DPS = {}  # BusConfig defaults
ZENOH = {"retry_init_s": 1.0, "retry_max_s": 4.0, "lease_s": 10.0}


def _first(watch: Watch, t0: float, agent: str, timeout_s: float = 30.0) -> float | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        d = watch.first_after(t0, agent, "meas")
        if d is not None:
            return d
        time.sleep(0.02)
    return None


def before_router(tmp: Path, bus: dict) -> dict[str, float | None]:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    agents = {m: probe(tmp, f"early_{m}", ep, m, bus=bus) for m in ("peer", "client")}
    time.sleep(3.0)
    router = start_router(ep, tmp / "router.log", bus)
    try:
        wait_tcp(port)
        t_up = time.time()
        watch = Watch(ep)
        out = {f"before router ({m})": _first(watch, t_up, p.log.stem) for m, p in agents.items()}
        watch.close()
        return out
    finally:
        for p in agents.values():
            stop(p.proc)
        stop(router)


def router_kill(tmp: Path, bus: dict) -> dict[str, float | None]:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = start_router(ep, tmp / "router.log", bus)
    wait_tcp(port)
    agents = {m: probe(tmp, f"cam_{m}", ep, m, bus=bus) for m in ("peer", "client")}
    watch = Watch(ep)
    try:
        for p in agents.values():
            _first(watch, 0.0, p.log.stem)
        router.send_signal(signal.SIGKILL)
        router.wait(5)
        time.sleep(2.0)
        router = start_router(ep, tmp / "router.log", bus)
        wait_tcp(port)
        t_up = time.time()
        return {f"router kill -9 ({m})": _first(watch, t_up, p.log.stem) for m, p in agents.items()}
    finally:
        watch.close()
        for p in agents.values():
            stop(p.proc)
        stop(router)


def cable_cut(tmp: Path, bus: dict) -> dict[str, float | None]:
    try:
        ns = NetNs().__enter__()
    except Exception as e:  # no root / no ip netns here
        print(f"cable cut: cannot make a network namespace here ({e}); row not measured", flush=True)
        return {"cable cut (client)": None, "cut unnoticed (client)": None}
    port = free_port()
    ep = f"tcp/{ns.host_ip}:{port}"
    router = start_router(ep, tmp / "router.log", bus)
    try:
        _wait_tcp_at(ns.host_ip, port)
        watch = Watch(ep)
        agent = probe(tmp, "cam_ns", ep, "client", prefix=ns.prefix, bus=bus)
        _first(watch, 0.0, "cam_ns")
        t_cut = time.time()
        ns.cut()
        time.sleep(6.0)
        ns.restore()
        t_back = time.time()
        back = _first(watch, t_back, "cam_ns")
        time.sleep(0.5)
        m = re.search(r"^(\S+ \S+) dps\.bus WARNING bus: link lost", agent.log_text(), re.M)
        unnoticed = None
        if m:
            t_lost = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            unnoticed = t_lost - t_cut
        watch.close()
        stop(agent.proc)
        return {"cable cut (client)": back, "cut unnoticed (client)": unnoticed}
    finally:
        stop(router)
        ns.__exit__()


def main() -> int:
    rows: dict[str, dict[str, float | None]] = {}
    for name, bus in (("dps", DPS), ("zenoh", ZENOH)):
        with tempfile.TemporaryDirectory(prefix="dps-bench-reconnect-") as d:
            tmp = Path(d)
            for scenario in (before_router, router_kill, cable_cut):
                for row, v in scenario(tmp, bus).items():
                    rows.setdefault(row, {})[name] = v
                    print(f"  {name:5s} {row}: {v if v is None else round(v, 2)} s", flush=True)
    print()
    print(f"{'scenario':28s} {'DPS s':>8s} {'Zenoh defaults s':>17s} {'ratio':>7s} {'floor s':>8s}  verdict")
    ok_all = True
    for row, v in rows.items():
        a, b = v.get("dps"), v.get("zenoh")
        ratio = f"{b / a:7.1f}" if a and b else "      -"
        floor = FLOOR_S if not row.startswith("cut unnoticed") else 2 * 3.0  # 1 to 2 leases of 3 s
        verdict = "ok" if a is not None and a <= floor else "FAIL"
        ok_all &= verdict == "ok"
        fa = "-" if a is None else f"{a:.2f}"
        fb = "-" if b is None else f"{b:.2f}"
        print(f"{row:28s} {fa:>8s} {fb:>17s} {ratio} {floor:8.1f}  {verdict}")
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
