"""Test publisher (a separate OS process): AudioChunks of known tones for two tracks on the real bus.

    python tests/acoustic/_audio_publisher.py ENDPOINT SITE

Track 7: 440 Hz, track 8: 880 Hz, 16 kHz, 20 chunks of 1600 samples (0.1 s) each, capture times
T0 + k * 0.1 s. Chunk 5 of track 7 is not sent (a dropped chunk: the recorder fills 0.1 s of silence),
chunk 9 of track 7 is sent twice (a duplicate: written once), and one malformed payload goes out on the
same key between the chunks (the recorder's codec rejects it).
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from common.bus import BusConfig  # noqa: E402
from common.messages import AudioChunk  # noqa: E402
from common.node import Node, NodeConfig  # noqa: E402

FS, N, K = 16000, 1600, 20
T0 = None


def tone(freq_hz: float, k: int) -> bytes:
    n = np.arange(k * N, (k + 1) * N)
    return (np.round(12000 * np.sin(2 * np.pi * freq_hz * n / FS))).astype("<i2").tobytes()


def main() -> int:
    endpoint, site = sys.argv[1], sys.argv[2]
    cfg = NodeConfig(agent_id="arr1", site=site, bus=BusConfig(mode="peer", connect=[endpoint]))
    with Node(cfg, role="acoustic") as node:
        key = node.keys.audio("arr1")
        time.sleep(1.0)
        t0 = time.time()
        for k in range(K):
            for tid, f in ((7, 440.0), (8, 880.0)):
                if tid == 7 and k == 5:
                    continue
                msg = AudioChunk(agent="arr1", t=t0 + k * N / FS, track_id=tid, rate_hz=FS, pcm=tone(f, k))
                node.publish(key, msg)
                if tid == 7 and k == 9:
                    node.publish(key, msg)
            if k == 10:
                node.session.put(key, b"\x93\x01garbage")
            time.sleep(0.02)
        time.sleep(0.5)
    print(f"sent {t0:.6f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
