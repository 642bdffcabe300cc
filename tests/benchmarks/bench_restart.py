"""A fusion server killed (SIGKILL) and restarted (issue 22 item 2): with its snapshot vs without (the peer: the
behaviour before snapshots, a server that starts empty), on a real router with a real ``dps fusion run``.

A simulated camera sees two people standing 4 m apart (10 measurements/s). Per restart: the server is killed
with both tracks confirmed, the camera pauses, the server is started again; once it serves the camera resumes.
Columns: restart -> the first Track message with an id of before the kill (the restored tracks are published
before any new measurement), first new measurement -> both people confirmed (under their old ids with the
snapshot; under new ids without), ids kept. Floors (issue 22): the same ids confirmed again within 1 s of the
first new measurement, and without a snapshot every new id above every earlier one.

Second table: the snapshot's cost (``fusion_server.scenario``: 10 walkers, 40 % late; the default 3 sensors,
and 4 cameras at 25 Hz = 100 measurements/s as bench_fusion --bus), per snapshot: the owner thread's part
(copies of the state; fastest of 3), the writer thread's (encoding; each measurement encoded once and cached),
bytes, restore time (decode + re-run of the window), against the tracking CPU time of the same second of
measurements. "start->status": the process start (imports, bus) until its first status message::

    OMP_NUM_THREADS=1 .venv/bin/python tests/benchmarks/bench_restart.py [--restarts 3]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common import codec  # noqa: E402
from common.bus import BusConfig, open_session  # noqa: E402
from common.messages import AgentStatus, Detection, Measurement, Pose2D, Track  # noqa: E402
from tests.conftest import free_port, spawn, stop, wait_tcp  # noqa: E402


class Bus:
    def __init__(self, session):
        self.items: list[tuple[float, object]] = []
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(k, self._on) for k in ("dps/bench/tracks", "dps/bench/status/fusion")]
        self.pub = session.declare_publisher("dps/bench/meas/cam1")
        self.on = threading.Event()
        self.quit = threading.Event()
        self.first_t: float | None = None
        self.rng = np.random.default_rng(0)
        threading.Thread(target=self._send, daemon=True).start()

    def _on(self, sample):
        m = codec.decode(sample.payload.to_bytes(), limits=codec.FILE_LIMITS)
        with self.lock:
            self.items.append((time.time(), m))

    def _send(self):
        k = 0
        while not self.quit.is_set():
            if self.on.is_set():
                t = time.time()
                dets = [Detection("position", np.array(p) + self.rng.normal(0, 0.03, 2), np.eye(2) * 0.0025)
                        for p in ((2.0, 3.0), (6.0, 3.0))]
                self.pub.put(codec.encode(Measurement(agent="cam1", seq=k, t=t, sensor=Pose2D(0, 0, 0),
                                                      detections=dets)))
                if self.first_t is None:
                    self.first_t = t
                k += 1
            time.sleep(0.1)

    def first(self, t0, pred):
        with self.lock:
            return next(((t, m) for t, m in self.items if t >= t0 and pred(m)), None)

    def after(self, t0, pred):
        with self.lock:
            return [m for t, m in self.items if t >= t0 and pred(m)]


def wait(pred, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.01)
    return None


def conf(m) -> bool:
    return isinstance(m, Track) and m.status == "confirmed"


def restarts(n: int) -> list[dict]:
    port = free_port()
    router = spawn(["-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"], stdout=subprocess.DEVNULL)
    wait_tcp(port)
    bus_cfg = {"mode": "peer", "connect": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False}
    tmp = Path(tempfile.mkdtemp(prefix="dps-bench-restart-"))
    cfg = tmp / "fusion.yaml"
    cfg.write_text(yaml.safe_dump({"agent_id": "fusion", "site": "bench", "bus": bus_cfg, "status_period_s": 0.2,
                                   "snapshot_dir": str(tmp / "state"), "snapshot_period_s": 1.0}))
    session = open_session(BusConfig(**bus_cfg))
    bus = Bus(session)
    rows = []
    proc = None

    def start():
        t = time.time()
        p = spawn(["-m", "common.cli", "fusion", "run", "--config", str(cfg)], stderr=subprocess.DEVNULL)
        ok = wait(lambda: bus.first(t, lambda m: isinstance(m, AgentStatus) and m.state == "ready"))
        assert ok, "fusion server not ready"
        return p, t

    try:
        proc, _ = start()
        bus.on.set()
        t_on = time.time()
        wait(lambda: len({m.id for m in bus.after(t_on, conf)}) >= 2, 10.0)
        for i in range(2 * n):
            with_snapshot = i % 2 == 0
            t_on = time.time()
            wait(lambda: len({m.id for m in bus.after(t_on, conf)}) >= 2, 10.0)
            before = {m.id for m in bus.after(t_on, conf)}
            all_before = {m.id for m in bus.after(0.0, lambda m: isinstance(m, Track))}
            time.sleep(1.3)  # (a snapshot with these tracks)
            bus.on.clear()
            time.sleep(0.15)
            proc.kill()
            proc.wait(5)
            if not with_snapshot:
                (tmp / "state" / "bench.fusion.snapshot").unlink()
            time.sleep(0.2)
            proc, t_restart = start()
            first = bus.first(t_restart, lambda m: isinstance(m, Track) and m.id in before)
            bus.first_t = None
            bus.on.set()
            t_meas = wait(lambda: bus.first_t, 5.0)
            got = wait(lambda: len({m.id for m in bus.after(t_meas, conf)}) >= 2 and
                       [bus.first(t_meas, lambda m, i=i: conf(m) and m.id == i) for i in
                        sorted({m.id for m in bus.after(t_meas, conf)})[:2]], 10.0)
            new_ids = sorted({m.id for m in bus.after(t_meas, conf)})
            rows.append({
                "case": "with snapshot" if with_snapshot else "without (peer: starts empty)",
                "first_restored_s": None if first is None else first[0] - t_restart,
                "confirm_s": None if not got else max(t for t, _ in got) - t_meas,
                "kept": len(set(new_ids) & before), "n": len(before),
                "above": min(new_ids, default=0) > max(all_before, default=0),
                "start_s": wait(lambda: bus.first(t_restart, lambda m: isinstance(m, AgentStatus)), 1.0)[0] - t_restart,
            })
    finally:
        bus.quit.set()
        if proc is not None:
            stop(proc)
        session.close()
        stop(router)
    return rows


def snapshot_cost(heavy: bool = False) -> dict:
    from fusion_server import snapshot as snap
    from fusion_server.fuser import Fuser
    from fusion_server.scenario import SensorSpec, generate
    from fusion_server.tracker_config import TrackerConfig

    sensors = None
    if heavy:  # 4 cameras at 25 Hz around the site: 100 measurements/s of ~10 detections (as bench_fusion --bus)
        poses = ((0.0, 0.0, 0.0), (20.0, 0.0, 1.57), (20.0, 20.0, 3.14), (0.0, 20.0, -1.57))
        sensors = [SensorSpec(f"cam{i}", "position", 25.0, 0.3, pose, 0.95, 1.0) for i, pose in enumerate(poses)]
    sc = generate(n_targets=10, duration_s=12.0, seed=1, sensors=sensors)
    f = Fuser(TrackerConfig())
    order = np.argsort(sc.arrival_s, kind="stable")
    exp, enc, nbytes, items, restore, track_cpu = [], [], [], [], [], []
    cache: dict = {}
    t_next = sc.arrival_s[order[0]] + 4.0
    cpu0 = time.process_time()
    for j in order:
        m, arr = sc.measurements[j], sc.arrival_s[j]
        f.ingest(m, now=arr)
        if arr >= t_next:
            track_cpu.append(time.process_time() - cpu0)
            dt = []
            for _ in range(3):  # the owner thread's part, the fastest of 3 identical exports (no side effect)
                t0 = time.perf_counter()
                ex = f.export_state(5000, 1000)
                dt.append(time.perf_counter() - t0)
            t1 = time.perf_counter()
            data, s = snap.encode_export(ex, motion="cv", site="b", agent_id="f", t_written=arr, wire_cache=cache)
            exp.append(min(dt))
            enc.append(time.perf_counter() - t1)  # the writer thread's part (once: it fills the encoding cache)
            nbytes.append(len(data))
            items.append(s["window_items"])
            t0 = time.perf_counter()
            content, _ = snap.decode_snapshot(data, site="b", agent_id="f", motion="cv", now=arr, max_age_s=30)
            g = Fuser(TrackerConfig())
            g.restore_state(content, arr)
            restore.append(time.perf_counter() - t0)
            assert np.array_equal(g.window.state.X, f.window.state.X)
            t_next = arr + 1.0
            cpu0 = time.process_time()
    return {"exp_ms": 1e3 * float(np.median(exp)), "exp_max_ms": 1e3 * max(exp),
            "enc_ms": 1e3 * float(np.median(enc)), "enc_max_ms": 1e3 * max(enc), "bytes": int(np.median(nbytes)),
            "items": int(np.median(items)), "restore_ms": 1e3 * float(np.median(restore)),
            "track_ms": 1e3 * float(np.median(track_cpu)), "n": len(enc),
            "rate": len(sc.measurements) / 12.0}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--restarts", type=int, default=3, help="kill/restart pairs (one with, one without snapshot)")
    args = p.parse_args(argv)
    rows = restarts(args.restarts)
    fails = 0
    print("\nrestart of the fusion server after kill -9 (2 confirmed tracks; real router, real process)")
    print(f"{'case':32} {'start->status s':>15} {'start->1st old id s':>19} {'1st meas->both conf s':>21} "
          f"{'ids kept':>8} {'new ids above':>13}  floor")
    for r in rows:
        snapped = r["case"] == "with snapshot"
        ok = (r["confirm_s"] is not None and r["confirm_s"] <= 1.0 and r["kept"] == r["n"]) if snapped else r["above"]
        fails += not ok
        fr = "-" if r["first_restored_s"] is None else f"{r['first_restored_s']:.3f}"
        cs = "-" if r["confirm_s"] is None else f"{r['confirm_s']:.3f}"
        floor = "same ids, <= 1 s" if snapped else "ids above all earlier"
        above = "-" if snapped else ("yes" if r["above"] else "no")
        print(f"{r['case']:32} {r['start_s']:15.3f} {fr:>19} {cs:>21} {r['kept']:>5}/{r['n']} "
              f"{above:>13}  {floor}: {'ok' if ok else 'FAIL'}")
    with_s = [r["confirm_s"] for r in rows if r["case"] == "with snapshot" and r["confirm_s"] is not None]
    without = [r["confirm_s"] for r in rows if r["case"] != "with snapshot" and r["confirm_s"] is not None]
    if with_s and without:
        print(f"median 1st meas -> both confirmed: with {np.median(with_s):.3f} s, without {np.median(without):.3f} s "
              f"(ratio {np.median(with_s) / np.median(without):.2f})")
    print("\nsnapshot cost, 1 snapshot per s (10 walkers, ~1 clutter per scan, 40 % late; median over the snapshots);"
          " owner = the tracker's thread (export: copies), writer = the snapshot thread (encode)")
    print(f"{'load':34} {'owner ms (med/max)':>18} {'writer ms (med/max)':>19} {'bytes':>8} {'items':>5} "
          f"{'restore ms':>10} {'tracking ms/s':>13} {'owner/tracking':>14}  floor")
    for heavy in (False, True):
        c = snapshot_cost(heavy)
        ok = c["exp_ms"] < 5.0 and c["enc_ms"] / 1000.0 < 0.05
        fails += not ok
        load = f"{c['rate']:.0f} meas/s ({'4 cameras at 25 Hz' if heavy else '3 sensors, 3-10 Hz'})"
        print(f"{load:34} {c['exp_ms']:8.2f} / {c['exp_max_ms']:<7.2f} {c['enc_ms']:8.2f} / {c['enc_max_ms']:<8.2f} "
              f"{c['bytes']:8d} {c['items']:5d} {c['restore_ms']:10.1f} {c['track_ms']:13.1f} "
              f"{c['exp_ms'] / c['track_ms']:14.4f}  median owner < 5 ms, writer < 5 % of a second: "
              f"{'ok' if ok else 'FAIL'}")
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
