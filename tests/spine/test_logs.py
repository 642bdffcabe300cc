"""Logs (issue 22): ``--log-format json`` anywhere on a dps command line gives one JSON object per line, naming the
process and the agent, for the process and those it spawns; a bad format is refused in words."""

from __future__ import annotations

import json
import subprocess
import sys

import yaml

from tests.conftest import ROOT, child_env, spawn, stop, wait_until


def test_json_logs_name_the_process_and_agent(router, tmp_path):
    (tmp_path / "fusion.yaml").write_text(yaml.safe_dump(
        {"agent_id": "fus9", "site": "logs", "bus": router.bus(), "status_period_s": 0.3}))
    err = tmp_path / "fusion.err"
    with err.open("wb") as f:
        proc = spawn(["-m", "common.cli", "fusion", "run", "--config", str(tmp_path / "fusion.yaml"),
                      "--log-format", "json"], stderr=f)
        try:
            wait_until(lambda: "tracking site" in err.read_text(errors="replace"), 30, "the fusion server's start")
        finally:
            stop(proc)
    lines = [ln for ln in err.read_text().splitlines() if ln.strip()]
    assert lines
    objs = [json.loads(ln) for ln in lines]  # every line is one JSON object
    start = next(o for o in objs if "tracking site" in o["message"])
    assert start["process"] == "fusion" and start["agent"] == "fus9" and start["level"] == "INFO"
    assert all({"t", "level", "process", "agent", "logger", "message"} <= set(o) for o in objs)


def test_log_format_is_passed_to_spawned_processes_and_checked():
    from common.logs import ENV_FORMAT, take_format_flag

    import os

    before = os.environ.get(ENV_FORMAT)
    try:
        assert take_format_flag(["sim", "--log-format=json", "--fast"]) == ["sim", "--fast"]
        assert os.environ[ENV_FORMAT] == "json"  # what children inherit
    finally:
        if before is None:
            os.environ.pop(ENV_FORMAT, None)
        else:
            os.environ[ENV_FORMAT] = before
    r = subprocess.run([sys.executable, "-m", "common.cli", "--log-format", "xml", "router", "--help"],
                       capture_output=True, text=True, env=child_env(), cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "--log-format 'xml': choose text or json" in r.stderr
