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
        status.wait_for(lambda m: isinstance(m, AgentStatus), 20.0)  # server is up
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
        assert st.rejected.get("time_out_of_range", 0) >= 1
        assert st.rejected.get("non_finite", 0) + st.rejected.get("malformed", 0) >= 2
        assert st.extra["latency_ms"]["n"] >= 40 and st.extra["latency_ms"]["p50"] < 100
        assert proc.poll() is None  # still serving
        confirmed_ids = {m.id for m in tracks.messages() if isinstance(m, Track) and m.status == "confirmed"}
        assert len(confirmed_ids) == 1
    finally:
        session.close()
        assert stop(proc) == 0
