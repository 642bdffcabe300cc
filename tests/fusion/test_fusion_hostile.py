"""Hostile peers against the fusion server process on a real router (issue 20): what one message or one
misconfigured sender may not do. Honest cam1 walks a person through the site at 10 Hz throughout."""

from __future__ import annotations

import random
import threading
import time

import msgpack
import numpy as np

from common import codec
from common.messages import AgentStatus, Detection, Measurement, Pose2D, Track
from tests.conftest import spawn, stop
from tests.spine._bus import Collector, bus_session, write_config


class Honest(threading.Thread):
    """cam1: one person walking at 1 m/s, 10 measurements/s, stamped with the true capture time."""

    def __init__(self, session, site: str):
        super().__init__(daemon=True)
        self.pub = session.declare_publisher(f"dps/{site}/meas/cam1")
        self.stop_flag = threading.Event()
        self.sent = 0
        self.rng = np.random.default_rng(0)

    def run(self) -> None:
        t0 = time.time()
        while not self.stop_flag.wait(0.1):
            t = time.time()
            z = np.array([1.0 + 0.1 * ((t - t0) % 60.0), 3.0]) + self.rng.normal(0, 0.02, 2)
            self.pub.put(codec.encode(Measurement(agent="cam1", seq=self.sent, t=t, sensor=Pose2D(0, 0, 0),
                                                  detections=[Detection("position", z, np.eye(2) * 0.02**2)])))
            self.sent += 1


def _server(router, tmp_path, **extra):
    cfg = write_config(tmp_path / "fusion.yaml", "fusion", router.bus(), status_period_s=0.3, **extra)
    return spawn(["-m", "common.cli", "fusion", "run", "--config", str(cfg)])


def _deep(n: int):
    x: object = 1.0
    for _ in range(n):
        x = [x]
    return x


def test_overflow_deep_nesting_spoofing_and_a_clock_ahead_neither_kill_nor_blind_the_server(router, tmp_path):
    proc = _server(router, tmp_path)
    session = bus_session(router)
    honest = Honest(session, "test")
    try:
        tracks = Collector(session, "dps/test/tracks")
        status = Collector(session, "dps/test/status/fusion")
        status.wait_for(lambda m: isinstance(m, AgentStatus) and m.state == "ready", 20.0)
        honest.start()
        _, tr = tracks.wait_for(lambda m: isinstance(m, Track) and m.status == "confirmed" and m.entity is None, 15.0)
        tid = tr.id
        evil = session.declare_publisher("dps/test/meas/evil")
        ahead = session.declare_publisher("dps/test/meas/cam9")
        spoof = session.declare_publisher("dps/test/meas/mallory")
        base = codec.to_dict(Measurement(agent="evil", seq=0, t=time.time(), sensor=Pose2D(0, 0, 0),
                                         detections=[Detection("position", np.array([2.0, 3.0]), np.eye(2) * 0.01)]))
        # 1. numbers that overflow: colours 1e308 on a detection on the honest track, a sensor pose at 1e308
        over = dict(base, t=time.time())
        over["detections"] = [dict(base["detections"][0], attrs={"colours": [[1e308, 1e308, 1e308]] * 3})]
        evil.put(msgpack.packb(over, use_bin_type=True))
        evil.put(msgpack.packb(dict(base, t=time.time(), seq=1, sensor={"x_m": 1e308, "y_m": -1e308}), use_bin_type=True))
        # 2. deep nesting: in attrs (400 levels, as deep as msgpack packs) and raw (100,000 nested arrays)
        evil.put(msgpack.packb(dict(base, t=time.time(), seq=2, attrs={"x": _deep(400)}), use_bin_type=True))
        evil.put(b"\x91" * 100_000 + b"\x00")
        # 3. someone speaking for cam1 (a phantom far from the person)
        spoof.put(codec.encode(Measurement(agent="cam1", seq=10**6, t=time.time(), sensor=Pose2D(0, 0, 0),
                                           detections=[Detection("position", np.array([9.0, 9.0]), np.eye(2) * 0.01)])))
        # 4. a sender whose clock is 2 s ahead, every 0.5 s for 5 s, while cam1 goes on
        n_before = honest.sent
        for k in range(10):
            ahead.put(codec.encode(Measurement(agent="cam9", seq=k, t=time.time() + 2.0, sensor=Pose2D(0, 0, 0),
                                               detections=[Detection("position", np.array([5.0, 1.0]), np.eye(2) * 0.01)])))
            time.sleep(0.5)
        n_honest = honest.sent - n_before
        time.sleep(0.5)
        assert proc.poll() is None  # still serving
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.extra.get("agents", {}).get("cam9", {})
                                .get("future", 0) >= 10, 10.0)
        ag = st.extra["agents"]
        assert ag["cam1"]["too_late"] == 0 and ag["cam1"]["rejected"] == 0  # every honest one accepted
        assert ag["cam1"]["measurements"] >= n_honest
        assert ag["cam9"]["future"] == 10 and ag["cam9"]["lag_ms_p50"] < -1500  # named: 2 s ahead
        assert st.extra["admission"]["mallory"] == {"agent_mismatch": 1}
        assert st.rejected.get("bad_shape", 0) >= 1  # the deep payload
        assert st.rejected.get("bad_value", 0) >= 1  # the pose at 1e308
        assert st.counters.get("handler_error", 0) == 0
        # the honest track goes on under the same id, and no phantom at (9, 9) or (5, 1)
        t_end = time.time()
        _, last = tracks.wait_for(lambda m: isinstance(m, Track) and m.id == tid and m.t > t_end, 5.0)
        assert last.status == "confirmed"
        ids = {m.id for m in tracks.messages() if isinstance(m, Track) and m.entity is None and m.status == "confirmed"}
        assert ids == {tid}
    finally:
        honest.stop_flag.set()
        session.close()
        stop(proc)


