"""Issue 18 for the acoustic agent: newest audio first, the real-time budget, readiness, failure, caches.

Sources whose consumer is slower than their rate deliver the newest block and count the skipped ones;
the load monitor's hysteresis; the agent process on a real bus reports starting -> ready (waiting for the
simulator's ScenarioStart, then running), coverage, hearing and capture latency; without espeak-ng it
reports failed with the reason and exits non-zero; a cache file is never half-written, even when the
writing process is killed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import yaml

from agents.acoustic.array import ArrayConfig
from agents.acoustic.realtime import Hearing, LoadMonitor, Shedding, reduced_localizer
from agents.acoustic.interface import blocks_to_skip
from agents.acoustic.sources import FileAudioSource
from agents.sim.audio_source import SimAudioSource
from agents.sim.source import SimSourceConfig
from common import codec
from common.messages import AgentStatus, Measurement, ScenarioStart
from tests.conftest import ROOT, child_env, spawn, stop
from tests.spine._bus import Collector, bus_session

SCENARIOS = ROOT / "agents" / "sim" / "scenarios"


def _scenario(tmp_path: Path, voice: bool = False) -> Path:
    """one_intruder with or without its voice (same room and array: the session's RIR cache serves it)."""
    sc = yaml.safe_load((SCENARIOS / "one_intruder.yaml").read_text())
    if not voice:
        sc["intruders"][0].pop("voice", None)
    path = tmp_path / ("with_voice.yaml" if voice else "no_voice.yaml")
    path.write_text(yaml.safe_dump(sc))
    return path


# ------------------------------------------------------------------------------------------------
# newest data first
# ------------------------------------------------------------------------------------------------
def test_blocks_to_skip_keeps_the_newest_complete_block():
    assert blocks_to_skip(0, 1024, 4000) == 0
    assert blocks_to_skip(4000, 1024, 4000) == 0        # at the limit: nothing skipped
    assert blocks_to_skip(4001, 1024, 4000) == 3        # 3 whole blocks; < 1 block of lag remains
    assert blocks_to_skip(5 * 1024 + 10, 1024, 0) == 5
    assert blocks_to_skip(float("nan"), 1024, 0) == 0


def _check_newest_first(read, block_s: float, now_s, slow_s: float, n_reads: int, max_lag_s: float):
    """Read n_reads blocks, the consumer taking slow_s per block (slower than the block rate); every block
    after the first must end within one block (+ max_lag_s) of "now", and the capture-time gaps must add
    up to exactly the blocks the source says it skipped. Returns (gaps in blocks, dropped per read)."""
    ts, lags = [], []
    for _ in range(n_reads):
        t_read = now_s()
        x, t = read()
        assert x is not None
        ts.append(t)
        lags.append(t_read - (t + block_s))  # how old the block's end was when the consumer asked
        time.sleep(slow_s)  # the slow consumer: this is the behaviour under test, not a wait
    gaps = np.round(np.diff(ts) / block_s).astype(int) - 1
    assert (gaps >= 0).all()
    # the delivered block is the newest complete one: its end is less than one block (+ the allowed lag)
    # before the moment the consumer asked (a small margin for the read itself on a loaded machine)
    assert max(lags[1:]) < block_s + max_lag_s + 0.02, lags
    return gaps


def test_sim_source_slow_consumer_gets_the_newest_block_and_counts_the_rest(tmp_path, scenario_rir_cache):
    cfg = SimSourceConfig(scenario=str(_scenario(tmp_path)), seed=0, sensor="array1",
                          t0_unix=time.time(), speed=1.0)
    src = SimAudioSource(cfg, block=1024, pace=True, max_lag_s=0.0)
    block_s = src.block / src.array.sample_rate_hz
    src.read_block()  # joins the scenario at its current time
    d0 = src.dropped_blocks
    gaps = _check_newest_first(src.read_block, block_s, time.time,
                               slow_s=3.2 * block_s, n_reads=8, max_lag_s=0.0)
    # every block the consumer was too slow for was skipped and counted, none queued
    assert src.dropped_blocks - d0 == gaps.sum() > 0
    assert gaps[1:].min() >= 2  # 3.2 blocks of work per block: at least 2 skipped each time


def test_sim_source_awaiting_start_renders_nothing_before_start(tmp_path, scenario_rir_cache):
    cfg = SimSourceConfig(scenario=str(_scenario(tmp_path)), seed=0, sensor="array1", await_start=True)
    src = SimAudioSource(cfg, block=1024, pace=True)
    assert not src.started
    with pytest.raises(Exception, match="not started"):
        src.read_block()
    t0 = time.time() - 5.0  # a start 5 s ago: the source joins at scenario time ~5 s, without "dropping"
    src.start(t0)
    x, t = src.read_block()
    assert x.shape == (32, 1024) and src.dropped_blocks == 0
    assert 4.5 <= t - t0 <= time.time() - t0


def test_realtime_file_source_slow_consumer_gets_the_newest_block(tmp_path):
    arr = ArrayConfig(n_mics=4, n_channels=4, sample_rate_hz=8000)
    n = 8000 * 20
    sf.write(str(tmp_path / "f.wav"), np.zeros((n, 4), np.float32), 8000, subtype="FLOAT")
    src = FileAudioSource(tmp_path / "f.wav", arr, block=256, t0_unix=0.0, realtime=True, max_lag_s=0.05)
    block_s = 256 / 8000
    src.read_block()
    wall0 = src._wall0  # the file's "capture" clock: sample 0 at the first read
    gaps = _check_newest_first(src.read_block, block_s, lambda: time.monotonic() - wall0,
                               slow_s=4.5 * block_s, n_reads=10, max_lag_s=0.05)
    assert src.dropped_blocks == gaps.sum() > 0
    # a non-realtime file (offline processing) never skips
    off = FileAudioSource(tmp_path / "f.wav", arr, block=256)
    off.read_block()
    time.sleep(0.2)
    x, t = off.read_block()
    assert t == pytest.approx(256 / 8000) and off.dropped_blocks == 0


# ------------------------------------------------------------------------------------------------
# budget, hysteresis, hearing
# ------------------------------------------------------------------------------------------------
def test_load_monitor_enters_and_recovers_with_hysteresis():
    m, t, dt = LoadMonitor(window_s=2.0, recover_s=5.0, min_audio_s=1.0), 0.0, 0.064
    for k in range(50):  # on budget (the first blocks pay one-off costs: not judged on their own)
        t += dt
        assert not m.observe(t, dt, (5.0 if k == 0 else 0.5) * dt)
    for _ in range(40):  # 1.5x real time
        t += dt
        m.observe(t, dt, 1.5 * dt)
    assert m.behind and m.load > 1.0 and "cannot keep up" in m.reason()
    t_ok = t
    while t - t_ok < 4.5:  # back on budget: still degraded until recover_s has passed (no flapping)
        t += dt
        m.observe(t, dt, 0.3 * dt)
        assert m.behind or t - t_ok >= 2.0  # the window must first forget the overload
    assert m.behind and m.reason().startswith("recovering")
    for _ in range(int(3.0 / dt)):
        t += dt
        m.observe(t, dt, 0.3 * dt)
    assert not m.behind and m.reason() == ""
    # skipped blocks alone (work on budget, but the source dropped audio) also mean behind
    for _ in range(40):  # one block skipped per block delivered, over a whole window: half the audio
        t += dt
        m.observe(t, dt, 0.3 * dt, skipped=1)
    assert m.behind and m.dropped == pytest.approx(0.5, abs=0.02)


def test_shedding_pauses_beams_first_then_reduces_localization_and_says_so():
    m, t, dt = LoadMonitor(window_s=2.0, recover_s=5.0, min_audio_s=1.0), 0.0, 0.064
    sh = Shedding(has_beams=True, escalate_s=2.0)
    for _ in range(40):
        t += dt
        m.observe(t, dt, 0.5 * dt)
        assert not sh.update(t, m) and sh.beams and not sh.reduced_localizer
    t1 = None
    while t1 is None:  # 2x real time: beams go first, localization stays whole
        t += dt
        m.observe(t, dt, 2.0 * dt)
        if sh.update(t, m):
            t1 = t
    assert m.behind and sh.level == 1 and not sh.beams and not sh.reduced_localizer
    assert "listening to tracks paused" in m.reason(sh.describe())
    assert "localizing" not in m.reason(sh.describe())
    while t + dt - t1 < 1.95:  # without beams still over budget: escalation waits escalate_s
        t += dt
        m.observe(t, dt, 1.3 * dt)
        sh.update(t, m)
        assert sh.level == 1
    for _ in range(10):
        t += dt
        m.observe(t, dt, 1.3 * dt)
        sh.update(t, m)
    assert sh.level == 2 and sh.reduced_localizer and "localizing with less work" in m.reason(sh.describe())
    while m.behind:  # on budget again: everything back once the monitor recovers
        t += dt
        m.observe(t, dt, 0.2 * dt)
        sh.update(t, m)
    assert sh.level == 0 and sh.beams and sh.describe() == "full"
    # without beams, the localizer is what is shed at once
    m2, sh2, t = LoadMonitor(window_s=2.0, min_audio_s=1.0), Shedding(has_beams=False), 0.0
    for _ in range(40):
        t += dt
        m2.observe(t, dt, 2.0 * dt)
        sh2.update(t, m2)
    assert sh2.level == 2


def test_reduced_localizer_and_hearing():
    from agents.acoustic.localization.localize import LocalizerConfig

    r = reduced_localizer(LocalizerConfig(echo_height_search_sigmas=2.5))
    assert r.pair_config == 1 and r.echo_height_search_sigmas == 0.0
    h = Hearing(window_s=5.0)
    assert h.status(100.0) == {"hearing": False, "last_sound_age_s": None}
    h.update(0, 10.0)
    h.update(3, 11.0)   # active frames counted in this block
    h.update(3, 12.0)   # none new
    assert h.status(12.0) == {"hearing": True, "last_sound_age_s": 1.0}
    assert h.status(16.5)["hearing"] is False


# ------------------------------------------------------------------------------------------------
# the agent process on a real bus
# ------------------------------------------------------------------------------------------------
def _agent_config(path: Path, router, scenario: str, **source) -> Path:
    from agents.sim.runner import agent_config

    src = SimSourceConfig(scenario=scenario, seed=0, sensor="array1", **source)
    cfg = agent_config("acoustic", "array1", "array1", "test", router.bus(), src)
    cfg["status_period_s"] = 0.5
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_agent_reports_starting_then_ready_then_measures_with_coverage(router, tmp_path, scenario_rir_cache):
    cache = Path(os.environ["DPS_CACHE_DIR"])
    cold = len(list((cache / "rir").glob("*.npy"))) < 2  # one_intruder needs 2 grids (voice, footsteps)
    cfg = _agent_config(tmp_path / "a.yaml", router, "one_intruder", await_start=True)
    sess = bus_session(router)
    status = Collector(sess, "dps/test/status/array1")
    meas = Collector(sess, "dps/test/meas/array1")
    proc = spawn(["-m", "agents.acoustic.main", "--config", str(cfg)], stdout=subprocess.DEVNULL,
                 stderr=subprocess.PIPE)
    try:
        # ready, but waiting for the simulator (a cold cache computes the room impulse responses first)
        status.wait_for(lambda s: isinstance(s, AgentStatus) and s.state == "ready", timeout_s=240)
        sts = [s for s in status.messages() if isinstance(s, AgentStatus)]
        assert sts[0].state == "starting"
        reasons = [s.reason for s in sts if s.state == "starting"]
        print("start-up steps:", reasons)
        if cold:
            assert any(r.startswith("computing room impulse responses") and "/" in r for r in reasons), reasons
        ready = [s for s in sts if s.state == "ready"]
        assert ready[0].reason == "waiting for the scenario to start"
        assert ready[0].extra["coverage"] == {"kind": "audible"}
        assert not meas.messages()  # the scenario clock has not started: nothing rendered, nothing measured
        # the simulator's start (repeated, as dps sim does); the scenario began 7.5 s ago (the voice at 9 s)
        t0 = time.time() - 7.5
        pub = sess.declare_publisher("dps/test/sim/start")
        deadline = time.monotonic() + 60
        while not meas.messages() and time.monotonic() < deadline and proc.poll() is None:
            pub.put(codec.encode(ScenarioStart(t=time.time(), scenario="one_intruder", seed=0, t0_unix=t0)))
            time.sleep(0.2)
        _, m = meas.wait_for(lambda m: isinstance(m, Measurement), timeout_s=5)
        assert m.attrs["coverage"] == {"kind": "audible"}
        assert m.t >= t0 + 7.0  # joined at the current scenario time, not at its start
        _, st = status.wait_for(lambda s: isinstance(s, AgentStatus) and "capture_latency_ms" in s.extra
                                and s.extra.get("last_sound_age_s") is not None, timeout_s=15)
        assert st.state in ("ready", "degraded") and st.extra["coverage"] == {"kind": "audible"}
        lat = st.extra["capture_latency_ms"]
        assert lat["n"] >= 1 and 0 < lat["p50"] <= lat["p95"] <= lat["max"] < 10_000
        assert isinstance(st.extra["hearing"], bool)
        assert st.state != "ready" or st.reason == ""
    finally:
        stop(proc)
        sess.close()


def test_agent_without_espeak_ng_reports_failed_and_exits_nonzero(router, tmp_path):
    cfg = _agent_config(tmp_path / "a.yaml", router, str(_scenario(tmp_path, voice=True)),
                        t0_unix=time.time())
    env = child_env()
    env["PATH"] = str(tmp_path / "empty-bin")  # no espeak-ng (the agent is started by absolute path)
    env["DPS_CACHE_DIR"] = str(tmp_path / "cache")  # no cached voice either
    (tmp_path / "empty-bin").mkdir()
    sess = bus_session(router)
    status = Collector(sess, "dps/test/status/array1")
    proc = subprocess.Popen([sys.executable, "-m", "agents.acoustic.main", "--config", str(cfg)], env=env,
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _, st = status.wait_for(lambda s: isinstance(s, AgentStatus) and s.state == "failed", timeout_s=90)
        assert st.reason == "espeak-ng missing: simulated voices cannot be rendered (apt-get install espeak-ng)"
        rc = proc.wait(30)
        assert rc != 0
        assert "espeak-ng missing" in proc.stderr.read()
    finally:
        stop(proc)
        sess.close()


# ------------------------------------------------------------------------------------------------
# caches
# ------------------------------------------------------------------------------------------------
_KILLED_WRITER = r"""
import os, signal, sys
from pathlib import Path
from common.files import atomic_write

def write(f):
    f.write(b"x" * 500_000)
    f.flush()
    os.kill(os.getpid(), signal.SIGKILL)  # killed in the middle of writing the cache file
    f.write(b"y" * 500_000)

atomic_write(Path(sys.argv[1]), write)
"""


def test_cache_file_is_never_half_written_even_when_the_writer_is_killed(tmp_path):
    from common.files import atomic_write

    target = tmp_path / "grid.npy"
    run = lambda: subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(target)], env=child_env(),  # noqa: E731
                                 cwd=ROOT, capture_output=True)
    assert run().returncode == -signal.SIGKILL
    assert not target.exists()  # nothing under the cache name
    H = np.arange(24, dtype=np.float16).reshape(1, 2, 3, 4)
    atomic_write(target, lambda f: np.save(f, H))
    assert run().returncode == -signal.SIGKILL
    np.testing.assert_array_equal(np.load(target), H)  # the complete old file, not half a new one
    # a failing writer leaves the old file and no temporary file
    with pytest.raises(RuntimeError):
        atomic_write(target, lambda f: (f.write(b"z"), (_ for _ in ()).throw(RuntimeError("disk full"))))
    np.testing.assert_array_equal(np.load(target), H)
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".grid.npy.")) == ["grid.npy"]


