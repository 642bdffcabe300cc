"""What the two binaural localizers share: their config (``method: bob | sig``), their output and the peak picking.

Both localizers (``binaural_bob``: seed 000, ``binaural_sig``: seed 001) turn a block of the two ear signals into
:class:`AzimuthFrames`: the azimuth grid (181 points, -90..+90 deg, 1 deg; 0 ahead, positive to the LEFT, as
``sphere.py``), one curve per 10 ms frame and the peaks ``(azimuth_deg, strength)`` of each frame's curve. A
binaural head cannot tell front from back: a source behind at azimuth ``180 - a`` is reported at ``a``.

:func:`agents.robot.head.localize.make_localizer` builds one from a :class:`BinauralConfig` by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.robot.head.sphere import DEFAULT_RADIUS_M, SOUND_SPEED_MPS

AZIMUTH_GRID_DEG = np.arange(-90.0, 90.5, 1.0)


class BinauralConfig(BaseModel):
    """The ``binaural:`` section of the head: which localizer and its parameters."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["bob", "sig"] = Field("bob", description="bob: seed 000 (gammatone, skeleton, precedence); "
                                                             "sig: seed 001 (IPD/IID, epipolar, Dempster-Shafer)")
    fs_hz: float = Field(16000.0, gt=4000.0, le=96000.0, description="sample rate of the ear signals (Hz)")
    radius_m: float = Field(DEFAULT_RADIUS_M, gt=0.02, lt=0.5, description="head radius: half the ear spacing (m)")
    sound_speed_mps: float = Field(SOUND_SPEED_MPS, gt=300.0, lt=400.0, description="speed of sound (m/s)")
    frame_s: float = Field(0.01, gt=0.002, le=0.1, description="frame period and window (s), 000: 10 ms")
    integration_s: float = Field(0.5, ge=0.0, le=10.0,
                                 description="the curve of a frame sums the last integration_s of frames (s)")
    max_peaks: int = Field(3, ge=1, le=10, description="peaks reported per frame")
    peak_min_rel: float = Field(0.05, gt=0.0, lt=1.0,
                                description="a peak must reach this fraction of the frame's highest peak (0.05: a "
                                            "quieter talker of two still gives a peak; 0.25 left it out in a third "
                                            "of the missed two-talker windows of bench_binaural's tuning seeds)")
    peak_min_separation_deg: float = Field(15.0, ge=0.0, le=60.0,
                                           description="peaks closer than this to a stronger one are left out: "
                                                       "one source whose peak reverberation splits or widens "
                                                       "(001 joins events within 10 deg into one stream; at RT60 "
                                                       "0.6 s shoulders 10-15 deg from a talker's peak took the "
                                                       "second talker's place)")
    refine_min_hz: float = Field(2000.0, ge=0.0, description="000 Eq. 4-5, several talkers: a peak of the window's "
                                                             "curve is moved to the maximum, within "
                                                             "refine_range_deg, of the curve of the channels at or "
                                                             "above this alone (Hz; 0: no refinement), whose "
                                                             "correlation lobes are narrower than the talkers' "
                                                             "separation (seed 000 only)")
    refine_range_deg: float = Field(7.5, ge=0.0, le=30.0,
                                    description="how far a peak may move in the refinement (deg; 7.5: half of "
                                                "peak_min_separation_deg, so that it stays nearer its own peak "
                                                "than any other peak is)")
    # seed 000
    n_channels: int = Field(128, ge=8, le=256, description="gammatone channels (000: 128)")
    f_low_hz: float = Field(80.0, gt=20.0, description="lowest gammatone centre frequency (Hz)")
    f_high_hz: float = Field(5000.0, gt=500.0, description="highest gammatone centre frequency (Hz)")
    spine_min_hz: float = Field(1500.0, gt=0.0, description="000 Eq. 3: ILD selects one spine above this (Hz)")
    pe_threshold: float = Field(2.0, gt=0.0, description="000 Eq. 5: Thres_PE on the unit energy ratio (000 found "
                                                          "1.0 best in its room; in bench_binaural's simulated "
                                                          "rooms 1.0 lets reflections in, 2-4 do not)")
    pe_min_energy: float = Field(0.25, gt=0.0, le=1.0,
                                 description="000: the kept units hold at least this share of the energy")
    pe_horizon_s: float = Field(1.0, gt=0.0, le=30.0,
                                description="000 Eq. 5: the 25 %-energy control counts the units of this past (s)")
    pe_max_weight: float = Field(30.0, ge=1.0, description="cap of the precedence weight w (our choice: an onset "
                                                           "after silence would weigh without bound; 10 let the "
                                                           "frames after onsets, with their reflections, weigh "
                                                           "almost as much as the onsets)")
    pe_inhibit_gain: float = Field(3.0, ge=0.0, le=10.0,
                                   description="000 Eq. 1: l_i, r_i are the *precedence-processed* rates: each ear's "
                                               "rate minus this gain times its low-passed rate, half-wave "
                                               "rectified (0: no inhibition, the plain rates)")
    pe_inhibit_tau_s: float = Field(0.01, gt=0.0005, le=0.2,
                                    description="time constant of the inhibitory low-pass (s); 10 ms holds down the "
                                                "walls' first reflections, 5-20 ms after the direct sound in a room "
                                                "of a few metres (the precedence effect's echo threshold for speech "
                                                "is tens of ms)")
    skeleton_energy: Literal["raw", "precedence"] = Field(
        "precedence", description="000 Eq. 4: Q is weighted by the frame energy of the raw filter outputs or of "
                                  "the precedence-processed rates that Eq. 1 correlates")
    frame_compress: float = Field(0.3, ge=0.0, le=1.0,
                                  description="several talkers: each frame's curve A_j is scaled so that its maximum "
                                              "becomes max^frame_compress before the window sums them (1: 000's "
                                              "plain sum, where the loudest talker's frames hide a quieter one)")
    locate_min_hz: float = Field(600.0, ge=0.0, description="000 Eq. 5: only channels at or above this vote in A_j "
                                                            "(Hz); below, a lobe of C spans more than the "
                                                            "talkers' separation and two talkers merge into one "
                                                            "lobe between them. The units stay for Eq. 6")
    sigma_low: float = Field(4.5, gt=0.0, description="000 Eq. 4: skeleton Gaussian sigma, lowest channel (deg)")
    sigma_high: float = Field(0.75, gt=0.0, description="000 Eq. 4: skeleton Gaussian sigma, highest channel")
    # seed 001
    nfft: int = Field(1024, ge=128, le=8192, description="001: STFT length (samples)")
    ipd_max_hz: float = Field(1200.0, gt=100.0, description="001: IPD below, IID above this frequency (Hz)")
    f0_min_hz: float = Field(90.0, gt=40.0, description="001: pitch search range, low (Hz)")
    f0_max_hz: float = Field(400.0, gt=80.0, description="001: pitch search range, high (Hz)")
    band_high_hz: float = Field(3000.0, gt=500.0, description="001: harmonics band, high edge (Hz)")
    peak_floor_db: float = Field(40.0, gt=0.0, description="001: spectral peaks within this of the frame's max")
    max_sources: int = Field(2, ge=1, le=4, description="001: harmonic sounds (pitches) per frame")
    onset_ratio: float = Field(2.0, ge=0.0, description="001 events, precedence of 000 Eq. 5: a sound counts only "
                                                        "when its harmonics' power exceeds this times their power "
                                                        "onset_lag_s before (0: every event, 001 as printed)")
    onset_lag_s: float = Field(0.03, gt=0.0, le=0.5, description="lag of the onset_ratio comparison (s)")
    ipd_model: Literal["sphere", "epipolar"] = Field(
        "sphere", description="001 Eq. 1 hypotheses: the head model's IPD (sphere) or the geometric Eq. 2")


