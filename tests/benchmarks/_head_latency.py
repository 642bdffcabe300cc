"""The live latency rows of ``bench_binaural.py`` (issue 23 item 8, floor d: capture to published measurement
<= 200 ms, seed 001's figure): the real thing, on a loaded machine.

Per head setting - the 0.1 s hop (``head.block_s`` default, ours) and the previous 0.5 s block (``head.block_s:
0.5``, the baseline) - a fresh ``dps router`` on a free loopback port, the robot agent as a separate OS process
with its simulated head in a scenario made from ``head_talkers`` (ana talking 52 deg to the robot's left, bob
silent ahead, cem moving his lips without a sound; all standing from the start), and one CPU burner process
(``python3 -c 'while True: pass'``) the whole time, as CI's other load. A test-side bus session collects the
head's ``Measurement`` s (``attrs.role == "robot_head"``) and the robot's status. After a warm-up, over the
measured span:

- capture -> received (s), p50 and p95: the measurement's ``t`` (its hop's capture end, the robot's clock) to its
  arrival at the test-side subscriber (same machine, same clock): publication plus the bus, so an upper bound
  of capture -> published; floor p95 <= 0.200 s for ours;
- the robot's own ``latency_p95_s`` (capture -> published, last 100 hops) and ``latency_after_sense_s`` (data in
  hand -> published), ``sense_s_per_block`` (the simulator rendering the ears and frames) and
  ``proc_s_per_block`` (``HeadPipeline``), wall and the head worker's CPU (``*_cpu_s_per_block``), from its last
  status, and the face thread's CPU (core s per s);
- the robot process's CPU (core s per s of the span), the same per second of audio it processed (what the head
  needs: a machine whose other load leaves the robot less falls behind, whatever the hop) and the machine's
  load average;
- dropped hops per minute (``dropped_blocks`` of the status, difference over the span) and the audio they held
  (s per minute).

``args``: ``.quick`` (a shorter span), ``.duration`` (the span is ``max(10, 4 duration)`` s, quick 10 s), ``.seed``
(the scenario's seed).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

LATENCY_FLOOR_S = 0.200
WARMUP_S = 4.0  # after "ready": the localizer's window filled, the head turned to ana, caches warm

#: (method label, head section overrides, judged against the floor)
SETTINGS = [("bob hop 0.1 s (ours)", {}, True),
            ("bob block 0.5 s (previous)", {"block_s": 0.5}, False),
            ("sig hop 0.1 s (ours)", {"binaural": {"method": "sig"}}, True)]


def _scenario(path: Path) -> tuple[Path, float, int]:
    """head_talkers with everyone standing where they stop, ana talking from 1 s to the end, cem's false lips
    from 1 s; returns (file, RT60 s, talkers who speak)."""
    from agents.sim.scenario import SCENARIO_DIR

    sc = yaml.safe_load((SCENARIO_DIR / "head_talkers.yaml").read_text())
    sc["name"] = "head_latency"
    sc["duration_s"] = 180  # the robot starts in 10-30 s on a busy machine; the sound is synthesized at start
    for p in sc["intruders"]:
        p["path_m"], p["start_s"] = [p["path_m"][-1]], 0.0
        if p["id"] == "ana":
            p["talking"] = [{"start_s": 1.0, "end_s": 180.0}]
        elif p["id"] == "cem":
            p["talking"] = [{"start_s": 1.0, "end_s": 180.0, "lips_only": True}]
        else:
            p["talking"] = []
    path.write_text(yaml.safe_dump(sc))
    n_talk = sum(1 for p in sc["intruders"] for s in p["talking"] if not s.get("lips_only"))
    return path, float(sc["room"]["rt60_s"]), n_talk


def _run_one(workdir: Path, scenario: Path, head: dict, seed: int, span_s: float) -> dict:
    """One live run: router, burner, robot; the measurements' latencies and the robot's head status."""
    from agents.robot.head.pipeline import HeadConfig
    from common.messages import Measurement
    from tests.conftest import free_port, spawn, stop, wait_tcp
    from common.bus import BusConfig, open_session
    from tests.spine._bus import Collector

    port = free_port()
    router = spawn(["-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"], stdout=subprocess.DEVNULL)
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    robot = None
    session = None
    try:
        wait_tcp(port)
        bus = {"mode": "peer", "connect": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False}
        t0 = time.time() + 1.0
        cfg = {"agent_id": "robot", "site": "test", "bus": bus, "status_period_s": 0.5,
               "source": {"scenario": str(scenario), "t0_unix": t0, "sensor": "robot_cam", "seed": int(seed)},
               "head": dict(head)}
        (workdir / "robot.yaml").write_text(yaml.safe_dump(cfg))
        session = open_session(BusConfig(**bus))
        status = Collector(session, "dps/test/status/robot")
        meas = Collector(session, "dps/test/meas/robot")
        robot = spawn(["-m", "agents.robot.main", "--config", str(workdir / "robot.yaml")],
                      stdout=subprocess.PIPE, text=True)
        line = robot.stdout.readline().strip()
        if line != "ready":
            raise RuntimeError(f"robot did not start: {line!r}")
        time.sleep(WARMUP_S)
        t_a, cpu_a = time.time(), _cpu_s(robot.pid)
        st_a = _last_head(status)
        time.sleep(span_s)
        t_b, cpu_b = time.time(), _cpu_s(robot.pid)
        st_b = _last_head(status)
        with meas.lock:
            items = list(meas.items)
        lat = np.array([t_rx - m.t for t_rx, m in items if isinstance(m, Measurement)
                        and m.attrs.get("role") == "robot_head" and t_a <= m.t <= t_b])
        if st_a is None or st_b is None:
            raise RuntimeError("no head status from the robot")
        block_s = float(head.get("block_s", HeadConfig().block_s))
        minutes = (t_b - t_a) / 60.0
        dropped = float(st_b["dropped_blocks"] - st_a["dropped_blocks"])
        return {"lat": lat, "status": st_b, "dropped_per_min": dropped / minutes,
                "dropped_audio_s_per_min": dropped * block_s / minutes,
                "hops_per_min": float(st_b["blocks"] - st_a["blocks"]) / minutes, "alive": robot.poll() is None,
                "cpu": (cpu_b - cpu_a) / (t_b - t_a), "load": _loadavg(),
                "face_cpu": math.nan if st_b.get("face_thread_cpu_s") is None or st_a.get("face_thread_cpu_s") is None
                else (st_b["face_thread_cpu_s"] - st_a["face_thread_cpu_s"]) / (t_b - t_a)}
    finally:
        if robot is not None:
            stop(robot)
        if session is not None:
            session.close()
        burner.kill()
        burner.wait(5)
        stop(router)


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def _loadavg() -> float:
    """The machine's 1-minute load average (runnable processes; NaN where unknown)."""
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return math.nan


