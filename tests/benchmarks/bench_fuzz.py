"""Fuzzing the fusion server process (issue 20): a seeded stream of hostile measurements on a real router, with an
honest camera interleaved, and what became of every message.

Kinds (in turn): random bytes, bit flips and truncations of a valid message, deep nesting (400-level attrs and
100,000-level raw arrays), huge and non-finite numbers in z, R and the sensor pose, absurd times (1e308, 0, far
future, slightly ahead), oversized detection lists, someone speaking for another agent. Prints a table: messages
sent, arrived, refused by the decoder (by reason), outcomes at the fusion server (in order, late, refused at the
door, future, ...), honest measurements accepted, exits of the server (must be 0), and its RSS before and after
(growth in MiB)::

    OMP_NUM_THREADS=1 .venv/bin/python tests/benchmarks/bench_fuzz.py [--messages 100000] [--seed 1]

The suite holds a bounded version (tests/fusion/test_fusion_hostile.py, 20,000 messages).
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common import codec  # noqa: E402
from common.bus import BusConfig, open_session  # noqa: E402
from common.messages import AgentStatus, Detection, Measurement, Pose2D  # noqa: E402
from tests.conftest import free_port, spawn, stop, wait_tcp  # noqa: E402

HUGE = [1e308, -1e308, 1e200, 1e154, 2**63 - 1, -2**63, 5e-324, float("nan"), float("inf")]


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def deep(n: int):
    x: object = 1.0
    for _ in range(n):
        x = [x]
    return x


def fuzz_message(i: int, rng: random.Random, valid: bytes) -> bytes:
    k = i % 10
    if k == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
    if k == 1:
        b = bytearray(valid)
        for _ in range(rng.randint(1, 8)):
            j = rng.randrange(len(b))
            b[j] ^= 1 << rng.randrange(8)
        return bytes(b)
    if k == 2:
        return valid[: rng.randint(0, len(valid) - 1)] if i % 20 else b"\x91" * 100_000 + b"\x00"
    d = codec.to_dict(Measurement(agent="fuzz", seq=i, t=time.time(), sensor=Pose2D(0, 0, 0),
                                  detections=[Detection("position", np.array([2.0, 3.0]), np.eye(2) * 0.01)]))
    det = d["detections"][0]
    if k == 3:
        det["z"] = [rng.choice(HUGE), rng.choice(HUGE)]
    elif k == 4:
        det["R"] = [[rng.choice(HUGE), 0.0], [0.0, rng.choice(HUGE)]]
    elif k == 5:
        d["attrs"] = {"x": deep(rng.choice([40, 200, 400]))}
    elif k == 6:
        d["t"] = rng.choice([1e308, -1e308, 0.0, time.time() + 1e6, time.time() + 3.0, time.time() + 0.9])
    elif k == 7:
        d["detections"] = [det] * rng.choice([65, 257, 1000])
    elif k == 8:
        d["sensor"] = {"x_m": rng.choice(HUGE), "y_m": 0.0, "heading_rad": rng.choice(HUGE)}
    else:
        d["agent"] = "cam1"  # speaking for the honest camera, on the fuzzer's own key
        det["attrs"] = {"colours": [[rng.choice(HUGE)] * 3] * 3, "speaker": "x", "speaker_score": rng.choice(HUGE)}
    try:
        return msgpack.packb(d, use_bin_type=True)
    except (OverflowError, ValueError):
        return b"\xc1"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--messages", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-door", action="store_true",
                    help="lift the per-agent rate limit (every fuzz message reaches the tracker; the server then falls "
                         "behind and honest data goes too late: the limit is what protects a site)")
    args = ap.parse_args(argv)
    import zenoh

    port = free_port()
    router = spawn(["-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"])
    wait_tcp(port)
    bus = {"mode": "peer", "connect": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False}
    tmp = Path(tempfile.mkdtemp(prefix="dps-fuzz-"))
    cfg = {"agent_id": "fusion", "site": "fuzz", "bus": bus, "status_period_s": 0.3}
    if args.no_door:
        cfg["admission"] = {"rate_hz": 1e6, "burst": 10**6}
    (tmp / "fusion.yaml").write_text(yaml.safe_dump(cfg))
    server = spawn(["-m", "common.cli", "fusion", "run", "--config", str(tmp / "fusion.yaml")])
    session = open_session(BusConfig(**bus))
    statuses: list[AgentStatus] = []

    def on_status(sample) -> None:
        try:
            statuses.append(codec.decode(sample.payload.to_bytes(), AgentStatus))
        except codec.MessageError:
            pass

    subs = [session.declare_subscriber("dps/fuzz/status/fusion", on_status)]
    try:
        deadline = time.monotonic() + 30
        while not statuses and time.monotonic() < deadline:
            time.sleep(0.05)
        rss0 = rss_mib(server.pid)
        honest_pub = session.declare_publisher("dps/fuzz/meas/cam1")
        fuzz_pub = session.declare_publisher("dps/fuzz/meas/fuzz", congestion_control=zenoh.CongestionControl.BLOCK)
        stop_flag, honest = threading.Event(), [0]

        def honest_loop() -> None:
            rng = np.random.default_rng(0)
            while not stop_flag.wait(0.1):
                z = np.array([2.0, 3.0]) + rng.normal(0, 0.02, 2)
                honest_pub.put(codec.encode(Measurement(agent="cam1", seq=honest[0], t=time.time(),
                                                        sensor=Pose2D(0, 0, 0),
                                                        detections=[Detection("position", z, np.eye(2) * 4e-4)])))
                honest[0] += 1

        th = threading.Thread(target=honest_loop, daemon=True)
        th.start()
        rng = random.Random(args.seed)
        valid = codec.encode(Measurement(agent="fuzz", seq=0, t=time.time(), sensor=Pose2D(0, 0, 0),
                                         detections=[Detection("position", np.array([2.0, 3.0]), np.eye(2) * 0.01)]))
        t0 = time.monotonic()
        for i in range(args.messages):
            fuzz_pub.put(fuzz_message(i, rng, valid))
            if i % 500 == 0:
                time.sleep(0.05)
                if i % 10_000 == 0:
                    print(f"  sent {i} of {args.messages} ({time.monotonic() - t0:.0f} s)", flush=True)
        time.sleep(1.0)
        stop_flag.set()
        th.join(2.0)
        # settle: everything that arrived has an outcome, twice in a row
        last = None
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            time.sleep(0.7)
            st = statuses[-1]
            n = st.counters.get("decode_rejected", 0) + sum(st.extra.get("outcomes", {}).values())
            if st.extra.get("queue_depth") == 0 and n == st.counters.get("received"):
                if last is not None and last.counters.get("received") == st.counters.get("received"):
                    break
                last = st
        st = statuses[-1]
        rss1 = rss_mib(server.pid)
        alive = server.poll() is None
        ag = st.extra.get("agents", {}).get("cam1", {})
        out = st.extra.get("outcomes", {})
        print()
        print(f"{'messages sent (fuzz + honest)':40s} {args.messages} + {honest[0]}")
        print(f"{'arrived at the server':40s} {st.counters.get('received')}")
        print(f"{'refused by the decoder':40s} {st.counters.get('decode_rejected', 0)}")
        for k in sorted(out):
            print(f"{'  outcome ' + k:40s} {out[k]}")
        counted = st.counters.get("decode_rejected", 0) + sum(out.values())
        print(f"{'counted exactly once':40s} {counted} of {st.counters.get('received')}")
        print(f"{'honest accepted / sent':40s} {ag.get('measurements', 0) - ag.get('too_late', 0) - ag.get('rejected', 0)}"
              f" / {honest[0]} (too late {ag.get('too_late')}, rejected {ag.get('rejected')})")
        print(f"{'handler errors':40s} {st.counters.get('handler_error', 0)}")
        print(f"{'server exits':40s} {0 if alive else 1}")
        print(f"{'RSS before / after / growth, MiB':40s} {rss0:.0f} / {rss1:.0f} / {rss1 - rss0:+.0f}")
        print("reasons:", dict(sorted(st.rejected.items())))
        return 0 if alive and counted == st.counters.get("received") else 1
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        stop(server)
        stop(router)


if __name__ == "__main__":
    sys.exit(main())
