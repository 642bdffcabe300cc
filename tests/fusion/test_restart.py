"""A fusion server that restarts with its tracks (issue 22 item 2): snapshots of the tracker state and the
out-of-order window on disk (fusion_server/snapshot.py), restored exactly; track ids never reused.

In-process: the restored Fuser is the same computation as the one that never stopped (bit-identical states,
the same ids, late measurements re-run alike), the bounds, the refused files, the id high-water mark.
On the bus: a real router and a real `dps fusion run` process killed with SIGKILL and restarted.
"""

from __future__ import annotations

import json
import logging
import threading
import time

import msgpack
import numpy as np
import pytest

from common import codec
from common.messages import AgentStatus, Detection, Measurement, Pose2D, Track
from fusion_server import snapshot as snap
from fusion_server.fuser import Fuser
from fusion_server.tracker_config import TrackerConfig
from tests.conftest import spawn, stop
from tests.spine._bus import Collector, bus_session, write_config

T0 = 1_000_000.0


def _meas(k: int, t: float, rng, agent: str = "cam1", n: int = 2) -> Measurement:
    """Two walkers (2 m apart from each other at least) seen by one camera, 5 cm noise."""
    truth = [(2.0 + 0.05 * k, 3.0), (6.0, 3.0 - 0.03 * k), (4.0, 8.0)][:n]
    dets = [Detection("position", np.array(p) + rng.normal(0, 0.05, 2), np.eye(2) * 0.0025) for p in truth]
    return Measurement(agent=agent, seq=k, t=t, sensor=Pose2D(0, 0, 0), detections=dets)


def _snapshots(tmp_path, **kw) -> snap.Snapshots:
    return snap.Snapshots(tmp_path / "state", site="s", agent_id="f", **kw)


@pytest.mark.parametrize("motion", ["cv", "imm"])
def test_a_restored_fuser_is_the_same_computation_as_one_that_never_stopped(tmp_path, motion):
    cfg = TrackerConfig(motion=motion)
    rng = np.random.default_rng(0)
    ms = [_meas(k, T0 + 0.1 * k, rng) for k in range(60)]
    a = Fuser(cfg)
    for m in ms[:40]:
        a.ingest(m, now=m.t)
    late = _meas(100, T0 + 3.55, rng, "cam2", n=1)
    assert a.ingest(late, now=T0 + 3.9).kinds == ["late"]  # the window holds a re-run
    store = _snapshots(tmp_path)
    store.offer(a, T0 + 4.0, wait=True)  # atomic write
    assert store.status["writes"] == 1 and not list(store.dir.glob(".*tmp*"))
    (store.dir / ".s.f.snapshot.tmp-99999").write_bytes(b"half")  # a server killed while writing
    b = _snapshots(tmp_path).load(Fuser(cfg), T0 + 5.0)
    assert not list(store.dir.glob(".*tmp*"))  # removed; the complete file was used
    sa, sb = a.window.state, b.window.state
    assert [m.id for m in sb.meta] == [m.id for m in sa.meta] and len(sa.meta) >= 2
    assert np.array_equal(sa.X, sb.X) and np.array_equal(sa.P, sb.P)  # bit-identical
    if motion == "imm":
        assert np.array_equal(sa.mu, sb.mu) and np.array_equal(sa.Xm, sb.Xm)
    assert len(b.window) == len(a.window) > 20
    # both continue alike: in order, then a measurement late behind the restore point (a re-run)
    for m in ms[40:]:
        ra, rb = a.ingest(m, now=m.t), b.ingest(m, now=m.t)
        assert (ra.kinds, ra.changed) == (rb.kinds, rb.changed)
        assert [e.kind for e in ra.events] == [e.kind for e in rb.events]
    late2 = _meas(200, T0 + 5.25, rng, "cam3", n=1)
    ra, rb = a.ingest(late2, now=T0 + 5.9), b.ingest(late2, now=T0 + 5.9)
    assert ra.kinds == rb.kinds == ["late"] and ra.changed == rb.changed
    assert np.array_equal(a.window.state.X, b.window.state.X)
    assert [(t.id, t.status) for t in a.track_messages()] == [(t.id, t.status) for t in b.track_messages()]
    confirmed = [t.id for t in b.track_messages() if t.status == "confirmed"]
    assert len(confirmed) == 2


