"""Acoustic activity: frames above an adaptive noise floor trigger localization.

The floor follows the frame energy down immediately-ish (fast attack toward quieter frames) and
creeps up slowly (``rise_db_per_s``), a minimum-statistics style tracker: stationary background
noise becomes the floor, speech and footsteps stand out above it. A frame is active when its energy
exceeds the floor by ``threshold_db``; ``hangover_frames`` keeps a segment open across short gaps
so a word or a footstep is one segment. Silence produces no active frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def frame_energy_db(frames: np.ndarray, n_sub: int = 4) -> np.ndarray:
    """Frame energy for activity: the loudest of ``n_sub`` sub-frames of the mean power over mics,
    dB re 1 (so a 10 ms footstep is not diluted in a 64 ms frame).
    frames: (n_frames, n_mics, N) -> (n_frames,)."""
    n_fr, _, N = frames.shape
    N4 = N // n_sub * n_sub
    x = frames[..., :N4]
    p = np.einsum("kmn,kmn->kn", x, x, dtype=np.float64).reshape(n_fr, n_sub, -1).mean(-1) / frames.shape[1]
    return 10.0 * np.log10(p.max(axis=1) + 1e-20)


@dataclass
class NoiseFloor:
    """Adaptive noise floor tracker (state across blocks). Units: dB, seconds."""

    threshold_db: float = 9.0
    rise_db_per_s: float = 1.5
    fall_alpha: float = 0.3
    hangover_frames: int = 3
    frame_s: float = 0.064
    floor_db: float | None = None
    _hang: int = 0
    _seg: int = 0
    _in_seg: bool = False

    def update(self, energy_db: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Process frame energies (n_frames,) dB in order.

        Returns (active (n_frames,) bool, segment_id (n_frames,) int; -1 where inactive,
        open (n_frames,) bool: a segment is open, active or in hangover). Segment ids increase
        across calls; a segment continues across blocks.
        """
        active = np.zeros(energy_db.shape, dtype=bool)
        seg = np.full(energy_db.shape, -1, dtype=np.int64)
        is_open = np.zeros(energy_db.shape, dtype=bool)
        for i, e in enumerate(energy_db):
            if self.floor_db is None:
                self.floor_db = float(e)
            above = e > self.floor_db + self.threshold_db
            if above:
                self._hang = self.hangover_frames
            elif self._hang > 0:
                self._hang -= 1
            on = above or (self._hang > 0 and self._in_seg)
            if on and not self._in_seg:
                self._seg += 1
            self._in_seg = on
            is_open[i] = on
            active[i] = above  # hangover frames only keep the segment id, they are not localized
            seg[i] = self._seg if above else -1
            # floor update: fall toward quieter frames, rise slowly (also during activity)
            if e < self.floor_db:
                self.floor_db += self.fall_alpha * (e - self.floor_db)
            else:
                self.floor_db += min(self.rise_db_per_s * self.frame_s, e - self.floor_db)
        return active, seg, is_open