@dataclass
class AzimuthFrames:
    """Output of a localizer for one block: per frame, a curve over :data:`AZIMUTH_GRID_DEG` and its peaks.

    ``times_s`` (n_frames,) are the frame centres from the start of the stream; ``curve`` (n_frames, 181) the
    integrated curve (the last ``integration_s``), ``frame_curve`` (n_frames, 181) the frame's own; ``peaks`` a
    list (n_frames) of lists of ``(azimuth_deg, strength)``, strongest first. ``extra`` holds method-specific
    per-unit data (e.g. seed 000's units for Eq. 6).
    """

    azimuth_deg: np.ndarray
    times_s: np.ndarray
    curve: np.ndarray
    frame_curve: np.ndarray
    peaks: list[list[tuple[float, float]]]
    extra: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return len(self.times_s)


class Localizer(Protocol):
    cfg: BinauralConfig

    def process(self, left: np.ndarray, right: np.ndarray) -> AzimuthFrames: ...

    def reset(self) -> None: ...


def find_peaks(curve: np.ndarray, max_peaks: int, min_rel: float,
               azimuth_deg: np.ndarray = AZIMUTH_GRID_DEG,
               min_separation_deg: float = 0.0) -> list[tuple[float, float]]:
    """Local maxima of ``curve`` (181,) at least ``min_rel`` of its highest, strongest first, at most ``max_peaks``.

    A maximum closer than ``min_separation_deg`` to a stronger one is left out (one source, e.g. a peak split by
    reverberation). Each azimuth is refined by a parabola through the maximum and its two neighbours.
    """
    c = np.asarray(curve, dtype=float)
    if c.size < 3 or not np.isfinite(c).all():
        return []
    top = c.max()
    if top <= 0:
        return []
    inner = (c[1:-1] > c[:-2]) & (c[1:-1] >= c[2:])
    idx = list(np.flatnonzero(inner) + 1)
    if c[0] > c[1]:
        idx.append(0)
    if c[-1] > c[-2]:
        idx.append(len(c) - 1)
    idx = [i for i in idx if c[i] >= min_rel * top]
    idx.sort(key=lambda i: -c[i])
    if min_separation_deg > 0:
        chosen: list[int] = []
        for i in idx:
            if all(abs(float(azimuth_deg[i] - azimuth_deg[k])) >= min_separation_deg for k in chosen):
                chosen.append(i)
        idx = chosen
    step = float(azimuth_deg[1] - azimuth_deg[0])
    out = []
    for i in idx[:max_peaks]:
        az = float(azimuth_deg[i])
        if 0 < i < len(c) - 1:
            den = c[i - 1] - 2 * c[i] + c[i + 1]
            if den < 0:
                az += step * float(np.clip(0.5 * (c[i - 1] - c[i + 1]) / den, -0.5, 0.5))
        out.append((az, float(c[i])))
    return out


