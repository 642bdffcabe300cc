"""The fusion server process on a real Zenoh router: tracks, events and status over the bus, and it keeps
serving through malformed or absurd measurements."""

import time

import msgpack
import numpy as np

from common import codec
from common.messages import AgentStatus, Detection, Event, Measurement, Pose2D, Track
from tests.conftest import spawn, stop
from tests.spine._bus import Collector, bus_session, write_config


def test_fusion_server_on_the_bus(router, tmp_path):
    cfg = write_config(tmp_path / "fusion.yaml", "fusion", router.bus(), status_period_s=0.3,
                       tracker={"window_s": 1.0})
    proc = spawn(["-m", "common.cli", "fusion", "run", "--config", str(cfg)])
    session = bus_session(router)
    try:
        tracks = Collector(session, "dps/test/tracks")
        events = Collector(session, "dps/test/events")
        status = Collector(session, "dps/test/status/fusion")
        status.wait_for(lambda m: isinstance(m, AgentStatus) and m.state == "ready", 30.0)  # subscribed, serving
        pub = session.declare_publisher("dps/test/meas/cam1")
        bad = session.declare_publisher("dps/test/meas/junk")
        rng = np.random.default_rng(0)
        t0 = time.time()
        for k in range(40):
            t = t0 + 0.05 * k
            z = np.array([2.0 + 0.065 * k, 3.0]) + rng.normal(0, 0.05, 2)
            m = Measurement(agent="cam1", seq=k, t=t, sensor=Pose2D(0, 0, 0),
                            detections=[Detection("position", z, np.eye(2) * 0.0025)])
            if k == 20:  # garbage in the middle of the stream
                bad.put(b"\x00garbage")
                bad.put(codec.encode(Measurement(agent="junk", seq=0, t=t + 60.0, sensor=Pose2D(0, 0, 0),
                                                 detections=[])))
                nan_det = Measurement(agent="junk", seq=1, t=t, sensor=Pose2D(0, 0, 0),
                                      detections=[Detection("position", np.array([1.0, 2.0]), np.eye(2))])
                d = codec.to_dict(nan_det)
                d["detections"][0]["z"] = [float("nan"), 2.0]
                bad.put(msgpack.packb(d, use_bin_type=True))
                too_late = Measurement(agent="junk", seq=2, t=t - 5.0, sensor=Pose2D(0, 0, 0),
                                       detections=[Detection("position", np.array([9.0, 9.0]), np.eye(2))])
                bad.put(codec.encode(too_late))
            pub.put(codec.encode(m))
            time.sleep(0.05)
        _, tr = tracks.wait_for(lambda m: isinstance(m, Track) and m.status == "confirmed" and m.t >= t0 + 1.9)
        assert abs(tr.x[0] - (2.0 + 0.065 * 39)) < 0.15 and abs(tr.x[1] - 3.0) < 0.1
        assert abs(tr.x[2] - 1.3) < 0.4  # it learnt the velocity
        events.wait_for(lambda m: isinstance(m, Event) and m.kind == "track_confirmed")
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.extra.get("accepted", 0) >= 40)
        assert st.extra["too_late"] == 1
        assert st.rejected.get("malformed", 0) >= 1
        assert st.rejected.get("future", 0) >= 1  # stamped 60 s ahead of the server's clock
        assert st.rejected.get("non_finite", 0) + st.rejected.get("malformed", 0) >= 2
        assert st.extra["latency_ms"]["n"] >= 40 and st.extra["latency_ms"]["p50"] < 100
        assert proc.poll() is None  # still serving
        confirmed_ids = {m.id for m in tracks.messages() if isinstance(m, Track) and m.status == "confirmed"}
        assert len(confirmed_ids) == 1
    finally:
        session.close()
        assert stop(proc) == 0


def _first(collector, pred):
    """The first message (in arrival order) matching ``pred``, with its arrival time."""
    with collector.lock:
        return next((t, m) for t, m in collector.items if pred(m))