def test_fuzz_20000_messages_never_end_the_server_and_honest_data_is_all_accepted(router, tmp_path):
    """Seeded fuzz (random bytes, bit flips, truncation, deep nesting, huge and non-finite numbers, absurd times,
    huge arrays, odd msgpack) on the measurement keys, with honest cam1 interleaved: 0 exits, every fuzz message
    counted under a reason, every honest one accepted."""
    proc = _server(router, tmp_path, admission={"rate_hz": 1e6, "burst": 10**6})  # every fuzz message to the tracker
    session = bus_session(router)
    honest = Honest(session, "test")
    rng = random.Random(20)
    try:
        status = Collector(session, "dps/test/status/fusion")
        status.wait_for(lambda m: isinstance(m, AgentStatus) and m.state == "ready", 20.0)
        honest.start()
        import zenoh

        pub = session.declare_publisher("dps/test/meas/fuzz", congestion_control=zenoh.CongestionControl.BLOCK)
        valid = codec.encode(Measurement(agent="fuzz", seq=0, t=time.time(), sensor=Pose2D(0, 0, 0),
                                         detections=[Detection("position", np.array([2.0, 3.0]), np.eye(2) * 0.01)]))
        huge = [1e308, -1e308, 1e200, 2**63 - 1, -2**63, 5e-324]
        n = 20_000
        for i in range(n):
            k = i % 8
            if k == 0:
                data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 200)))
            elif k == 1:
                b = bytearray(valid)
                for _ in range(rng.randint(1, 6)):
                    j = rng.randrange(len(b))
                    b[j] ^= 1 << rng.randrange(8)
                data = bytes(b)
            elif k == 2:
                data = valid[: rng.randint(0, len(valid) - 1)] if i % 16 else b"\x91" * 50_000 + b"\x00"
            else:
                d = codec.to_dict(Measurement(agent="fuzz", seq=i, t=time.time(), sensor=Pose2D(0, 0, 0),
                                              detections=[Detection("position", np.array([2.0, 3.0]),
                                                                    np.eye(2) * 0.01)]))
                det = d["detections"][0]
                if k == 3:
                    det["z"] = [rng.choice(huge), rng.choice(huge)]
                elif k == 4:
                    d["attrs"] = {"x": _deep(rng.choice([40, 200, 500]))}
                elif k == 5:
                    d["t"] = rng.choice([1e308, -1e308, 0.0, time.time() + 1e6, time.time() + 3.0])
                elif k == 6:
                    d["detections"] = [det] * rng.choice([257, 1000])
                else:
                    d["sensor"] = {"x_m": rng.choice(huge), "y_m": 0.0, "heading_rad": rng.choice(huge)}
                try:
                    data = msgpack.packb(d, use_bin_type=True)
                except (OverflowError, ValueError):  # (ints beyond 64 bits cannot even be packed)
                    data = b"\xc1"
            pub.put(data)
            if i % 500 == 0:
                time.sleep(0.05)  # a busy sender, not an infinite one: the inbox drains
        time.sleep(1.0)
        honest.stop_flag.set()  # (then the counts settle: the status' outcomes snapshot lags its counters by < 0.3 s)
        honest.join(2.0)
        n_honest = honest.sent
        def counted(m) -> int:  # every message: refused by the decoder, or an outcome at the fusion server
            return m.counters.get("decode_rejected", 0) + sum(m.extra.get("outcomes", {}).values())

        def settled(m) -> bool:  # everything that arrived has an outcome
            return m.extra.get("queue_depth", 1) == 0 and counted(m) == m.counters.get("received", -1)

        deadline = time.monotonic() + 60.0
        st = None
        while time.monotonic() < deadline:  # two equal settled statuses in a row: nothing more is arriving
            try:
                _, a = status.wait_for(lambda m: isinstance(m, AgentStatus) and settled(m), 30.0)
            except TimeoutError:
                last = [m for m in status.messages() if isinstance(m, AgentStatus)][-1]
                raise AssertionError(f"not settled: counted {counted(last)}, counters {last.counters}, "
                                     f"queue {last.extra.get('queue_depth')}, outcomes {last.extra.get('outcomes')}")
            time.sleep(0.7)
            b = [m for m in status.messages() if isinstance(m, AgentStatus)][-1]
            if settled(b) and b.counters["received"] == a.counters["received"]:
                st = b
                break
        try:
            assert st is not None
        except (TimeoutError, AssertionError):
            last = [m for m in status.messages() if isinstance(m, AgentStatus)][-1]
            raise AssertionError(f"counted {counted(last)} of {n + n_honest}: counters {last.counters} queue {last.extra.get('queue_depth')} decoder "
                                 f"{last.counters.get('decode_rejected')}, {last.extra.get('outcomes')}") from None
        assert proc.poll() is None
        ag = st.extra["agents"]["cam1"]
        assert ag["too_late"] == 0 and ag["rejected"] == 0 and ag["measurements"] >= n_honest - 2
        assert st.counters.get("handler_error", 0) == 0
        # each message that arrived has exactly one outcome; the bus delivered nearly all (it may drop under load:
        # the honest sender's default congestion control is drop)
        received = st.counters["received"] - st.counters.get("received_status", 0)
        assert counted(st) == st.counters["received"] and received >= 0.9 * (n + n_honest)
        print(f"fuzz: {n} messages + {n_honest} honest, {st.counters['received']} arrived; decoder refused {st.counters['decode_rejected']}, "
              f"outcomes {st.extra['outcomes']}, reasons {dict(sorted(st.rejected.items()))}")
    finally:
        honest.stop_flag.set()
        session.close()
        stop(proc)


