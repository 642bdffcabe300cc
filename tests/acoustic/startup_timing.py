"""Start-up time of a simulated acoustic agent process (issue 18): process start -> ready -> first measurement.

    OMP_NUM_THREADS=1 .venv/bin/python -m tests.acoustic.startup_timing [--cold] [--busy N] [--runs K]

Starts a Zenoh router and one ``agents.acoustic.main`` process with the config ``dps sim`` writes for
``one_intruder``'s array1 (agents/sim/runner.py ``agent_config``), with ``await_start``: once the agent
reports ready this script publishes the simulator's ScenarioStart (t0 = now), as ``dps sim`` does.
``--cold`` gives the agent an empty cache directory (``DPS_CACHE_DIR``; default: a shared one under /tmp,
warmed by the first run); ``--busy N`` starts N ``while True: pass`` processes beside it (stopped after).
Prints, per run: seconds from spawn to the first status, to ready, to the first measurement (and that
measurement's scenario time), and the progress reasons the agent reported while starting.
Not a test (never a timed assertion in the suite): a measurement to read.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

from tests.conftest import ROOT, free_port, wait_tcp


def _legacy(path: Path) -> bool:
    """True when the agent predates await_start (first commits of issue 18): then t0 is written in the config."""
    return "StartSignal" not in (ROOT / "agents" / "acoustic" / "main.py").read_text()


def _cpu_s(pid_box: list[int]) -> float | None:
    """CPU seconds (user + system) the process has used so far (/proc; None elsewhere)."""
    try:
        fields = Path(f"/proc/{pid_box[0]}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def run_once(cache: Path, busy: int, workdir: Path, lead_s: float = 3.0, full: bool = False) -> dict:
    from agents.sim.runner import agent_config
    from agents.sim.source import SimSourceConfig
    from common import codec
    from common.bus import BusConfig, Keys, open_session
    from common.messages import AgentStatus, Measurement, ScenarioStart

    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", DPS_CACHE_DIR=str(cache))
    router = subprocess.Popen([sys.executable, "-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
                              env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    out: dict = {"reasons": []}
    try:
        wait_tcp(port)
        bus = {"mode": "peer", "connect": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False}
        legacy = _legacy(ROOT)
        t_spawn = time.time()
        src = SimSourceConfig(scenario="one_intruder", seed=0, sensor="array1",
                              t0_unix=t_spawn + lead_s if legacy else None, await_start=not legacy)
        cfg_path = workdir / "array1.yaml"
        cfg_path.write_text(yaml.safe_dump(agent_config("acoustic", "array1", "array1", "lab", bus, src),
                                           sort_keys=False))
        keys = Keys("lab")
        sess = open_session(BusConfig(mode="peer", connect=bus["connect"], multicast_scouting=False))
        lock = threading.Lock()
        t0_box: list[float] = [src.t0_unix] if legacy else []

        def on_status(sample) -> None:
            st = codec.decode(sample.payload.to_bytes(), AgentStatus, codec.FILE_LIMITS)
            now = time.time()
            with lock:
                out["last_status"] = st
                if st.state == "degraded":
                    out.setdefault("degraded", []).append(st.reason)
                out.setdefault("first_status_s", now - t_spawn)
                if st.state == "starting" and (not out["reasons"] or out["reasons"][-1] != st.reason):
                    out["reasons"].append(st.reason)
                if st.state in ("ready", "degraded") and "ready_s" not in out:
                    out["ready_s"] = now - t_spawn
                    out["ready_cpu_s"] = _cpu_s(agent_pid)
                if st.state == "failed":
                    out["failed"] = st.reason

        def on_meas(sample) -> None:
            m = codec.decode(sample.payload.to_bytes(), Measurement, codec.FILE_LIMITS)
            with lock:
                if "first_meas_s" not in out and t0_box:
                    out["first_meas_s"] = time.time() - t_spawn
                    out["meas_cpu_s"] = _cpu_s(agent_pid)
                    out["first_meas_scenario_s"] = m.t - t0_box[0]

        agent_pid = [0]
        subs = [sess.declare_subscriber(keys.status("array1"), on_status),
                sess.declare_subscriber(keys.measurement("array1"), on_meas)]
        log = open(workdir / "array1.log", "wb")
        agent = subprocess.Popen([sys.executable, "-m", "agents.acoustic.main", "--config", str(cfg_path)],
                                 env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        agent_pid[0] = agent.pid
        pub = sess.declare_publisher(keys.sim_start)
        deadline = time.monotonic() + 300
        t_pub = 0.0
        try:
            while time.monotonic() < deadline and agent.poll() is None:
                with lock:
                    done = ("first_meas_s" in out and not full) or "failed" in out
                    ready = "ready_s" in out
                if done:
                    break
                if ready and not legacy and time.monotonic() - t_pub >= 1.0:  # repeated every second, as dps sim
                    t_pub = time.monotonic()
                    if not t0_box:
                        t0_box.append(time.time())
                    pub.put(codec.encode(ScenarioStart(t=time.time(), scenario="one_intruder", seed=0,
                                                       t0_unix=t0_box[0], source="sim")))
                time.sleep(0.05)
        finally:
            if agent.poll() is None:
                agent.terminate()
                agent.wait(20)
            out["rc"] = agent.returncode
            for s in subs:
                s.undeclare()
            sess.close()
    finally:
        for h in hogs:
            h.kill()
            h.wait()
        router.terminate()
        router.wait(10)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cold", action="store_true", help="empty cache directory")
    p.add_argument("--busy", type=int, default=0, help="busy processes beside the agent")
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--full", action="store_true", help="run the whole scenario; print the agent's final "
                   "counters (dropped blocks, latency, degraded reasons)")
    p.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "dps-startup-cache"))
    a = p.parse_args(argv)
    print(f"{'cache':5} {'busy':>4} {'status':>7} {'ready':>7} {'1st meas':>8} {'(scen. s)':>9} {'cpu@rdy':>7} "
          f"{'cpu@1st':>7}  rc  load  progress", flush=True)
    for _ in range(a.runs):
        with tempfile.TemporaryDirectory() as td:
            cache = Path(td) / "cache" if a.cold else Path(a.cache)
            r = run_once(cache, a.busy, Path(td), full=a.full)
            f = lambda k: f"{r[k]:7.2f}" if r.get(k) is not None else "      -"  # noqa: E731
            print(f"{'cold' if a.cold else 'warm':5} {a.busy:4d} {f('first_status_s')} {f('ready_s')} "
                  f"{f('first_meas_s'):>8} {f('first_meas_scenario_s'):>9} {f('ready_cpu_s')} {f('meas_cpu_s')}  "
                  f"{r.get('rc')!s:3} "
                  f"{os.getloadavg()[0]:4.1f}  {len(r['reasons'])} reasons: {r['reasons'][:3]}..{r['reasons'][-2:]}"
                  + (f"  FAILED: {r['failed']}" if "failed" in r else ""), flush=True)
            st = r.get("last_status")
            if a.full and st is not None:
                print(f"      final status: {st.state} {st.reason!r}; counters {st.counters}; "
                      f"capture latency ms {st.extra.get('capture_latency_ms')}; rates {st.rates_hz}; "
                      f"degraded {len(r.get('degraded', []))} statuses, e.g. {r.get('degraded', [''])[:1]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