def _last_head(status) -> dict | None:
    from common.messages import AgentStatus

    for m in reversed(status.messages()):
        if isinstance(m, AgentStatus) and "head" in m.extra:
            return dict(m.extra["head"])
    return None


def latency_rows(args) -> list[tuple]:
    """The live latency rows (module docstring): per setting, p50/p95 capture -> received (floor p95 <= 0.200 s
    for ours), the robot's own p95 and after-sense latency, sense and processing per hop, dropped hops and audio
    per minute."""
    span_s = 10.0 if getattr(args, "quick", False) else max(10.0, 4.0 * float(getattr(args, "duration", 4.0)))
    seed = int(getattr(args, "seed", 23))
    rows: list[tuple] = []
    with tempfile.TemporaryDirectory(prefix="dps-head-latency-") as tmp:
        scenario, rt60, n_talk = _scenario(Path(tmp) / "head_latency.yaml")
        for label, head, ours in SETTINGS:
            wd = Path(tmp) / f"run{len(rows)}"
            wd.mkdir()
            r = _run_one(wd, scenario, head, seed, span_s)
            lat, st = r["lat"], r["status"]
            n = len(lat)
            p50 = float(np.percentile(lat, 50)) if n else math.nan
            p95 = float(np.percentile(lat, 95)) if n else math.nan
            floor = f"<= {LATENCY_FLOOR_S:g}" if ours else ""
            rows.append((label, rt60, n_talk, f"capture->received p50 (s, {n} meas)", p50, "", None))
            rows.append((label, rt60, n_talk, f"capture->received p95 (s, {n} meas)", p95, floor,
                         (n > 0 and p95 <= LATENCY_FLOOR_S) if ours else None))
            for key, metric in (("latency_p95_s", "robot's capture->published p95 (s)"),
                                ("latency_after_sense_s", "robot's after-sense latency (s)"),
                                ("sense_s_per_block", "sense s per hop (simulator rendering)"),
                                ("proc_s_per_block", "processing s per hop (HeadPipeline)"),
                                ("sense_cpu_s_per_block", "sense CPU s per hop"),
                                ("proc_cpu_s_per_block", "processing CPU s per hop")):
                v = st.get(key)
                rows.append((label, rt60, n_talk, metric, math.nan if v is None else float(v), "", None))
            rows.append((label, rt60, n_talk, "face thread CPU (core s per s)", r["face_cpu"], "", None))
            rows.append((label, rt60, n_talk, "robot process CPU (core s per s)", r["cpu"], "", None))
            kept = 1.0 - r["dropped_audio_s_per_min"] / 60.0  # share of the audio the head processed
            rows.append((label, rt60, n_talk, "robot CPU per s of audio processed (core s)",
                         r["cpu"] / kept if kept > 0.05 else math.nan, "", None))
            rows.append((label, rt60, n_talk, f"machine load average ({os.cpu_count()} cores)", r["load"], "",
                         None))
            rows.append((label, rt60, n_talk, "hops per minute", r["hops_per_min"], "", None))
            rows.append((label, rt60, n_talk, "dropped hops per minute", r["dropped_per_min"], "", None))
            rows.append((label, rt60, n_talk, "dropped audio (s per minute)", r["dropped_audio_s_per_min"], "",
                         None))
            if not r["alive"]:
                rows.append((label, rt60, n_talk, "robot process alive at the end", 0.0, "== 1", False))
    return rows


if __name__ == "__main__":  # a quick look without bench_binaural: python -m tests.benchmarks._head_latency
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=23)
    a = ap.parse_args()
    for row in latency_rows(a):
        m, rt60, n, metric, val, floor, ok = row
        print(f"{m:<28} {rt60:>5} {n:>4}  {metric:<46} {val:>8.3f}  {floor:<8} "
              f"{'' if ok is None else ('ok' if ok else 'FAIL')}", flush=True)