def test_admission_identity_size_and_rate_per_agent():
    from fusion_server.admission import Admission, AdmissionConfig

    a = Admission(AdmissionConfig(max_detections=4, rate_hz=10.0, burst=5))
    m = lambda agent, n=1: Measurement(agent=agent, seq=0, t=0.0, sensor=Pose2D(0, 0, 0),  # noqa: E731
                                       detections=[Detection("position", np.zeros(2), np.eye(2))] * n)
    assert a.check("cam1", m("cam2"), 0.0) == "agent_mismatch"
    assert a.check("cam1", m("cam1", 5), 0.0) == "too_many_detections"
    assert [a.check("cam1", m("cam1"), 0.0) for _ in range(7)] == [None] * 5 + ["rate_limited"] * 2  # burst 5
    assert a.check("cam2", m("cam2"), 0.0) is None  # another agent's bucket is its own
    assert a.check("cam1", m("cam1"), 0.1) is None  # 10 Hz: one token back after 0.1 s
    assert a.check("cam1", m("cam1"), 0.1) == "rate_limited"
    assert a.summary() == {"cam1": {"agent_mismatch": 1, "too_many_detections": 1, "rate_limited": 3}}
    # junk agent ids share one bucket beyond max_agents: bounded memory
    b = Admission(AdmissionConfig(max_agents=3, burst=1, rate_hz=0.001))
    results = [b.check(f"a{i}", m(f"a{i}"), 0.0) for i in range(10)]
    assert results[:3] == [None] * 3 and results[3] is None and all(r == "rate_limited" for r in results[4:])
    assert len(b._buckets) <= 4