def test_unreadable_cache_files_are_recomputed(tmp_path, monkeypatch):
    from agents.sim import acoustics as ac

    monkeypatch.setenv("DPS_CACHE_DIR", str(tmp_path))
    # a truncated grid (e.g. left by an older version) is treated as absent
    H = np.ones((2, 2, 3, 50), np.float16)
    p = tmp_path / "g.npy"
    np.save(p, H)
    p.write_bytes(p.read_bytes()[:200])
    assert ac._load_grid(p) is None
    # a damaged voice file is synthesised again (espeak-ng is installed for the tests)
    x = ac.speech_signal("Hello there.", "en", 16000, 0.02)
    path = ac._speech_path("Hello there.", "en")
    path.write_bytes(path.read_bytes()[:30])
    y = ac.speech_signal("Hello there.", "en", 16000, 0.02)
    np.testing.assert_allclose(y, x, rtol=0, atol=1e-6)
    # the designed absorption is cached and read back identically
    a1 = ac.design_absorption_cached((8.0, 6.0, 2.8), 0.45, 16000)
    assert list((tmp_path / "rir").glob("absorption-*.json"))
    assert ac.design_absorption_cached((8.0, 6.0, 2.8), 0.45, 16000) == a1


def test_prepare_fills_the_cache_and_names_a_bad_scenario(tmp_path, scenario_rir_cache):
    """`dps acoustic prepare` computes what a simulated agent starts from (then nothing is left to compute)."""
    from agents.acoustic.array import mic_positions_site
    from agents.sim.acoustics import RoomAcoustics, acoustic_array_config, grid_height, room_box
    from agents.sim.scenario import load_scenario

    def prepare(scenario: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "common.cli", "acoustic", "prepare", "--scenario", scenario],
                              env=child_env(), cwd=ROOT, capture_output=True, text=True, timeout=600)

    r = prepare("no_such_scenario")
    assert r.returncode == 2 and "no_such_scenario" in r.stderr
    path = _scenario(tmp_path)
    r = prepare(str(path))
    assert r.returncode == 0 and "array1: ready in" in r.stderr, r.stderr
    sc = load_scenario(str(path))
    arr = acoustic_array_config(sc, "array1")
    origin, dims = room_box(sc)
    mics = np.c_[mic_positions_site(arr) - origin, np.full(arr.n_mics, arr.height_m)]
    room = RoomAcoustics(dims, sc.room.rt60_s, mics, arr.sample_rate_hz, grid_spacing_m=0.75, quiet=True)
    assert room.grid_points(grid_height(0.1)) == 0  # the footstep grid is on disk
