"""Recording cost: the MCAP recorder (``dps record``, zstd chunks, JSON schemas, Foxglove views) vs JSON Lines
(the peer: the simulator's former ``--record`` format, one ``codec.to_json_line`` per message), same messages.

For each stream (position measurements of 3 detections, tracks, 32x24 JPEG thumbnails) it writes ``--n``
seeded messages both ways and reports messages per CPU second of the writer (encode + write + close, the
recorder's queue and thread included) and bytes per message on disk, then the ratio MCAP / JSON Lines.

    OMP_NUM_THREADS=1 python tests/benchmarks/bench_record.py [--n 20000] [--quick]

Floors (what a site needs, issue 22 item 3): the recorder keeps up with 2,000 messages/s (a site of ten agents
at 30 Hz is ~300/s plus statuses), and it costs at most 5x the CPU of plain JSON Lines (it also writes the
Foxglove views of tracks and images and an index). Tracks' bytes are reported, not floored: they carry their
SceneUpdate view besides the raw message.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from common.codec import to_json_line  # noqa: E402
from common.messages import Detection, Image, Measurement, Pose2D, Track  # noqa: E402
from common.recording.mcap_reader import read_recording  # noqa: E402
from common.recording.mcap_writer import McapRecorder  # noqa: E402

FLOOR_RATE = 2000.0  # messages per CPU second, MCAP
FLOOR_CPU_RATIO = 5.0  # MCAP CPU per message / JSON Lines CPU per message, at most


def streams(n: int, seed: int = 0) -> dict[str, list[tuple[str, object]]]:
    rng = np.random.default_rng(seed)
    t0 = 1.8e9
    meas = [("dps/b/meas/cam1", Measurement(
        agent="cam1", seq=k, t=t0 + k / 30, sensor=Pose2D(1.0, 2.0, 0.3),
        detections=[Detection("position", rng.normal(0, 3, 2), np.diag(rng.uniform(0.01, 0.1, 2)))
                    for _ in range(3)], attrs={"frame": k})) for k in range(n)]
    tracks = []
    for k in range(n):
        A = rng.normal(0, 0.3, (4, 4))
        tracks.append(("dps/b/tracks", Track(id=1 + k % 5, t=t0 + k / 50, x=rng.normal(0, 3, 4), P=A @ A.T + np.eye(4) * 0.05,
                                             status="confirmed", sources=["cam1", "array1"])))
    imgs = []
    for k in range(max(1, n // 20)):
        px = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
        ok, buf = cv2.imencode(".jpg", px)
        imgs.append(("dps/b/image/cam1", Image(agent="cam1", t=t0 + k, kind="thumbnail", jpeg=buf.tobytes(), width=32,
                                               height=24)))
    return {"measurements": meas, "tracks": tracks, "images": imgs}


def write_jsonl(path: Path, msgs) -> float:
    c0 = time.process_time()
    with open(path, "w", encoding="utf-8") as fh:
        for _, m in msgs:
            fh.write(to_json_line(m) + "\n")
    return time.process_time() - c0


def write_mcap(out: Path, msgs) -> float:
    c0 = time.process_time()
    rec = McapRecorder(out, name="b.mcap")
    for key, m in msgs:
        while not rec.put(key, m, 0):  # (bounded queue: wait for the writer instead of dropping, to time it all)
            time.sleep(0.001)
    rec.close()
    return time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=20000, help="messages per stream (images: n/20)")
    p.add_argument("--quick", action="store_true", help="n = 3000")
    args = p.parse_args(argv)
    n = 3000 if args.quick else args.n
    rows, ok_all = [], True
    with tempfile.TemporaryDirectory(prefix="bench-record-") as d:
        for name, msgs in streams(n).items():
            jl = Path(d) / f"{name}.jsonl"
            cpu_j = write_jsonl(jl, msgs)
            out = Path(d) / name
            cpu_m = write_mcap(out, msgs)
            back = sum(1 for _ in read_recording(out / "b.mcap"))
            assert back == len(msgs), (name, back, len(msgs))  # everything written and readable
            k = len(msgs)
            rate_m, rate_j = k / cpu_m, k / cpu_j
            ratio = cpu_m / cpu_j
            b_m, b_j = (out / "b.mcap").stat().st_size / k, jl.stat().st_size / k
            ok = rate_m >= FLOOR_RATE and ratio <= FLOOR_CPU_RATIO
            ok_all &= ok
            rows.append((name, k, rate_m, rate_j, ratio, b_m, b_j, "ok" if ok else "FAIL"))
    head = ("stream", "messages", "MCAP msg/s", "JSONL msg/s", "CPU MCAP/JSONL", "MCAP B/msg", "JSONL B/msg", "floor")
    print(f"recording cost, one core (floors: MCAP >= {FLOOR_RATE:.0f} msg/s, CPU ratio <= {FLOOR_CPU_RATIO:g})")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:,.0f} | {r[3]:,.0f} | {r[4]:.2f} | {r[5]:.0f} | {r[6]:.0f} | {r[7]} |")
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
