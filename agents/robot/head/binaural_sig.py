"""Binaural localization of seed 001 (SIG): harmonics, IPD with the auditory epipolar geometry, IID, and their
Dempster-Shafer combination (001 Sec. 3.1, Eq. 1-5).

Per 10 ms frame (an STFT of ``nfft`` samples, Hann window, hop ``frame_s``):

1. pitch extraction (001 Sec. 3.1.1): spectral peaks of the band 90-3000 Hz within ``peak_floor_db`` of the
   frame's strongest; a harmonic sieve picks the fundamental ``F0`` in ``f0_min_hz..f0_max_hz`` whose harmonics
   hold the most peak energy (weights ``0.84^(k-1)`` against octave errors), its harmonics are the peaks within
   1.5 bins of ``k F0``; up to ``max_sources`` pitches per frame, each found after removing the previous one's
   harmonics; a pitch needs three harmonics;
2. IPD hypotheses (001 Eq. 1-2): for each direction ``theta`` of the grid the expected phase difference
   ``P_h(theta, f) = 2 pi f F(theta) / v``. ``ipd_model: epipolar`` uses 001's path difference ``F`` (Eq. 2, the
   sound travelling around the head: ``F(theta) = (b / 2)(theta + sin theta)`` with ``theta`` the lateral angle
   and ``b = 2 a`` the baseline; the printed Eq. 2 has the two cases' signs garbled, this is the odd-symmetric
   form both cases describe); ``ipd_model: sphere`` (default) uses the rigid-sphere head's own interaural phase
   ``angle(H_L conj(H_R))`` of ``sphere.py``, which is what the epipolar geometry approximates for SIG's cover -
   for a sphere the low-frequency ITD is 1.5 times the geometric one, so the geometric model is biased sideways;
3. the distance of 001 Eq. 3 over each sound's harmonics below ``ipd_max_hz`` (1200 Hz),
   ``d(theta) = 1/n sum_f (P_h(theta, f) - P_s(f))^2 / f`` (phase differences wrapped to -pi..pi);
4. belief of the IPD (001 Eq. 4): ``P_IPD(theta) = 1 - Phi((d(theta) - m) / sqrt(s / n))`` with ``m`` and ``s``
   the mean and variance of ``d`` over the grid and ``n`` its number of points (the printed integral has the
   upper limit's sign so that a *large* distance gives a *large* belief; a distance must lower it);
5. belief of the IID (001 Tab. 1): the sum of the IIDs ``10 log10(|X_L|^2 / |X_R|^2)`` of the harmonics above
   1200 Hz says left (> 0) or right; left gives 0.65 to 40..90 degrees, 0.5 to -30..30, 0.35 to -90..-40 (linear
   in between), right the mirror (our azimuth is positive to the left);
6. Dempster-Shafer (001 Eq. 5): ``P = P_IPD P_IID + (1 - P_IPD) P_IID + P_IPD (1 - P_IID)``
   ``= 1 - (1 - P_IPD)(1 - P_IID)``.

Precedence (our addition, 000 Eq. 5 applied to 001's events): a sound votes only in a frame where the power of its
harmonics is at least ``onset_ratio`` (2) times their power ``onset_lag_s`` (30 ms) before. With a 64 ms window the
later frames of a syllable hold its reverberation, whose low-frequency IPD (the diffuse field is coherent at the
ears below ~1 kHz, with a zero phase) pulls the directions toward the front; the rising frames are led by the
direct sound. On bench_binaural's tuning seeds: one talker's mean error 2.9/2.6/5.2 -> 1.9/1.9/3.8 deg at RT60
0.2/0.4/0.6 s.

Each sound (a pitch of a frame) is an auditory event with its 20 best directions (001: "20-best thetas are sent
per a sound according to P_IPD+IID"); ``P`` saturates at 1 near the best directions, so they are ranked on
``-log(1 - P)`` (computed as ``-log Phi(z) - log(1 - P_IID)``, exact in the tails). ``frame_curve`` is the frame's
``P`` (the highest over its sounds); ``curve`` sums over the integration window the events' votes, ``(20 - r) / 20``
for the direction of rank ``r``, so that its peaks are where the events point (their strength: the votes).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import fft as sfft
from scipy.special import log_ndtr

from agents.robot.head import sphere
from agents.robot.head.binaural import AZIMUTH_GRID_DEG, AzimuthFrames, BinauralConfig, RunningSum, find_peaks

HARMONIC_DECAY = 0.84
MIN_HARMONICS = 3
#: 001: "20-best thetas are sent per a sound according to P_IPD+IID"
N_BEST = 20
F0_STEP_HZ = 0.5


def epipolar_path_difference_m(theta_deg, baseline_m: float):
    """001 Eq. 2: difference of the paths (m) from a far source to the two ears, around the head.

    ``(b / 2)(phi + sin phi)``, ``phi`` the lateral angle in rad (positive left: the left path is shorter).
    """
    phi = np.radians(np.asarray(theta_deg, dtype=float))
    return 0.5 * baseline_m * (phi + np.sin(phi))


@functools.lru_cache(maxsize=8)
def ipd_hypotheses(freqs_hz: tuple, model: str, radius_m: float, sound_speed_mps: float) -> np.ndarray:
    """001 Eq. 1: hypothesised IPDs (rad) (n_freqs, 181) at ``freqs_hz`` for each grid direction (left leads: +)."""
    f = np.asarray(freqs_hz, dtype=float)
    if model == "epipolar":
        return 2 * np.pi * f[:, None] * epipolar_path_difference_m(AZIMUTH_GRID_DEG, 2 * radius_m)[None, :] \
            / sound_speed_mps
    hl, hr = sphere.ear_transfer(f[:, None], AZIMUTH_GRID_DEG[None, :], radius_m, math.inf, sound_speed_mps)
    return np.angle(hl * np.conj(hr))


def iid_belief(iid_sum_db: np.ndarray) -> np.ndarray:
    """001 Tab. 1: IID belief (n, 181) per direction from the sign of the summed IID (0 or nan: 0.5)."""
    az = AZIMUTH_GRID_DEG
    left = np.interp(az, [-90, -40, -30, 30, 40, 90], [0.35, 0.35, 0.5, 0.5, 0.65, 0.65])
    s = np.sign(np.nan_to_num(np.asarray(iid_sum_db, dtype=float)))[:, None]
    return 0.5 + s * (left[None, :] - 0.5)


def combine_beliefs(d: np.ndarray, p_iid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """001 Eq. 4 and 5 from the distances ``d`` (n, 181) and the IID belief (n, 181).

    Returns ``(P, score)``: ``P = 1 - (1 - P_IPD)(1 - P_IID)`` and ``score = -log(1 - P)`` (exact in the tails).
    Rows whose ``d`` is all nan (no harmonics) give ``P = P_IID`` and score ``-log(1 - P_IID)``.
    """
    n = d.shape[-1]
    valid = np.isfinite(d).all(axis=-1, keepdims=True)
    dd = np.where(valid, d, 0.0)
    m = dd.mean(axis=-1, keepdims=True)
    s = dd.var(axis=-1, keepdims=True)
    se = np.sqrt(np.maximum(s, 1e-30) / n)
    z = np.where(valid, (dd - m) / se, np.nan)
    log_c_ipd = np.where(np.isfinite(z), log_ndtr(np.nan_to_num(z)), 0.0)   # log(1 - P_IPD) = log Phi(z)
    log_c = log_c_ipd + np.log1p(-p_iid)
    return -np.expm1(log_c), -log_c


class SigLocalizer:
    """Seed 001's binaural localizer on a stream of ear signals (see the module docstring)."""

    def __init__(self, cfg: BinauralConfig):
        if cfg.f0_max_hz <= cfg.f0_min_hz:
            raise ValueError("binaural.f0_max_hz: must exceed f0_min_hz")
        self.cfg = cfg
        fs = cfg.fs_hz
        self.hop = int(round(cfg.frame_s * fs))
        self.nfft = cfg.nfft
        self.win = np.hanning(self.nfft + 2)[1:-1]
        self.freqs = np.fft.rfftfreq(self.nfft, 1.0 / fs)
        self.df = self.freqs[1]
        self.band = (self.freqs >= cfg.f0_min_hz) & (self.freqs <= cfg.band_high_hz)
        self.low = self.band & (self.freqs < cfg.ipd_max_hz)
        self.high = self.band & (self.freqs >= cfg.ipd_max_hz)
        self.low_idx = np.flatnonzero(self.low)
        self.ph = ipd_hypotheses(tuple(self.freqs[self.low_idx]), cfg.ipd_model, cfg.radius_m, cfg.sound_speed_mps)
        # harmonic sieve: candidate F0s and the bins of their harmonics
        self.f0s = np.arange(cfg.f0_min_hz, cfg.f0_max_hz + 1e-9, F0_STEP_HZ)
        k = np.arange(1, int(cfg.band_high_hz // cfg.f0_min_hz) + 1)
        hf = self.f0s[:, None] * k[None, :]
        self._h_valid = hf <= cfg.band_high_hz
        self._h_bin = np.clip(np.rint(hf / self.df).astype(int), 0, len(self.freqs) - 1)
        self._h_w = np.where(self._h_valid, HARMONIC_DECAY ** (k[None, :] - 1), 0.0)
        self.onset_lag = max(1, int(round(cfg.onset_lag_s / cfg.frame_s)))
        n_int = int(round(cfg.integration_s / cfg.frame_s))
        self._int = RunningSum(n_int, len(AZIMUTH_GRID_DEG))
        self.reset()

    def reset(self) -> None:
        self._buf = np.zeros((2, self.nfft - self.hop))
        self._pow_hist = np.zeros((self.onset_lag, len(self.freqs)))
        self._frames_done = 0
        self._int.reset()

    def _pitches(self, power_db: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """001 Sec. 3.1.1: the pitch label (F, bins) of every harmonic bin (-1: none) and the F0s (F, S) (nan)."""
        cfg = self.cfg
        F = power_db.shape[0]
        peak = np.zeros(power_db.shape, dtype=bool)
        peak[:, 1:-1] = (power_db[:, 1:-1] > power_db[:, :-2]) & (power_db[:, 1:-1] >= power_db[:, 2:])
        top = np.max(np.where(self.band[None, :], power_db, -np.inf), axis=1, keepdims=True)
        peak &= self.band[None, :] & (power_db > top - cfg.peak_floor_db)
        level = np.where(peak, power_db - (top - cfg.peak_floor_db), 0.0)        # dB above the floor
        labels = np.full(power_db.shape, -1, dtype=np.int8)
        f0_out = np.full((F, cfg.max_sources), np.nan)
        avail = peak.copy()
        for s in range(cfg.max_sources):
            lv = np.where(avail, level, 0.0)
            # tolerance of +-1 bin around each harmonic: the max of the neighbours
            sp = np.maximum(lv, np.maximum(np.roll(lv, 1, axis=1), np.roll(lv, -1, axis=1)))
            score = np.einsum("fck,ck->fc", sp[:, self._h_bin], self._h_w)      # (F, n_f0)
            best = np.argmax(score, axis=1)
            f0 = self.f0s[best]
            k = np.rint(self.freqs[None, :] / f0[:, None])
            near = (k >= 1) & (np.abs(self.freqs[None, :] - k * f0[:, None]) <= 1.5 * self.df)
            mine = avail & near
            ok = mine.sum(axis=1) >= MIN_HARMONICS
            mine &= ok[:, None]
            f0_out[ok, s] = f0[ok]
            labels[mine] = s
            avail &= ~mine
        return labels, f0_out

    def process(self, left: np.ndarray, right: np.ndarray) -> AzimuthFrames:
        """Localize one block (``left``, ``right``: (n,) at ``fs_hz``); a frame ends at its STFT window's end."""
        left = np.asarray(left, dtype=float)
        right = np.asarray(right, dtype=float)
        if left.ndim != 1 or left.shape != right.shape:
            raise ValueError(f"left/right: expected two 1-D blocks of one length, got {left.shape}, {right.shape}")
        if not (np.isfinite(left).all() and np.isfinite(right).all()):
            raise ValueError("left/right: samples must be finite")
        cfg = self.cfg
        buf = np.concatenate([self._buf, np.stack([left, right])], axis=1)
        n_frames = max(0, (buf.shape[1] - self.nfft) // self.hop + 1)
        grid = AZIMUTH_GRID_DEG
        if n_frames == 0:
            self._buf = buf
            empty = np.zeros((0, len(grid)))
            return AzimuthFrames(grid, np.zeros(0), empty, empty.copy(), [], {})
        idx = np.arange(n_frames)[:, None] * self.hop + np.arange(self.nfft)[None, :]
        X = sfft.rfft(buf[:, idx] * self.win, axis=-1)                             # (2, F, bins)
        self._buf = buf[:, n_frames * self.hop:]
        pl = np.abs(X[0]) ** 2
        pr = np.abs(X[1]) ** 2
        power_db = 10 * np.log10(pl + pr + 1e-20)
        labels, f0 = self._pitches(power_db)
        power = pl + pr
        hist = np.concatenate([self._pow_hist, power], axis=0)
        prev_power = hist[:n_frames]                                             # the frame onset_lag before
        self._pow_hist = hist[-self.onset_lag:]
        ps = np.angle(X[0][:, self.low_idx] * np.conj(X[1][:, self.low_idx]))       # (F, nl) measured IPD
        err2 = np.angle(np.exp(1j * (self.ph[None, :, :] - ps[:, :, None]))) ** 2  # (F, nl, 181)
        iid = 10 * np.log10((pl + 1e-20) / (pr + 1e-20))
        inv_f = 1.0 / self.freqs[self.low_idx]
        votes = np.zeros((n_frames, len(grid)))
        P_frame = np.zeros((n_frames, len(grid)))
        best = np.full((n_frames, cfg.max_sources), np.nan)
        ranks = np.arange(N_BEST)
        for s in range(cfg.max_sources):
            mine = labels == s
            m_low = mine[:, self.low_idx]
            n_low = m_low.sum(axis=1).astype(float)
            # Eq. 3: d(theta) = 1/n sum_f (P_h - P_s)^2 / f over the sound's harmonics below 1200 Hz
            with np.errstate(invalid="ignore", divide="ignore"):
                d = np.einsum("fl,flk->fk", m_low * inv_f[None, :], err2) / n_low[:, None]
            d[n_low == 0] = np.nan
            iid_sum = np.sum(np.where(mine & self.high[None, :], iid, 0.0), axis=1)
            P, score = combine_beliefs(d, iid_belief(iid_sum))                      # Eq. 4-5
            ev = n_low > 0
            P_frame = np.where(ev[:, None], np.maximum(P_frame, P), P_frame)
            if cfg.onset_ratio > 0:
                # precedence (000 Eq. 5 on 001's events): a sound whose harmonics rise by onset_ratio within
                # onset_lag_s is led by its direct sound; later frames hold its reverberation and do not vote
                e_now = np.sum(np.where(mine, power, 0.0), axis=1)
                e_prev = np.sum(np.where(mine, prev_power, 0.0), axis=1)
                ev &= e_now > cfg.onset_ratio * e_prev
            # 001: the N-best directions of the sound by P_IPD+IID, weighted by their rank
            top = np.argsort(-score, axis=1, kind="stable")[:, :N_BEST]
            w = (N_BEST - ranks) / N_BEST
            np.add.at(votes, (np.flatnonzero(ev)[:, None], top[ev]), w[None, :])
            best[ev, s] = grid[top[ev, 0]]
        curve = self._int(votes)
        sep = cfg.peak_min_separation_deg
        peaks = [find_peaks(c, cfg.max_peaks, cfg.peak_min_rel, min_separation_deg=sep) for c in curve]
        times = ((self._frames_done + np.arange(n_frames)) * self.hop + self.nfft / 2 - (self.nfft - self.hop)) \
            / cfg.fs_hz
        self._frames_done += n_frames
        extra = {"f0_hz": f0, "event_azimuth_deg": best}
        return AzimuthFrames(grid, times, curve, P_frame, peaks, extra)