def test_the_downtime_is_not_aging_on_the_server_clock(tmp_path):
    """Restored 3.4 s after the last update (delete_after_s 3 + grace 0.5): not deleted at once, but
    delete_after_s + grace after the restart when still no measurement came."""
    cfg = TrackerConfig()
    rng = np.random.default_rng(6)
    a = Fuser(cfg, clock_grace_s=0.5)
    for k in range(10):
        a.ingest(_meas(k, T0 + 0.1 * k, rng), now=T0 + 0.1 * k)
    t_last = T0 + 0.9
    store = _snapshots(tmp_path)
    store.offer(a, t_last + 0.1, wait=True)
    t_restart = t_last + 3.4
    b = _snapshots(tmp_path).load(Fuser(cfg, clock_grace_s=0.5), t_restart)
    ids = [t.id for t in b.track_messages(now=t_restart) if t.status == "coasting"]
    assert len(ids) == 2
    assert b.age(t_restart + 0.2).deleted == [] and b.age(t_restart + 3.4).deleted == []
    gone = b.age(t_restart + 3.6).deleted
    assert sorted(t.id for t in gone) == sorted(ids)
    assert len(a.age(t_restart + 0.2).deleted) == 2  # (the server that never stopped deletes them at once)


def test_the_writer_thread_and_a_clean_stop(tmp_path):
    rng = np.random.default_rng(7)
    a = Fuser(TrackerConfig())
    store = _snapshots(tmp_path, period_s=1.0)
    for k in range(30):
        a.ingest(_meas(k, T0 + 0.1 * k, rng), now=T0 + 0.1 * k)
        if k == 10:
            store.offer(a, T0 + 1.0)  # the writer thread encodes and writes it
    store.close(a, T0 + 3.0)  # then the last state, here
    assert store.status["writes"] == 2 and store.status["errors"] == 0
    b = _snapshots(tmp_path).load(Fuser(TrackerConfig()), T0 + 3.5)
    assert b.window.state.t == a.window.state.t == T0 + 2.9
    assert np.array_equal(a.window.state.X, b.window.state.X)


def test_bounds_beyond_the_caps(tmp_path):
    cfg = TrackerConfig()
    rng = np.random.default_rng(1)
    a = Fuser(cfg)
    for k in range(30):
        a.ingest(_meas(k, T0 + 0.1 * k, rng, n=3), now=T0 + 0.1 * k)
    n_live = len(a.window.state.meta)
    assert n_live == 3 and len(a.window) > 10
    # window cap: the earliest checkpoint with at most 5 measurements after it
    data, s = snap.encode_snapshot(a, site="s", agent_id="f", t_written=T0 + 3, max_window_items=5, max_tracks=10)
    assert 0 < s["window_items"] <= 5 and s["dropped_tracks"] == 0
    content, _ = snap.decode_snapshot(data, site="s", agent_id="f", motion="cv", now=T0 + 3, max_age_s=30)
    b = Fuser(cfg)
    b.restore_state(content, T0 + 3)
    assert np.array_equal(a.window.state.X, b.window.state.X)
    # a measurement older than the restored base cannot be re-run: too late (never a wrong state)
    old = _meas(300, content["base_key"][0] - 0.01, rng, "cam2", n=1)
    assert b.ingest(old, now=T0 + 3).kinds == ["too_late"]
    # track cap: the current state alone, the established tracks first
    data, s = snap.encode_snapshot(a, site="s", agent_id="f", t_written=T0 + 3, max_window_items=5, max_tracks=2)
    assert s["window_items"] == 0 and s["dropped_tracks"] == n_live - 2
    content, _ = snap.decode_snapshot(data, site="s", agent_id="f", motion="cv", now=T0 + 3, max_age_s=30)
    c = Fuser(cfg)
    c.restore_state(content, T0 + 3)
    assert len(c.window.state.meta) == 2 and all(m.status != "tentative" for m in c.window.state.meta)
    # byte cap: not written, counted
    store = _snapshots(tmp_path, max_bytes=1000)
    store.offer(a, T0 + 3, wait=True)
    assert store.counters == {"snapshot_too_big": 1} and not store.path.exists()


def _good_snapshot(tmp_path) -> tuple[snap.Snapshots, Fuser, list[int]]:
    rng = np.random.default_rng(2)
    a = Fuser(TrackerConfig())
    for k in range(20):
        a.ingest(_meas(k, T0 + 0.1 * k, rng), now=T0 + 0.1 * k)
    store = _snapshots(tmp_path, id_block=5)
    a = store.load(a, T0)  # (no snapshot yet: fresh, ids reserved through the id file)
    for k in range(20):
        a.ingest(_meas(k, T0 + 0.1 * k, rng), now=T0 + 0.1 * k)
    store.offer(a, T0 + 2.0, wait=True)
    return store, a, sorted(m.id for m in a.window.state.meta)