def test_silent_sensors_coast_then_delete_the_track_on_the_server_clock(router, tmp_path):
    """Every sensor stops: the server still ages the track by its own clock (no measurement arrives to advance
    the tracker): published coasting after coast_after_s + grace, deleted (and track_lost) after
    delete_after_s + grace, then never again; meanwhile the status reports per-agent stats and the node turns
    degraded after silent_degraded_s, ready again when measurements resume."""
    COAST, DELETE, GRACE, RATE_HZ, SILENT = 0.6, 1.6, 0.3, 10.0, 2.0
    PERIOD = 1.0 / RATE_HZ
    # the owner publishes at its next tick after the threshold (<= one period); SLACK: scheduling of the owner
    # thread and loopback delivery on a loaded 2-core machine
    SLACK = 0.5
    cfg = write_config(tmp_path / "fusion.yaml", "fusion", router.bus(), status_period_s=0.2,
                       publish_rate_hz=RATE_HZ, clock_grace_s=GRACE, silent_degraded_s=SILENT,
                       tracker={"coast_after_s": COAST, "delete_after_s": DELETE, "window_s": 1.0})
    proc = spawn(["-m", "common.cli", "fusion", "run", "--config", str(cfg)])
    session = bus_session(router)
    try:
        tracks = Collector(session, "dps/test/tracks")
        events = Collector(session, "dps/test/events")
        status = Collector(session, "dps/test/status/fusion")
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.state == "ready", 20.0)
        assert st.extra["agents"] == {} and st.extra["last_measurement_age_s"] is None
        cam1 = session.declare_publisher("dps/test/meas/cam1")
        cam2 = session.declare_publisher("dps/test/meas/cam2")
        junk = session.declare_publisher("dps/test/meas/junk")
        rng = np.random.default_rng(1)
        for k in range(20):
            t = time.time()
            z = np.array([2.0, 3.0]) + rng.normal(0, 0.05, 2)
            cam1.put(codec.encode(Measurement(agent="cam1", seq=k, t=t, sensor=Pose2D(0, 0, 0),
                                              detections=[Detection("position", z, np.eye(2) * 0.0025)],
                                              attrs={"coverage": {"kind": "sector", "range_m": 10.0,
                                                                  "fov_rad": 2 * np.pi}})))
            if k % 4 == 0:  # a sensor 0.8 s behind (inside the 1 s window), seeing nothing, bad coverage
                cam2.put(codec.encode(Measurement(agent="cam2", seq=k, t=t - 0.8, sensor=Pose2D(0, 0, 0),
                                                  detections=[], attrs={"coverage": {"kind": "cone"}})))
            time.sleep(0.05)
        t_last = t
        junk.put(codec.encode(Measurement(agent="junk", seq=0, t=t_last - 5.0, sensor=Pose2D(0, 0, 0),
                                          detections=[])))  # 5 s behind: too late
        t_junk = time.time()
        _, tr = tracks.wait_for(lambda m: isinstance(m, Track) and m.status == "confirmed", 10.0)
        tid = tr.id
        assert 0.0 <= tr.attrs["age_s"] <= COAST + GRACE

        # per-agent health in the status
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and "junk" in m.extra.get("agents", {}))
        ag = st.extra["agents"]
        assert (ag["cam1"]["measurements"], ag["cam1"]["too_late"], ag["cam1"]["rejected"]) == (20, 0, 0)
        assert (ag["cam2"]["measurements"], ag["cam2"]["too_late"], ag["cam2"]["rejected"]) == (5, 0, 0)
        assert st.rejected.get("bad_coverage") == 5  # counted, the measurements kept
        assert (ag["junk"]["measurements"], ag["junk"]["too_late"]) == (1, 1)
        # lag = server arrival clock - capture t: at least the injected lag, plus delivery (< SLACK)
        assert 0.0 <= ag["cam1"]["lag_ms_p50"] <= ag["cam1"]["lag_ms_p95"] < SLACK * 1e3
        assert 800.0 <= ag["cam2"]["lag_ms_p50"] < 800.0 + SLACK * 1e3
        assert 5000.0 <= ag["junk"]["lag_ms_p50"] < 5000.0 + SLACK * 1e3
        assert 0.0 <= ag["junk"]["last_arrival_age_s"] <= st.t - t_junk + 0.05
        assert 0.0 <= st.extra["last_measurement_age_s"] <= st.t - t_junk + 0.05
        assert st.state == "ready"

        # silence: coasting, then deleted, by the server clock
        is_co = lambda m: isinstance(m, Track) and m.id == tid and m.status == "coasting"  # noqa: E731
        tracks.wait_for(is_co, COAST + GRACE + 10.0)
        t_co, co = _first(tracks, is_co)
        assert COAST + GRACE < co.attrs["age_s"] <= COAST + GRACE + PERIOD + SLACK
        assert COAST + GRACE - 0.01 < t_co - t_last <= COAST + GRACE + PERIOD + 2 * SLACK
        is_del = lambda m: isinstance(m, Track) and m.id == tid and m.status == "deleted"  # noqa: E731
        tracks.wait_for(is_del, DELETE + GRACE + 10.0)
        t_del, gone = _first(tracks, is_del)
        assert DELETE + GRACE < gone.attrs["age_s"] <= DELETE + GRACE + PERIOD + SLACK
        assert DELETE + GRACE < gone.t - t_last <= DELETE + GRACE + PERIOD + SLACK  # deletion time: server clock
        assert DELETE + GRACE - 0.01 < t_del - t_last <= DELETE + GRACE + PERIOD + 2 * SLACK
        print(f"coasting received {t_co - t_last:.3f} s after the last measurement (age_s {co.attrs['age_s']:.3f}, "
              f"threshold {COAST + GRACE:.2f}); deleted {t_del - t_last:.3f} s (age_s {gone.attrs['age_s']:.3f}, "
              f"threshold {DELETE + GRACE:.2f})")
        _, ev = events.wait_for(lambda m: isinstance(m, Event) and m.kind == "track_lost" and m.track_id == tid)
        assert abs(ev.t - gone.t) < 1e-6
        # statuses in between: tentative / confirmed until the coast time, coasting until the deletion
        mine = [m for m in tracks.messages() if isinstance(m, Track) and m.id == tid]
        k_co = next(k for k, m in enumerate(mine) if m is co)
        k_del = next(k for k, m in enumerate(mine) if m is gone)
        assert all(m.status in ("tentative", "confirmed") and m.attrs["age_s"] <= COAST + GRACE for m in mine[:k_co])
        assert all(m.status == "coasting" for m in mine[k_co:k_del]) and k_del - k_co >= 2

        # degraded after SILENT s without measurements; the track is never published again
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.state == "degraded", SILENT + 10.0)
        assert st.reason == f"no measurements for {SILENT:g} s"
        assert st.t - t_junk > SILENT - 0.01 and st.extra["last_measurement_age_s"] > SILENT
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.t > gone.t + 5 * PERIOD)
        assert st.extra["live_tracks"] == 0
        assert [m.status for m in tracks.messages() if isinstance(m, Track) and m.id == tid][-1] == "deleted"
        assert sum(1 for m in tracks.messages() if isinstance(m, Track) and m.id == tid and m.status == "deleted") == 1

        # measurements resume: ready again
        t_resume = time.time()
        cam1.put(codec.encode(Measurement(agent="cam1", seq=100, t=t_resume, sensor=Pose2D(0, 0, 0),
                                          detections=[])))
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.t > t_resume and m.state == "ready")
        assert st.reason == "" and st.extra["agents"]["cam1"]["measurements"] == 21
        assert proc.poll() is None
    finally:
        session.close()
        assert stop(proc) == 0