def refine_peaks(peaks: list[tuple[float, float]], curve: np.ndarray, range_deg: float,
                 azimuth_deg: np.ndarray = AZIMUTH_GRID_DEG) -> list[tuple[float, float]]:
    """Each peak ``(azimuth_deg, strength)`` moved to the maximum of ``curve`` (181,) within ``range_deg`` of it.

    ``curve`` is a second, sharper view of the same evidence (seed 000: the window's curve of the high channels
    alone); the strength is kept. A peak stays where it is when ``curve`` is zero, not finite, or has no value
    above zero within the range. The new azimuth is refined by a parabola as in :func:`find_peaks` (not at the
    range's ends, where the maximum lies beyond).
    """
    c = np.asarray(curve, dtype=float)
    if range_deg <= 0 or not np.isfinite(c).all():
        return list(peaks)
    step = float(azimuth_deg[1] - azimuth_deg[0])
    out = []
    for az0, strength in peaks:
        idx = np.flatnonzero(np.abs(azimuth_deg - az0) <= range_deg)
        if idx.size == 0 or c[idx].max() <= 0:
            out.append((az0, strength))
            continue
        i = int(idx[np.argmax(c[idx])])
        az = float(azimuth_deg[i])
        if idx[0] < i < idx[-1]:
            den = c[i - 1] - 2 * c[i] + c[i + 1]
            if den < 0:
                az += step * float(np.clip(0.5 * (c[i - 1] - c[i + 1]) / den, -0.5, 0.5))
        out.append((az, strength))
    return out


class RunningSum:
    """Sum of the last ``n`` frame curves (the integration window of :class:`BinauralConfig`)."""

    def __init__(self, n: int, width: int):
        self.n = max(1, int(n))
        self._hist = np.zeros((0, width))

    def reset(self) -> None:
        self._hist = np.zeros((0, self._hist.shape[1]))

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        allf = np.concatenate([self._hist, frames], axis=0)
        cs = np.cumsum(np.concatenate([np.zeros((1, allf.shape[1])), allf]), axis=0)
        k = len(self._hist)
        ends = np.arange(k + 1, k + len(frames) + 1)
        starts = np.maximum(ends - self.n, 0)
        out = cs[ends] - cs[starts]
        self._hist = allf[-(self.n - 1):] if self.n > 1 else allf[:0]
        return out
