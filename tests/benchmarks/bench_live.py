"""The live system on a busy machine: the whole of ``dps demo`` as separate processes, per scenario and load.

For each scenario and each number of extra busy processes (pure-Python spin loops that this script starts and
stops itself), one round of ``dps demo --scenario S`` runs live: router, NTP server, fusion server, simulator
and its agents, and the monitor with a headless chromium page open on it (a guard's view). From the round's
recording (``record/round-0``: truth, measurements and tracks stamped with their arrival time, every status) it
prints, per scenario and load:

- ``confirm s``: per intruder, time from its first appearance (ground truth) to the first confirmed track
  within ``--gate-m`` of it reaching the recorder (worst intruder; ``never`` if one never got one);
- ``ids/intr``: distinct confirmed track ids that followed each intruder (mean over intruders);
- ``false s``: false-track seconds and ``GOSPA`` (c = 2 m, p = 2) of the live tracks against ground truth;
- ``cap->trk p50/p95``: capture time of the measurement that last updated a track -> that track state reached
  the recorder (a bus subscriber like the monitor), ms;
- ``cap->disp p50/p95``: capture time -> the page drew the track (``dps.lags`` of the monitor's page), ms;
- ``late %``: measurements the fusion server refused as too late, over the measurements recorded;
- ``dropped``: frames (cameras) and audio blocks the agents' sources dropped to stay current;
- ``degraded``: agents that reported ``degraded`` or ``failed`` during the round (what the monitor says);
- ``replay GOSPA``: the same recorded measurements fused offline in capture-time order (``dps fusion replay``):
  the ideal the live run is compared with, and ``live/replay`` the ratio.

    OMP_NUM_THREADS=1 .venv/bin/python tests/benchmarks/bench_live.py [--scenarios one_intruder,two_crossing]
        [--loads 0,1,2] [--no-browser] [--out DIR]

Floors (issue 18), at 1 extra busy process on 2 cores: every intruder confirmed within 3 s of appearing; at most
1.2 track ids per intruder; capture->track p95 <= 500 ms; too-late refusals <= 2 % of measurements; live GOSPA
<= 1.2 x the offline replay. At 2 extra busy processes: still a confirmed track for every intruder, and the
monitor says which agent is degraded. The last column says which floors a row misses.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.codec import read_jsonl  # noqa: E402
from common.messages import AgentStatus, GroundTruth, Measurement, Track  # noqa: E402
from fusion_server import score  # noqa: E402

BUSY = "while True: pass"


def busy_processes(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(n)]


def stop_all(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
    for p in procs:
        p.wait(5)


def run_round(scenario: str, seed: int, load: int, workdir: Path, browser: bool, pad_s: float) -> dict:
    """One live round of the demo with ``load`` busy processes; returns what the page measured."""
    from agents.sim.scenario import load_scenario

    duration = load_scenario(scenario).duration_s + pad_s
    env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    cmd = [sys.executable, "-m", "common.cli", "demo", "--scenario", scenario, "--seed", str(seed),
           "--duration", f"{duration:g}", "--workdir", str(workdir)]
    if browser:
        from tests.conftest import free_port

        port = free_port()
        cmd += ["--port", str(port)]
    else:
        cmd += ["--headless"]
    busy = busy_processes(load)
    page_result: dict = {}
    try:
        demo = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT)
        if browser:
            page_result = _watch_page(demo, port)
            demo.wait(timeout=duration + 900)
            out = page_result.pop("stdout", "")
        else:
            out, _ = demo.communicate(timeout=duration + 900)
    finally:
        stop_all(busy)
    (workdir / "demo.out").write_text(out)
    page_result["demo_rc"] = demo.returncode
    page_result["demo_out"] = out
    return page_result


def _watch_page(demo: subprocess.Popen, port: int) -> dict:
    """Open the monitor page in headless chromium while the round runs; at the scenario's end, read the page's
    display-lag samples and the health lines it showed."""
    import threading

    from playwright.sync_api import sync_playwright

    from tests.monitor.conftest import CHROMIUM_ARGS

    lines: list[str] = []

    def reader() -> None:
        for line in demo.stdout:
            lines.append(line)

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    url = f"https://127.0.0.1:{port}/"  # (the demo's monitor serves HTTPS with a self-signed certificate)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and demo.poll() is None and not any("open http" in ln for ln in lines):
        time.sleep(0.1)
    result: dict = {"lags_ms": [], "health": []}
    with sync_playwright() as pw:
        br = pw.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
        page = br.new_page(viewport={"width": 1280, "height": 800}, ignore_https_errors=True)
        for _ in range(100):
            try:
                page.goto(url, timeout=10_000)
                break
            except Exception:
                time.sleep(0.2)
        health: set[str] = set()
        lags: dict[str, float] = {}
        while demo.poll() is None and not any(ln.startswith("stopping...") for ln in lines):
            try:
                text = page.evaluate("() => { const h = document.getElementById('health'); return h ? h.innerText : ''; }")
                health.update(ln.strip() for ln in (text or "").splitlines()
                              if ln.strip() and "waiting for the first status" not in ln)
                for x in page.evaluate("() => (window.dps && window.dps.lags) ? window.dps.lags : []") or []:
                    lags[f"{x.get('id')}@{x.get('t')}"] = float(x["lag_ms"])
            except Exception:
                pass
            time.sleep(0.5)
        # one line per agent and kind of problem (the banner's numbers change every second)
        firsts: dict[str, str] = {}
        for line in sorted(health):
            firsts.setdefault(line.split(":")[0], line[:140])
        result["health"] = list(firsts.values())
        result["lags_ms"] = list(lags.values())
        br.close()
    th.join(timeout=900)
    result["stdout"] = "".join(lines)
    return result


def analyse(rec: Path, fusion_cfg: Path | None, gate_m: float) -> dict:
    truth = sorted((m for m in read_jsonl(rec / "truth.jsonl", strict=False)
                    if isinstance(m, GroundTruth) and m.source == "sim"), key=lambda g: g.t)
    tracks = [m for m in read_jsonl(rec / "tracks.jsonl", strict=False) if isinstance(m, Track)]
    meas = [m for m in read_jsonl(rec / "measurements.jsonl", strict=False) if isinstance(m, Measurement)]
    status = [m for m in read_jsonl(rec / "status.jsonl", strict=False) if isinstance(m, AgentStatus)]
    out: dict = {"n_meas": len(meas), "n_tracks": len(tracks)}
    # -- confirmation time and ids per intruder (tracks as they reached the recorder)
    conf = score.first_confirmations(truth, tracks, gate_m)
    out["confirm_s"] = {pid: c["delay_s"] for pid, c in conf.items()}
    out["ids_per_intruder"] = float(np.mean([len(c["track_ids"]) for c in conf.values()])) if conf else math.nan
    # -- live score
    live = score.score(truth, tracks)
    out["gospa_live"] = live["gospa_mean_m"]
    out["false_s"] = live["false_track_s"]
    # -- capture -> track (first arrival of each track state)
    seen: set[tuple[int, float]] = set()
    lat = []
    for tr in tracks:
        if tr.status == "deleted" or "rx_t" not in tr.attrs or "t_last_update" not in tr.attrs:
            continue
        key = (tr.id, float(tr.attrs["t_last_update"]))
        if key in seen:
            continue
        seen.add(key)
        lat.append(1e3 * (tr.attrs["rx_t"] - tr.attrs["t_last_update"]))
    out["cap_trk_ms"] = (float(np.percentile(lat, 50)), float(np.percentile(lat, 95))) if lat else (math.nan,) * 2
    # -- fusion's too-late count, sources' drops, degraded agents
    last: dict[str, AgentStatus] = {}
    n_status: dict[str, int] = {}
    bad: dict[str, list[AgentStatus]] = {}
    for st in sorted(status, key=lambda s: s.t):
        last[st.agent] = st
        n_status[st.agent] = n_status.get(st.agent, 0) + 1
        if st.state in ("degraded", "failed") and st.role not in ("sim", "launcher"):
            bad.setdefault(st.agent, []).append(st)
    degraded = [f"{a} {v[-1].state} in {100 * len(v) / n_status[a]:.0f} % of its statuses (last: {v[-1].reason[:60]})"
                for a, v in sorted(bad.items())]
    fus = [s for s in last.values() if s.role == "fusion"]
    too_late = int(fus[0].extra.get("too_late", 0)) if fus else 0
    out["too_late"] = too_late
    out["late_pct"] = 100.0 * too_late / max(1, len(meas))
    out["dropped_frames"] = sum(int(s.counters.get("dropped_frames", 0)) for s in last.values())
    out["dropped_blocks"] = sum(int(s.counters.get("dropped_blocks", 0)) for s in last.values())
    out["degraded"] = sorted(degraded)
    # -- the ideal: the same measurements fused offline in capture order
    ordered = rec / "measurements_by_t.jsonl"
    lines = [ln for ln in (rec / "measurements.jsonl").read_text().splitlines() if ln.strip()]
    lines.sort(key=lambda ln: json.loads(ln).get("t", 0.0))
    ordered.write_text("\n".join(lines) + ("\n" if lines else ""))
    replay_tracks = rec / "replay_tracks.jsonl"
    cmd = [sys.executable, "-m", "common.cli", "fusion", "replay", str(ordered), "--out", str(replay_tracks)]
    if fusion_cfg is not None and fusion_cfg.exists():
        cmd += ["--config", str(fusion_cfg)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if r.returncode == 0:
        rep = [m for m in read_jsonl(replay_tracks, strict=False) if isinstance(m, Track)]
        out["gospa_replay"] = score.score(truth, rep)["gospa_mean_m"]
    else:
        out["gospa_replay"] = math.nan
        out["replay_error"] = r.stderr[-500:]
    return out


def floors(load: int, row: dict, page: dict) -> list[str]:
    miss = []
    worst = max(row["confirm_s"].values()) if row["confirm_s"] else math.inf
    if load == 1:
        if not worst <= 3.0:
            miss.append("confirm>3s")
        if not row["ids_per_intruder"] <= 1.2:
            miss.append("ids>1.2")
        if not row["cap_trk_ms"][1] <= 500:
            miss.append("p95>500ms")
        if not row["late_pct"] <= 2.0:
            miss.append("late>2%")
        if not row["gospa_live"] <= 1.2 * row["gospa_replay"]:
            miss.append("GOSPA>1.2x")
    if load >= 2:
        if not math.isfinite(worst):
            miss.append("unconfirmed")
    return miss


def fmt_ms(p: tuple[float, float]) -> str:
    return "-" if not all(map(math.isfinite, p)) else f"{p[0]:.0f}/{p[1]:.0f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", default="one_intruder,two_crossing", help="comma-separated scenario names")
    ap.add_argument("--loads", default="0,1,2", help="comma-separated numbers of extra busy processes")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--pad-s", type=float, default=1.0, help="seconds the demo runs past the scenario's end")
    ap.add_argument("--gate-m", type=float, default=1.0, help="a track within this of an intruder follows it, m")
    ap.add_argument("--no-browser", action="store_true", help="headless demo without the monitor page")
    ap.add_argument("--out", help="where the rounds' work dirs go (default: a new temp dir)")
    args = ap.parse_args(argv)
    out_dir = Path(args.out or tempfile.mkdtemp(prefix="dps-bench-live-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    print(f"bench_live: {os.cpu_count()} cores, work dirs in {out_dir}", flush=True)
    for sc in args.scenarios.split(","):
        for load in [int(x) for x in args.loads.split(",")]:
            wd = out_dir / f"{sc}-load{load}"
            if wd.exists():
                shutil.rmtree(wd)
            t_start = time.monotonic()
            page = run_round(sc, args.seed, load, wd, not args.no_browser, args.pad_s)
            rec = wd / "record" / "round-0"
            if not (rec / "truth.jsonl").exists():
                print(f"{sc} load {load}: no recording (demo exit {page['demo_rc']}):\n{page['demo_out'][-2000:]}")
                continue
            row = analyse(rec, wd / "fusion.yaml", args.gate_m)
            lags = page.get("lags_ms") or []
            row["cap_disp_ms"] = (float(np.percentile(lags, 50)), float(np.percentile(lags, 95))) if lags else (math.nan,) * 2
            row["health"] = page.get("health", [])
            row["miss"] = floors(load, row, page)
            row.update(scenario=sc, load=load, demo_rc=page["demo_rc"], wall_s=time.monotonic() - t_start)
            rows.append(row)
            (wd / "result.json").write_text(json.dumps(
                {k: v for k, v in row.items() if k != "demo_out"}, default=str, indent=1))
            print(f"  {sc} load {load}: done in {row['wall_s']:.0f} s (demo exit {page['demo_rc']})", flush=True)
    hdr = (f"{'scenario':14s} {'load':>4s} {'confirm s':>9s} {'ids/intr':>8s} {'false s':>7s} {'GOSPA':>6s} "
           f"{'replay':>6s} {'ratio':>5s} {'cap->trk':>9s} {'cap->disp':>9s} {'late %':>6s} {'drop f/b':>9s}  floors")
    print("\n" + hdr)
    print("-" * len(hdr))
    for r in rows:
        worst = max(r["confirm_s"].values()) if r["confirm_s"] else math.inf
        ratio = r["gospa_live"] / r["gospa_replay"] if r["gospa_replay"] else math.nan
        print(f"{r['scenario']:14s} {r['load']:4d} {('never' if not math.isfinite(worst) else f'{worst:.1f}'):>9s} "
              f"{r['ids_per_intruder']:8.2f} {r['false_s']:7.1f} {r['gospa_live']:6.3f} {r['gospa_replay']:6.3f} "
              f"{ratio:5.2f} {fmt_ms(r['cap_trk_ms']):>9s} {fmt_ms(r['cap_disp_ms']):>9s} {r['late_pct']:6.1f} "
              f"{r['dropped_frames']:>4d}/{r['dropped_blocks']:<4d}  {'ok' if not r['miss'] else ','.join(r['miss'])}")
    print("\nagents that said they were degraded or failed (status), and what the monitor page said:")
    for r in rows:
        print(f"  {r['scenario']} load {r['load']}: status: {'; '.join(r['degraded']) or 'none'}")
        if r["health"]:
            print(f"  {'':{len(r['scenario'])}s}         page: {'; '.join(r['health'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
