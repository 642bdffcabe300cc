"""`dps sim --scenario`: truth on the bus equals the world's truth; agents get a SimSourceConfig; --record."""

import subprocess
import sys
import time

import pytest
import yaml

from agents.sim.scenario import load_scenario
from agents.sim.world import World
from common.bus import BusConfig, open_session
from common.codec import read_jsonl
from common.messages import GroundTruth, Measurement
from tests.conftest import spawn, stop
from tests.spine._bus import Collector


def _short_scenario(tmp_path):
    sc = load_scenario("one_intruder").model_dump()
    sc.update(name="short_walk", duration_s=3.0, site="simtest")
    sc["intruders"][0]["start_s"] = 0.0
    f = tmp_path / "short_walk.yaml"
    f.write_text(yaml.safe_dump(sc))
    return f


def test_runner_publishes_world_truth_and_spawns_agents(router, tmp_path):
    scen = _short_scenario(tmp_path)
    rec = tmp_path / "rec"
    speed, seed = 2.0, 5
    session = open_session(BusConfig(**router.bus()))
    try:
        truth = Collector(session, "dps/simtest/truth")
        meas = Collector(session, "dps/simtest/meas/*")
        # the probe agent is a fresh Python process (numpy, zenoh, config): on a loaded 2-core CI run its start
        # took more than the 3 s lead this test once gave it, and it joined after the 1.5 s scenario had ended
        t0 = round(time.time() + 10.0, 3)
        proc = spawn(["-m", "common.cli", "sim", "--scenario", str(scen), "--seed", str(seed), "--speed", str(speed),
                      "--connect", router.endpoint, "--t0", f"{t0:.3f}", "--record", str(rec), "--exit-at-end",
                      "--agents", "acoustic", "--agent-module", "acoustic=tests.sim.sim_probe_agent",
                      "--workdir", str(tmp_path / "work")],
                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            out, _ = proc.communicate(timeout=60)
        finally:
            stop(proc)
        assert proc.returncode == 0, out
        time.sleep(0.3)
    finally:
        session.close()
    world = World(load_scenario(scen), seed)
    got = [m for m in truth.messages() if isinstance(m, GroundTruth)]
    assert len(got) >= 10, out
    for g in got:
        t_s = (g.t - t0) * speed
        assert -1e-6 <= t_s <= 3.0 + 1e-6
        want = world.truth_at(t_s)
        for o, w in zip(sorted(g.objects, key=lambda o: o.id), sorted(want.objects, key=lambda o: o.id)):
            assert o.id == w.id and o.kind == w.kind
            assert (o.x_m, o.y_m) == pytest.approx((w.x_m, w.y_m), abs=1e-6)
            assert (o.vx_mps, o.vy_mps) == pytest.approx((w.vx_mps * speed, w.vy_mps * speed), abs=1e-6)
    # the probe agent got a SimSourceConfig with the shared t0/speed and reported the same world
    ms = [m for m in meas.messages() if isinstance(m, Measurement)]
    log = tmp_path / "work" / "array1.log"
    assert ms, out + "\nprobe agent log:\n" + (log.read_text() if log.exists() else "(none)")
    for m in ms:
        assert m.agent == "array1" and m.attrs["sensor_id"] == "array1"
        p = world.people_at(m.attrs["t_s"])[0]
        assert m.detections[0].z == pytest.approx([p.x_m, p.y_m], abs=1e-6)
    # the recording holds the same truth and the measurements
    rec_truth = list(read_jsonl(rec / "truth.jsonl"))
    assert len(rec_truth) == len(got)
    assert len(list(read_jsonl(rec / "measurements.jsonl"))) >= 1


def _run_sim(router, tmp_path, scen, env_extra: dict, timeout_s: float = 90.0, extra: tuple = ()):
    import os

    from tests.conftest import child_env

    env = dict(child_env(), **env_extra)
    proc = subprocess.Popen(
        [sys.executable, "-m", "common.cli", "sim", "--scenario", str(scen), "--seed", "1",
         "--connect", router.endpoint, "--exit-at-end", "--agents", "acoustic",
         "--agent-module", "acoustic=tests.sim.sim_probe_agent", "--workdir", str(tmp_path / "work"), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=os.getcwd())
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    finally:
        stop(proc)
    return proc.returncode, out


def test_scenario_starts_only_once_every_agent_is_ready(router, tmp_path):
    """Without --t0 the scenario's t0 comes after the slow agent's ready (its start-up took 4 s here), and the
    agent renders from that t0: its first measurement's scenario time is near 0, not 4 s into the scenario."""
    scen = _short_scenario(tmp_path)
    session = open_session(BusConfig(**router.bus()))
    try:
        starts = Collector(session, "dps/simtest/sim/start")
        meas = Collector(session, "dps/simtest/meas/*")
        status = Collector(session, "dps/simtest/status/array1")
        rc, out = _run_sim(router, tmp_path, scen, {"DPS_PROBE_READY_DELAY_S": "4"})
        time.sleep(0.3)
    finally:
        session.close()
    assert rc == 0, out
    assert "every agent is ready" in out, out
    from common.messages import AgentStatus, ScenarioStart

    st = [m for m in starts.messages() if isinstance(m, ScenarioStart)]
    assert st and len({m.t0_unix for m in st}) == 1, out  # repeated, never moved
    t0 = st[0].t0_unix
    ready_t = min(m.t for m in status.messages() if isinstance(m, AgentStatus) and m.state == "ready")
    starting_t = min(m.t for m in status.messages() if isinstance(m, AgentStatus) and m.state == "starting")
    assert ready_t - starting_t >= 3.5  # the probe's start-up delay, seen on the bus
    assert t0 >= ready_t  # the scenario did not start before the agent was ready
    ms = [m for m in meas.messages() if isinstance(m, Measurement)]
    assert ms, out
    assert min(m.attrs["t_s"] for m in ms) < 0.6  # measured from the scenario's start (probe period 0.2 s)


def test_agent_failing_at_start_is_named_with_its_reason_and_the_run_fails(router, tmp_path):
    """The failure is said in the terminal and as an agent_failed Event (for the monitor's timeline); the
    scenario still runs (without that agent) and the exit status is 1."""
    scen = _short_scenario(tmp_path)
    session = open_session(BusConfig(**router.bus()))
    try:
        events = Collector(session, "dps/simtest/events")
        rc, out = _run_sim(router, tmp_path, scen, {"DPS_PROBE_FAIL": "espeak-ng missing"})
        time.sleep(0.3)
    finally:
        session.close()
    assert rc == 1, out
    assert "array1 failed at start (exit code 3): failed: espeak-ng missing" in out, out
    assert "scenario starts at" in out and "without array1" in out, out
    from common.messages import Event

    ev = [e for e in events.messages() if isinstance(e, Event) and e.kind == "agent_failed"]
    assert len(ev) == 1 and ev[0].attrs["agent"] == "array1" and "espeak-ng missing" in ev[0].text, ev


def test_agent_not_ready_in_time_is_named(router, tmp_path):
    scen = _short_scenario(tmp_path)
    rc, out = _run_sim(router, tmp_path, scen, {"DPS_PROBE_READY_DELAY_S": "60"}, extra=("--ready-timeout-s", "3"))
    assert rc == 1, out
    assert "array1 was not ready within 3 s: starting: probe start-up work (60 s)" in out, out


def test_failure_reason_is_read_from_the_log_when_the_last_status_was_lost(tmp_path):
    """An agent that exits right after publishing "failed" may leave before its status crosses the bus: the
    runner then names the reason its log states, not "no status yet"."""
    from agents.sim.runner import AgentWatcher, describe

    (tmp_path / "array1.log").write_text(
        "2026-12-22 05:09:40,010 dps INFO probe 'array1' is starting: probe start-up work (0 s)\n"
        "2026-12-22 05:09:40,020 dps WARNING probe 'array1' is failed: espeak-ng missing\n"
        "2026-12-22 05:09:40,030 dps INFO probe 'array1' left the bus\n")
    assert describe("array1", AgentWatcher(), tmp_path) == "failed: espeak-ng missing"
    # another agent's failure line in the same file is not taken for this one's
    (tmp_path / "cam1.log").write_text("x WARNING probe 'array1' is failed: espeak-ng missing\nx last\n")
    assert describe("cam1", AgentWatcher(), tmp_path) == "unknown (no status yet); last log line: x last"


def test_temp_work_dir_is_removed_at_the_end_unless_kept(router, tmp_path):
    """A round of ``dps sim`` without --workdir leaves nothing behind in the temp directory (issue 22);
    ``--keep`` keeps it and says where."""
    import os
    import re

    scen = _short_scenario(tmp_path)
    env = {"TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    cmd = [sys.executable, "-m", "common.cli", "sim", "--scenario", str(scen), "--site", "simtest",
           "--connect", router.endpoint, "--agent-module", "acoustic=tests.sim.sim_probe_agent", "--agents",
           "acoustic", "--exit-at-end", "--speed", "4"]
    from tests.conftest import ROOT, child_env

    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT, env={**child_env(), **env})
    assert r.returncode == 0, r.stdout + r.stderr
    assert os.listdir(tmp_path / "tmp") == [], os.listdir(tmp_path / "tmp")
    r = subprocess.run([*cmd, "--keep"], capture_output=True, text=True, timeout=120, cwd=ROOT,
                       env={**child_env(), **env})
    assert r.returncode == 0, r.stdout + r.stderr
    kept = re.search(r"agent configs and logs kept in (\S+)", r.stdout)
    assert kept and os.path.isdir(kept.group(1)) and os.listdir(tmp_path / "tmp") != []
