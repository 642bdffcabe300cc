"""`dps demo --headless --duration 20` runs what exists, exits 0, scores, and leaves no process behind."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import yaml

from tests.conftest import ROOT, child_env, wait_until


def dps_command() -> list[str]:
    exe = shutil.which("dps", path=str(Path(sys.executable).parent))
    return [exe] if exe else [sys.executable, "-m", "common.cli"]


def _processes_in_groups(pgids: set[int]) -> list[str]:
    """Live processes whose process group is one the demo started (its children's children included)."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        state, pgid = fields[0], int(fields[2])
        if pgid in pgids and state != "Z":
            found.append(f"{pid} ({state}): {stat[:80]}")
    return found


def test_demo_headless_runs_scores_and_cleans_up(tmp_path):
    workdir = tmp_path / "demo"
    r = subprocess.run([*dps_command(), "demo", "--headless", "--duration", "20", "--workdir", str(workdir)],
                       capture_output=True, text=True, env=child_env(), cwd=ROOT, timeout=240)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    lines = r.stdout.splitlines()
    assert any(line.startswith("score: ") for line in lines), r.stdout
    assert lines[-1] == "all processes stopped"
    procs = json.loads((workdir / "processes.json").read_text())
    assert "router" in procs
    assert all(p["returncode"] is not None for p in procs.values()), procs
    assert _processes_in_groups({p["pid"] for p in procs.values()}) == []
    # secured by default: a throwaway PKI, a TLS router with access control, every process with its own key
    assert re.search(r"router: pid \d+\s+tls/127\.0\.0\.1:\d+", r.stdout), r.stdout[:2000]
    pki = workdir / "pki"
    for name in ("router", "fusion", "demo", "sim", "cam1", "array1", "robot"):
        assert (pki / f"{name}.crt").exists() and (pki / f"{name}.key").stat().st_mode & 0o077 == 0, name
    for name in ("fusion", "sim/round-0/cam1", "sim/round-0/array1", "sim/round-0/robot"):
        cfg = yaml.safe_load((workdir / f"{name}.yaml").read_text())
        assert cfg["bus"]["mode"] == "client" and cfg["bus"]["tls"]["cert"].endswith(f"{cfg['agent_id']}.crt"), name


def _agent_pid(sim_log: Path, agent: str) -> int | None:
    try:
        m = re.search(rf" {agent}: pid (\d+)", sim_log.read_text())
    except OSError:
        return None
    return int(m.group(1)) if m else None


def test_agent_killed_at_start_is_named_in_the_output_and_the_exit_status(tmp_path):
    """kill -9 of the acoustic agent while it starts: the demo names it, goes on with the others (the scenario
    still starts), and a --headless run exits 1."""
    workdir = tmp_path / "demo"
    proc = subprocess.Popen([*dps_command(), "demo", "--headless", "--duration", "5", "--workdir", str(workdir)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=child_env(), cwd=ROOT)
    try:
        pid = wait_until(lambda: _agent_pid(workdir / "sim.log", "array1"), 120, "the acoustic agent's pid")
        os.kill(pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, out
    assert re.search(r"FAILED: array1 failed( at start)? \(killed by signal 9\)", out), out
    assert "scenario 'one_intruder' (seed 1) starts in" in out, out  # the others went on
    assert out.splitlines()[-1] == "all processes stopped"


def test_one_intruder_is_confirmed_within_3_s_with_a_busy_process_beside_it(tmp_path):
    """The issue's floor as a guard sees it: with one extra busy process on the machine, the intruder of
    one_intruder gets a confirmed track (as it reached a bus subscriber) within 3 s of its appearance."""
    from common.codec import read_jsonl
    from common.messages import GroundTruth, Track
    from fusion_server.score import first_confirmations

    workdir = tmp_path / "demo"
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        r = subprocess.run([*dps_command(), "demo", "--headless", "--duration", "20", "--workdir", str(workdir)],
                           capture_output=True, text=True, env=child_env(), cwd=ROOT, timeout=400)
    finally:
        busy.kill()
        busy.wait()
    assert r.returncode == 0, r.stdout[-3000:]
    rec = workdir / "record" / "round-0"
    truth = [m for m in read_jsonl(rec / "truth.jsonl", strict=False) if isinstance(m, GroundTruth)]
    tracks = [m for m in read_jsonl(rec / "tracks.jsonl", strict=False) if isinstance(m, Track)]
    conf = first_confirmations(truth, tracks, gate_m=1.0)
    assert set(conf) == {"p1"}, conf
    assert conf["p1"]["delay_s"] <= 3.0, (conf, r.stdout[-2000:])
