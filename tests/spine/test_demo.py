"""`dps demo --headless --duration 20` runs what exists, exits 0, scores, and leaves no process behind."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from tests.conftest import ROOT, child_env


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
