"""Test-side stand-in for the fusion server on the real bus: tracks of the scenario people from the shared
world (truth + seeded noise) and of the robot from the robot's own published ground truth (entity "robot").

It publishes ``Track`` messages at 10 Hz on ``dps/<site>/tracks`` through a real Zenoh session; ``pause()``
stops all fused data (stale-data tests). Track ids: person k of the scenario -> k + 1; the robot -> 100.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from common import codec
from common.bus import Keys
from common.messages import GroundTruth, Track

ROBOT_TRACK_ID = 100


class FakeFuser:
    def __init__(self, session, site: str, world, t0_unix: float, noise_m: float = 0.05, seed: int = 0):
        self.session, self.keys, self.world, self.t0 = session, Keys(site), world, t0_unix
        self.noise_m = noise_m
        self.rng = np.random.default_rng(seed)
        self.pub = session.declare_publisher(self.keys.tracks)
        self.robot_truth: list[tuple[float, np.ndarray]] = []  # (t, [x, y, vx, vy, heading])
        self.lock = threading.Lock()
        self.running = threading.Event()
        self.running.set()
        self.stop_flag = threading.Event()
        self.last_publish_t = 0.0
        self.ids = {p.id: k + 1 for k, p in enumerate(world.scenario.intruders)}

        def on_truth(sample):
            msg = codec.decode(sample.payload.to_bytes(), GroundTruth, codec.FILE_LIMITS)
            for o in msg.objects:
                if o.kind == "robot":
                    with self.lock:
                        self.robot_truth.append((msg.t, np.array([o.x_m, o.y_m, o.vx_mps, o.vy_mps,
                                                                  o.attrs.get("heading_rad", 0.0)])))

        self.sub = session.declare_subscriber(self.keys.truth, on_truth)
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        while not self.stop_flag.wait(0.1):
            if not self.running.is_set():
                continue
            now = time.time()
            t_s = now - self.t0
            R = np.diag([self.noise_m ** 2] * 2 + [0.05, 0.05])
            for p in self.world.people_at(t_s):
                x = np.array([p.x_m, p.y_m, p.vx_mps, p.vy_mps]) + np.r_[self.rng.normal(0, self.noise_m, 2), 0, 0]
                self._put(Track(id=self.ids[p.id], t=now, x=x, P=R.copy(), status="confirmed", sources=["fake"],
                                attrs={"colours": [list(c) for c in p.colours_rgb]}))
            with self.lock:
                last = self.robot_truth[-1] if self.robot_truth else None
            if last is not None:
                x = last[1][:4] + np.r_[self.rng.normal(0, self.noise_m, 2), 0, 0]
                self._put(Track(id=ROBOT_TRACK_ID, t=last[0], x=x, P=R.copy(), status="confirmed",
                                sources=["fake"], entity="robot"))
            self.last_publish_t = now

    def _put(self, tr: Track):
        self.pub.put(codec.encode(tr))

    def pause(self) -> float:
        """Stop publishing; returns the time of the last publication."""
        self.running.clear()
        time.sleep(0.15)
        return self.last_publish_t

    def robot_track(self) -> list[tuple[float, np.ndarray]]:
        with self.lock:
            return list(self.robot_truth)

    def close(self):
        self.stop_flag.set()
        self.thread.join(2)
        self.sub.undeclare()
        self.pub.undeclare()
