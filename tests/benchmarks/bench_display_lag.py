"""Display lag of the monitoring station: capture time ``t`` of a track -> the page has drawn it.

Real processes on loopback: a Zenoh router, the monitor, and a publisher of 10 tracks at 10 Hz (each Track's
``t`` = the publisher's clock at publication). In headless chromium, the page records for every new track
message ``performance.timeOrigin + performance.now()`` at the end of the requestAnimationFrame callback that
drew it, minus ``t`` (same machine, same clock). Side by side, in the same run, the peer design the issue rules
out: a page that polls ``/api/state`` every 100 ms (a 10 Hz tick) and draws on the next frame.

    python tests/benchmarks/bench_display_lag.py [--tracks 10] [--rate-hz 10] [--seconds 15]

Floor (issue 9): p95 <= 100 ms end to end; the paper's SIG system had 200 ms of delay in total (002).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.conftest import free_port, spawn, stop, wait_tcp  # noqa: E402
from tests.monitor.conftest import CHROMIUM_ARGS, SCENARIO  # noqa: E402

POLL_JS = """(periodMs) => {
  // The peer: poll the full state on a tick and draw on the next frame (no push).
  window.pollLags = []; const seen = {};
  setInterval(async () => {
    const r = await fetch('/api/state'); const s = await r.json();
    requestAnimationFrame(() => {
      const c = document.getElementById('map'), g = c.getContext('2d');
      g.fillStyle = '#000'; g.fillRect(0, 0, c.width, c.height); g.fillStyle = '#f00';
      for (const k in s.tracks) {
        const t = s.tracks[k]; g.beginPath(); g.arc(50 * t.x_m, 50 * t.y_m, 4, 0, 7); g.fill(); }
      const now = (performance.timeOrigin + performance.now()) / 1000;
      for (const k in s.tracks) { const t = s.tracks[k];
        if (seen[k] !== t.t) { seen[k] = t.t; window.pollLags.push(1000 * (now - t.t)); } }
    });
  }, periodMs);
}"""


def stats(ms: list[float]) -> tuple[int, float, float, float, float]:
    a = np.asarray(ms, float)
    return len(a), *np.percentile(a, [50, 95, 99]), float(a.max())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tracks", type=int, default=10)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=15.0)
    a = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    work = Path(__import__("tempfile").mkdtemp(prefix="dps-bench-lag-"))
    bus_port, http_port = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{bus_port}"
    procs = []
    try:
        procs.append(spawn(["-m", "common.cli", "router", "--listen", ep], stdout=subprocess.DEVNULL))
        wait_tcp(bus_port)
        cfg = work / "monitor.yaml"
        cfg.write_text(yaml.safe_dump({"site": "bench", "bus": {"mode": "client", "connect": [ep]},
                                       "site_plan": str(SCENARIO), "trail_len": 150}))
        procs.append(spawn(["-m", "fusion_server.monitor.server", "--config", str(cfg), "--port", str(http_port)],
                           stdout=subprocess.DEVNULL, stderr=open(work / "monitor.err", "w")))
        wait_tcp(http_port, 30)
        procs.append(spawn(["tests/monitor/publisher.py", "--connect", ep, "--site", "bench", "--agent", "benchpub",
                            "--tracks", str(a.tracks), "--rate-hz", str(a.rate_hz)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=shutil.which("chromium"), headless=True, args=CHROMIUM_ARGS)
            push = b.new_page(viewport={"width": 1400, "height": 860}, bypass_csp=True)  # (eval in the wait below)
            push.goto(f"http://127.0.0.1:{http_port}/")
            push.wait_for_function(f"Object.keys((window.dps.view || {{tracks: {{}}}}).tracks).length >= {a.tracks}",
                                   timeout=30000)
            poll = b.new_page(viewport={"width": 800, "height": 600})
            poll.goto(f"http://127.0.0.1:{http_port}/api/whoami")  # same origin as /api/state
            poll.set_content("<canvas id=map width=800 height=600></canvas>")
            time.sleep(2.0)  # warm-up
            push.evaluate("window.dps.lags = []")
            poll.evaluate(POLL_JS, 100)
            time.sleep(a.seconds)
            lags = push.evaluate("window.dps.lags")
            poll_lags = poll.evaluate("window.pollLags")
            b.close()
    finally:
        for pr in reversed(procs):
            stop(pr)
    total = [x["lag_ms"] for x in lags]
    recv = [x["recv_ms"] for x in lags if x["recv_ms"] is not None]
    frame = [x["lag_ms"] - x["recv_ms"] for x in lags if x["recv_ms"] is not None]
    print(f"\nDisplay lag, {a.tracks} tracks x {a.rate_hz:g} Hz, {a.seconds:g} s, headless chromium, loopback bus\n")
    print(f"{'design / stage':58s} {'n':>6s} {'p50 ms':>8s} {'p95 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}")
    rows = [
        ("DPS monitor: push on change over WebSocket (end to end)", total),
        ("  of which capture -> WebSocket message in the page", recv),
        ("  of which page receive -> frame drawn", frame),
        ("peer: poll /api/state every 100 ms, draw next frame", poll_lags),
    ]
    for name, v in rows:
        if v:
            n, p50, p95, p99, mx = stats(v)
            print(f"{name:58s} {n:6d} {p50:8.1f} {p95:8.1f} {p99:8.1f} {mx:8.1f}")
    print(f"{'reference: SIG system whole delay (002)':58s} {'':6s} {'':8s} {200.0:8.1f}")
    print(f"{'floor (issue 9): p95 end to end':58s} {'':6s} {'':8s} {100.0:8.1f}")
    ok = bool(total) and stats(total)[2] <= 100.0
    print(f"\np95 <= 100 ms: {'yes' if ok else 'NO'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