def test_a_clutter_sender_fills_only_its_own_share_and_the_honest_track_keeps_its_id():
    """64 random detections per message at 10 Hz from one sender for 10 s, beside an honest camera on a walker:
    the clutter holds at most max_tentative_per_agent tentative tracks (without the cap: 159), the honest
    person keeps one confirmed id."""
    from fusion_server.fuser import Fuser
    from fusion_server.tracker_config import TrackerConfig

    def run(cap):
        f = Fuser(TrackerConfig(max_tentative_per_agent=cap))
        rng = np.random.default_rng(7)
        honest_ids, worst_live, worst_tent = set(), 0, 0
        for k in range(100):
            t = 1000.0 + 0.1 * k
            f.ingest(Measurement(agent="cam1", seq=k, t=t, sensor=Pose2D(0, 0, 0), detections=[
                Detection("position", np.array([1.0 + 0.1 * k, 3.0]) + rng.normal(0, 0.02, 2), np.eye(2) * 4e-4)]))
            f.ingest(Measurement(agent="junk", seq=k, t=t + 0.05, sensor=Pose2D(0, 0, 0), detections=[
                Detection("position", rng.uniform(0, 20, 2), np.eye(2) * 0.01) for _ in range(64)]))
            live = f.track_messages()
            worst_live = max(worst_live, len(live))
            worst_tent = max(worst_tent, sum(tr.status == "tentative" and tr.sources == ["junk"] for tr in live))
            honest_ids |= {tr.id for tr in live if tr.status == "confirmed" and abs(tr.x[1] - 3.0) < 0.3
                           and abs(tr.x[0] - (1.0 + 0.1 * k)) < 0.3}
        return honest_ids, worst_live, worst_tent

    free = run(10**6)
    assert free[1] > 100  # the attack is real without the cap (159 live tracks in this run)
    honest_ids, worst_live, worst_tent = run(32)
    assert len(honest_ids) == 1
    assert worst_tent <= 32 and worst_live <= 32 + 1 + 16  # + the person + junk confirmed by chance


def test_fair_inbox_serves_every_agent_in_turn_with_a_bounded_share_per_batch():
    from fusion_server.admission import FairInbox

    box = FairInbox(per_agent_max=100)
    for i in range(100):
        assert box.put("flood", ("flood", i))
    assert not box.put("flood", ("flood", 100))  # its queue is full: refused, the others unaffected
    box.put("cam1", ("cam1", 0))
    box.put("cam2", ("cam2", 0))
    b = box.get_batch(1000, 0.0, per_agent=10)
    assert [x for x in b if x[0] != "flood"] == [("cam1", 0), ("cam2", 0)]
    assert b.index(("cam1", 0)) <= 1 and len(b) == 12  # the honest ones in the first round; 10 of the flood
    assert [x[1] for x in b if x[0] == "flood"] == list(range(10))  # arrival order within an agent
    assert box.qsize() == 90 and box.get_batch(5, 0.0) == [("flood", i) for i in range(10, 15)]
    assert FairInbox().get_batch(10, 0.01) == []