@pytest.mark.parametrize("damage", ["garbage", "json", "version", "site", "checksum", "too_old", "content"])
def test_a_foreign_or_damaged_snapshot_is_refused_with_a_clear_line_and_the_server_starts_empty(
        tmp_path, caplog, damage):
    store, a, ids = _good_snapshot(tmp_path)
    raw = store.path.read_bytes()
    outer = msgpack.unpackb(raw, raw=False)
    now = T0 + 3.0
    if damage == "garbage":
        store.path.write_bytes(b"\x00\xffnot a snapshot" * 10)
    elif damage == "json":
        store.path.write_text(json.dumps({"tracks": [1, 2]}))
    elif damage in ("version", "site"):
        outer.update({"version": 99} if damage == "version" else {"site": "elsewhere"})
        store.path.write_bytes(msgpack.packb(outer, use_bin_type=True))
    elif damage == "checksum":
        body = bytearray(outer["body"])
        body[len(body) // 2] ^= 0x40
        outer["body"] = bytes(body)
        store.path.write_bytes(msgpack.packb(outer, use_bin_type=True))
    elif damage == "too_old":
        now = T0 + 2.0 + 31.0
    else:  # a well-formed file whose tracker state is inconsistent (3 rows of X for 2 tracks)
        content = snap._unpack(outer["body"])
        content["base_state"]["X"] = np.zeros((len(content["base_state"]["meta"]) + 1, 4))
        outer["body"] = snap._pack(content)
        outer["crc32"] = __import__("zlib").crc32(outer["body"])
        store.path.write_bytes(msgpack.packb(outer, use_bin_type=True))
    caplog.set_level(logging.INFO, "dps.fusion.snapshot")
    store2 = _snapshots(tmp_path, id_block=5)
    f = store2.load(Fuser(TrackerConfig()), now)
    reason = {"garbage": "foreign", "json": "foreign", "version": "version", "site": "foreign",
              "checksum": "corrupt", "too_old": "too_old", "content": "corrupt"}[damage]
    lines = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert len(lines) == 1 and str(store.path) in lines[0] and "starting empty" in lines[0], lines
    print(lines[0])
    assert store2.status["refused"] == reason and store2.counters == {f"snapshot_refused:{reason}": 1}
    assert f.window.state.meta == [] and len(f.window) == 0  # empty, and it works:
    rng = np.random.default_rng(3)
    for k in range(10):
        f.ingest(_meas(k, now + 0.1 * k, rng), now=now + 0.1 * k)
    new = [t.id for t in f.track_messages()]
    assert len(new) == 2 and min(new) > max(ids)  # never an earlier id


def test_ids_are_never_reused_without_a_snapshot(tmp_path):
    """Ids reserved in blocks of 5: the block end is on disk before an id of it is given."""
    rng = np.random.default_rng(4)
    seen: list[int] = []
    now = T0
    for run in range(4):
        store = _snapshots(tmp_path, id_block=5)
        store.path.unlink(missing_ok=True)  # no snapshot: only the id file
        f = store.load(Fuser(TrackerConfig(confirm_m=1, confirm_n=1)), now)
        for k in range(3):
            f.ingest(_meas(k, now + 0.1 * k, rng, n=3 if run % 2 else 2), now=now + 0.1 * k)
            now += 0.1
        ids = sorted({t.id for t in f.track_messages()})
        assert ids and min(ids) > max(seen, default=0), (run, ids, seen)
        assert json.loads(store.ids_path.read_text())["next_id"] > max(ids)
        seen += ids
        now += 100.0
    assert len(seen) == len(set(seen)) == 10


# ------------------------------------------------------------------------------ the process on the bus
class Sender:
    """A simulated camera: two people standing 4 m apart, one measurement every 0.1 s while ``on``."""

    def __init__(self, session):
        self.pub = session.declare_publisher("dps/test/meas/cam1")
        self.on = threading.Event()
        self.quit = threading.Event()
        self.k = 0
        self.first_after_resume: float | None = None
        self.rng = np.random.default_rng(5)
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        while not self.quit.is_set():
            if self.on.is_set():
                t = time.time()
                dets = [Detection("position", np.array(p) + self.rng.normal(0, 0.03, 2), np.eye(2) * 0.0025)
                        for p in ((2.0, 3.0), (6.0, 3.0))]
                self.pub.put(codec.encode(Measurement(agent="cam1", seq=self.k, t=t, sensor=Pose2D(0, 0, 0),
                                                      detections=dets)))
                if self.first_after_resume is None:
                    self.first_after_resume = t
                self.k += 1
            time.sleep(0.1)

    def resume(self):
        self.first_after_resume = None
        self.on.set()

    def pause(self):
        self.on.clear()
        time.sleep(0.15)  # (the one in flight)


def _first_after(collector, t0, pred):
    """(arrival time, message) of the first message received at or after ``t0`` matching ``pred``, or None."""
    with collector.lock:
        return next(((t, m) for t, m in collector.items if t >= t0 and pred(m)), None)


def _wait(pred, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"{what} not within {timeout_s} s")


def test_kill_9_and_restart_keeps_the_confirmed_track_ids(router, tmp_path):
    state = tmp_path / "state"
    cfg = write_config(tmp_path / "fusion.yaml", "fusion", router.bus(), status_period_s=0.2,
                       snapshot_dir=str(state), snapshot_period_s=0.5, snapshot_max_age_s=30.0)
    session = bus_session(router)
    tracks = Collector(session, "dps/test/tracks")
    status = Collector(session, "dps/test/status/fusion")
    sender = Sender(session)
    procs = []

    def start(tag: str):
        t = time.time()
        p = spawn(["-m", "common.cli", "fusion", "run", "--config", str(cfg)],
                  stderr=open(tmp_path / f"fusion-{tag}.log", "w"))
        procs.append(p)
        return p, t

    def ready_after(t0: float):
        return _wait(lambda: _first_after(status, t0, lambda m: isinstance(m, AgentStatus) and m.state == "ready"),
                     30.0, "fusion server ready")

    try:
        proc, t_start = start("first")
        ready_after(t_start)
        sender.resume()
        is_conf = lambda m: isinstance(m, Track) and m.status == "confirmed"  # noqa: E731
        _wait(lambda: len({m.id for m in tracks.messages() if is_conf(m)}) >= 2, 10.0, "two confirmed tracks")
        first_ids = sorted({m.id for m in tracks.messages() if is_conf(m)})
        assert len(first_ids) == 2
        time.sleep(1.2)  # (two snapshot periods with the confirmed tracks)
        sender.pause()
        proc.kill()  # SIGKILL: no last snapshot
        proc.wait(5)
        time.sleep(0.3)

        # 1. restart: the same ids, restored before any new measurement, confirmed again on the first ones
        proc, t_restart = start("restored")
        t_pub, m = _wait(lambda: _first_after(tracks, t_restart, lambda m: isinstance(m, Track) and m.id in first_ids),
                         30.0, "a restored track")
        ready_after(t_restart)
        sender.resume()
        _wait(lambda: sender.first_after_resume, 5.0, "a new measurement")
        t_meas = sender.first_after_resume
        times = {}
        for tid in first_ids:
            t_c, _ = _wait(lambda: _first_after(tracks, t_meas, lambda m: is_conf(m) and m.id == tid), 5.0,
                           f"track {tid} confirmed again")
            times[tid] = t_c - t_meas
        print(f"restart -> first Track with a restored id: {t_pub - t_restart:.3f} s (status {m.status}); "
              f"first new measurement -> confirmed again: " + ", ".join(f"id {i} {v:.3f} s" for i, v in times.items()))
        assert all(0.0 <= v <= 1.0 for v in times.values()), times
        new_conf = {m.id for t, m in list(tracks.items) if t >= t_meas and is_conf(m)}
        assert new_conf == set(first_ids)  # no new id for the same people
        _, st = _wait(lambda: _first_after(status, t_meas + 0.3, lambda m: isinstance(m, AgentStatus)), 5.0, "status")
        assert st.extra["snapshot"]["restored"]["tracks"] == 2 and st.extra["snapshot"]["refused"] is None

        # 2. restart without a snapshot: new ids, above every earlier one
        time.sleep(0.6)
        sender.pause()
        proc.kill()
        proc.wait(5)
        (state / "test.fusion.snapshot").unlink()
        time.sleep(0.3)
        proc, t_restart = start("deleted")
        ready_after(t_restart)
        sender.resume()
        _wait(lambda: len({m.id for t, m in list(tracks.items) if t >= t_restart and is_conf(m)}) >= 2, 10.0,
              "two new confirmed tracks")
        fresh = {m.id for t, m in list(tracks.items) if t >= t_restart and isinstance(m, Track)}
        assert min(fresh) > max(first_ids), (fresh, first_ids)
        earlier = set(first_ids) | fresh

        # 3. a corrupted snapshot: refused with a clear line, the server starts empty and keeps serving
        time.sleep(0.6)
        sender.pause()
        proc.kill()
        proc.wait(5)
        path = state / "test.fusion.snapshot"
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
        time.sleep(0.3)
        proc, t_restart = start("corrupt")
        ready_after(t_restart)
        sender.resume()
        _wait(lambda: len({m.id for t, m in list(tracks.items) if t >= t_restart and is_conf(m)}) >= 2, 10.0,
              "two confirmed tracks after a corrupt snapshot")
        again = {m.id for t, m in list(tracks.items) if t >= t_restart and isinstance(m, Track)}
        assert min(again) > max(earlier)
        log_text = (tmp_path / "fusion-corrupt.log").read_text()
        refused = [ln for ln in log_text.splitlines() if "snapshot" in ln and "refused" in ln]
        assert len(refused) == 1 and "starting empty" in refused[0], log_text[-2000:]
        print(refused[0])
        assert proc.poll() is None
        sender.pause()
    finally:
        sender.quit.set()
        for p in procs:
            if p.poll() is None:
                stop(p)
        session.close()
