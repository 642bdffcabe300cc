"""Binaural localization of seed 000 (Bob): gammatone cross-correlogram warped to azimuth, ILD spine selection,
skeleton function and precedence-effect weighting (000 Sec. II-B, Eq. 1-6).

Per block of the two ear signals (``process(left, right)``, any block length, state kept between blocks):

1. gammatone filterbank (128 channels, ``gammatone.py``), half-wave rectified and square-rooted; then the
   precedence processing that 000 Eq. 1 correlates ("the outputs of the precedence processed auditory filter
   response at the two ears"): each ear's rate minus ``pe_inhibit_gain`` times its own one-pole low-pass
   (``pe_inhibit_tau_s``), half-wave rectified - the inhibition lags an onset, so the direct sound passes and the
   reflections that follow within milliseconds are held down (in the manner of Palomaki, Brown and Wang 2004,
   whose skeleton 000 takes; gain and time constant are ours, tuned on bench_binaural's simulated rooms);
2. per channel ``i`` and 10 ms frame ``j``: the cross-correlation of 000 Eq. 1,
   ``C(i, j, tau) = sum_n l_i(jT + n) win(n) r_i(jT + n + tau)`` (Hann window of M = T samples, ``tau`` in
   -1..1 ms; positive ``tau``: the right ear lags, the source is on the left), computed by FFT and interpolated
   four times finer, then warped to azimuth (181 points) through the ITD table of the head model: the interaural
   phase delay of ``sphere.py`` at the channel's band (the "HRTF simulation" of 000), normalised by the frame's
   energies of the mean-removed rates (a correlation coefficient, -1..1);
3. spine selection (000 Eq. 3): above ``spine_min_hz`` the correlogram has several spines; only the local maximum
   nearest the azimuth given by the unit's ILD ``10 log10(sum l^2 / sum r^2)`` (through the head model's ILD
   table of the channel) is kept;
4. skeleton (000 Eq. 4): ``Q(i, j, phi)`` keeps only the local maxima, weighted by the unit's energy (by default
   the energy of the precedence-processed rates, ``skeleton_energy``: an onset weighs, a reverberant tail
   hardly), and is
   convolved with a Gaussian whose sigma falls linearly from 4.5 degrees (lowest channel) to 0.75 (highest);
5. precedence effect (000 Eq. 5): ``w_ij = E_ij / E_i,j-1`` (energy ratio of the unit to the channel's previous
   frame); only units with ``w > Thres_PE`` count, unless they hold less than 25 % of the energy of the last
   ``pe_horizon_s`` (000: "of the overall signal energy"), in which case the threshold is lowered until they do
   (000's automatic threshold control);
   ``A_j(phi) = sum_i w_ij S(i, j, phi)`` (``Thres_PE`` 2 by default, see ``BinauralConfig``); ``w`` is capped
   at ``pe_max_weight`` (our choice: an onset after silence would otherwise weigh without bound);
6. per-speaker audio (000 Eq. 6): :func:`extract_speaker` sums, per frame, the units kept by the precedence filter
   whose location cue (the azimuth of their strongest spine) is within ``Range_A`` of the speaker.

Only the channels at or above ``locate_min_hz`` (600 Hz) vote in ``A_j`` (our choice, for several talkers): below,
the lobe of a unit's cross-correlation is wider than the talkers' separation (at 300 Hz its half-period, 1.7 ms,
exceeds the head's whole ITD range), so a unit that two talkers share has one lobe between them and the quieter
talker's peak is pulled 5-10 degrees toward the louder one; those units still carry a location cue for Eq. 6.

The frame's curve is ``A_j`` (``frame_curve``); ``curve`` integrates the frames over ``integration_s``, each scaled
so that its maximum becomes ``max^frame_compress`` (0.3; 1 is 000's plain sum, in which a talker 5 dB louder hides
the other one); peaks are picked on ``curve``.

Peak refinement (our addition, for several talkers in a room): a peak found on ``curve`` is moved to the maximum,
within ``refine_range_deg`` (7.5 deg), of ``curve_refine``: the same window sum over the channels at or above
``refine_min_hz`` (2 kHz) alone (``extra["curve_refine"]``). The peak is *found* with all the voting channels
(their sum is what tells a quieter talker from the reverberation), but its *position* is taken where the
correlation lobes are narrow: at 2-5 kHz a lobe of C (Eq. 1) spans 0.2-0.5 ms, less than the ITD difference of
two talkers 25 deg apart, and the ILD picks one spine (Eq. 3), while at 0.6-2 kHz a unit that two talkers, or a
talker and its early reflections from the floor and ceiling (arriving within the 10 ms frame from a smaller
lateral angle), share has a single lobe between them - which pulled a talker's peak 5-9 deg toward the other
talker or the front in the windows that bench_binaural's tuning seeds (5, 7) missed at RT60 0.4-0.6 s. On those
seeds, both talkers found in 0.792 / 0.792 -> 0.833 / 0.896 of the windows at RT60 0.4 / 0.6 s (hold-out seed 11:
0.958 / 0.667 -> 1.0 / 0.792; evaluation seed 23: 0.792 / 0.500 -> 0.833 / 0.583); the one-talker error stays ~1 deg.
Left: windows where a reverberant phantom (often near the front, from the 2.5-5 kHz units whose ILD is ~0 in the
diffuse tail) or a reflection outranks the quieter talker.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import fft as sfft
from scipy.signal import lfilter

from agents.robot.head import sphere
from agents.robot.head.binaural import (AZIMUTH_GRID_DEG, AzimuthFrames, BinauralConfig, RunningSum, find_peaks,
                                        refine_peaks)
from agents.robot.head.gammatone import GammatoneFilterbank, hair_cell

MAX_LAG_S = 1e-3
UPSAMPLE = 8
#: the precedence threshold's automatic control is renewed every this many frames (0.1 s at 10 ms)
PE_UPDATE_FRAMES = 10


@functools.lru_cache(maxsize=8)
def _head_tables(fs_hz: float, n_channels: int, f_low_hz: float, f_high_hz: float, radius_m: float,
                 sound_speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """ITD (s) and ILD (dB) tables (n_channels, 181) of the head model, band-weighted by each gammatone channel.

    For each channel the cross-spectrum ``sum_f |G_i(f)|^2 H_L(f, phi) conj(H_R(f, phi))`` of the two ears gives
    the interaural phase at the band (unwrapped along azimuth from 0), divided by ``2 pi f_i`` for the ITD; the
    ratio of the band powers gives the ILD.
    """
    fb = GammatoneFilterbank(fs_hz, n_channels, f_low_hz, f_high_hz, dtype=np.float64)
    nfft = 1 << int(math.ceil(math.log2(fb.n_taps)))
    g2 = np.abs(np.fft.rfft(fb.kernels, nfft, axis=-1)) ** 2          # (C, F)
    f = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
    keep = f <= min(f_high_hz * 2.0, fs_hz / 2)
    f, g2 = f[keep], g2[:, keep]
    step = max(1, len(f) // 512)
    f, g2 = f[::step], g2[:, ::step]
    hl, hr = sphere.ear_transfer(f[None, :], AZIMUTH_GRID_DEG[:, None], radius_m, math.inf, sound_speed_mps)
    cross = g2 @ (hl * np.conj(hr)).T                                  # (C, 181)
    pl = g2 @ (np.abs(hl) ** 2).T
    pr = g2 @ (np.abs(hr) ** 2).T
    phase = np.angle(cross)
    mid = len(AZIMUTH_GRID_DEG) // 2
    up = np.unwrap(phase[:, mid:], axis=1)
    down = np.unwrap(phase[:, mid::-1], axis=1)[:, ::-1]
    ipd = np.concatenate([down[:, :-1], up], axis=1)
    itd = ipd / (2 * np.pi * fb.centre_hz[:, None])                   # left leads -> positive
    ild = 10 * np.log10(pl / pr)
    return itd, ild


def local_maxima(c: np.ndarray) -> np.ndarray:
    """Boolean mask of the strict interior local maxima along the last axis (plateaus count at their first point)."""
    m = np.zeros(c.shape, dtype=bool)
    m[..., 1:-1] = (c[..., 1:-1] > c[..., :-2]) & (c[..., 1:-1] >= c[..., 2:])
    return m


def gaussian_matrices(sigmas_deg: np.ndarray, n: int) -> np.ndarray:
    """(n_channels, n, n) matrices: row k is a unit-height Gaussian of sigma_i centred at grid point k (Eq. 4)."""
    k = np.arange(n, dtype=float)
    d = k[None, :, None] - k[None, None, :]
    return np.exp(-(d ** 2) / (2.0 * sigmas_deg[:, None, None] ** 2)).astype(np.float32)


def precedence_threshold(weights: np.ndarray, energies: np.ndarray, threshold: float, min_share: float) -> float:
    """000 Eq. 5's threshold with the automatic control: ``threshold``, lowered until the units above it hold at
    least ``min_share`` of the energy. Returns the threshold in effect."""
    w = weights.ravel()
    e = energies.ravel()
    total = e.sum()
    if total <= 0:
        return threshold
    if e[w > threshold].sum() >= min_share * total:
        return threshold
    order = np.argsort(-w)
    cum = np.cumsum(e[order])
    k = int(np.searchsorted(cum, min_share * total))
    k = min(k, len(order) - 1)
    # keep units strictly above the returned value: just below the k-th largest weight
    return float(np.nextafter(w[order[k]], -np.inf))


class BobLocalizer:
    """Seed 000's binaural localizer on a stream of ear signals (see the module docstring)."""

    def __init__(self, cfg: BinauralConfig):
        self.cfg = cfg
        fs = cfg.fs_hz
        self.fb = GammatoneFilterbank(fs, cfg.n_channels, cfg.f_low_hz, cfg.f_high_hz)
        self.T = int(round(cfg.frame_s * fs))
        self.L = int(math.ceil(MAX_LAG_S * fs))
        self.win = np.hanning(self.T + 2)[1:-1].astype(np.float32)
        self.nfft = sfft.next_fast_len(self.T + 2 * self.L, real=True)
        self.itd_s, self.ild_db = _head_tables(fs, cfg.n_channels, cfg.f_low_hz, cfg.f_high_hz, cfg.radius_m,
                                               cfg.sound_speed_mps)
        # fractional index of each (channel, azimuth) in the upsampled correlation (lag -L..L)
        idx = (self.itd_s * fs + self.L) * UPSAMPLE
        n_up = 2 * self.L * UPSAMPLE + 1
        idx = np.clip(idx, 0, n_up - 1.001)
        self._i0 = np.floor(idx).astype(np.intp)
        self._frac = (idx - self._i0).astype(np.float32)
        sig = np.linspace(cfg.sigma_low, cfg.sigma_high, cfg.n_channels)
        self._gauss = gaussian_matrices(sig, len(AZIMUTH_GRID_DEG))
        self._gather_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.spine = self.fb.centre_hz >= cfg.spine_min_hz
        #: first channel of the spine selection (centre frequencies increase, so ``spine`` is its tail)
        self._spine_from = int(np.searchsorted(self.fb.centre_hz, cfg.spine_min_hz))
        #: first channel that votes in A_j (centre frequencies increase)
        self._locate_from = int(np.searchsorted(self.fb.centre_hz, cfg.locate_min_hz))
        self._integrate = RunningSum(int(round(cfg.integration_s / cfg.frame_s)), len(AZIMUTH_GRID_DEG))
        #: first channel of the peak refinement's curve (at least the first voting channel); None: no refinement
        rf = max(self._locate_from, int(np.searchsorted(self.fb.centre_hz, cfg.refine_min_hz)))
        self._refine_from = rf if cfg.refine_min_hz > 0 and cfg.refine_range_deg > 0 and rf < cfg.n_channels \
            else None
        self._integrate_refine = RunningSum(int(round(cfg.integration_s / cfg.frame_s)), len(AZIMUTH_GRID_DEG))
        self.reset()

    def reset(self) -> None:
        self.fb.reset()
        self._integrate.reset()
        self._integrate_refine.reset()
        c = self.cfg.n_channels
        self._rates = np.zeros((2, c, self.L), dtype=np.float32)   # rates not yet framed (history L first)
        self._raw = np.zeros((2, c, self.L), dtype=np.float32)
        self._prev_energy = None
        self._frames_done = 0
        self._pe_hist_w = np.zeros((self.cfg.n_channels, 0), dtype=np.float32)
        self._pe_hist_e = np.zeros((self.cfg.n_channels, 0), dtype=np.float32)
        self._thr = float(self.cfg.pe_threshold)
        self._inh_zi = np.zeros((2, c, 1), dtype=np.float32)

    def _precedence(self, rates: np.ndarray) -> np.ndarray:
        """000 Eq. 1's precedence-processed rates (2, C, n): ``[r - G lowpass(r)]^+`` per ear and channel.

        The inhibition, a one-pole low-pass (time constant ``pe_inhibit_tau_s``) of the ear's own rate, lags an
        onset: the direct sound passes, the reflections and reverberation that follow are held down.
        """
        cfg = self.cfg
        if cfg.pe_inhibit_gain <= 0:
            return rates
        a = math.exp(-1.0 / (cfg.pe_inhibit_tau_s * cfg.fs_hz))
        inh, self._inh_zi = lfilter([1.0 - a], [1.0, -a], rates, axis=-1, zi=self._inh_zi)
        out = inh.astype(np.float32)
        np.multiply(out, np.float32(cfg.pe_inhibit_gain), out=out)
        np.subtract(rates, out, out=out)
        return np.maximum(out, 0.0, out=out)

    # --------------------------------------------------------------------------------------------- the steps
    def _correlogram(self, rates: np.ndarray, n_frames: int):
        """Eq. 1 per unit, warped to azimuth: (C, F, 181) normalised cross-correlation."""
        T, L, M = self.T, self.L, self.T
        starts = np.arange(n_frames) * T
        # l window [L + kT, L + kT + M), r segment [kT, kT + M + 2L) in buffer coordinates
        li = starts[:, None] + L + np.arange(M)[None, :]
        ri = starts[:, None] + np.arange(M + 2 * L)[None, :]
        lraw = rates[0][:, li]                                # (C, F, M)
        rseg = rates[1][:, ri]                                # (C, F, M + 2L)
        # the frame's mean rate is removed, so that the normalised C is a correlation coefficient (the rates'
        # DC would otherwise lift every lag alike and blur the skeleton's maxima)
        lraw = lraw - np.sum(lraw * self.win, -1, keepdims=True) / self.win.sum()
        rseg = rseg - np.mean(rseg, -1, keepdims=True)
        lseg = lraw * self.win
        spec = np.conj(sfft.rfft(lseg, self.nfft, axis=-1)) * sfft.rfft(rseg, self.nfft, axis=-1)
        n_up = self.nfft * UPSAMPLE
        # zero-padded to the upsampled length here, so that the irfft may work in place in the padded copy
        padded = np.zeros(spec.shape[:-1] + (n_up // 2 + 1,), dtype=spec.dtype)
        padded[..., : spec.shape[-1]] = spec
        cc = sfft.irfft(padded, n_up, axis=-1, overwrite_x=True)   # (C, F, n_up); lag 0..2L (tau -L..L) first
        # normalisation (Cauchy-Schwarz): sqrt(sum l^2 win * sum r^2 win) over the frame
        el = np.sum(lseg * lraw, axis=-1)
        rc = rseg[..., L:L + M]
        er = np.sum(rc * rc * self.win, axis=-1)
        norm = np.sqrt(el * er) + 1e-12
        # linear interpolation at each (channel, azimuth)'s lag, gathered from the flat irfft output; the
        # irfft's 1 / n_up scale is undone by UPSAMPLE (a power of two: exact, so it is folded into the norm)
        idx, idx1 = self._gather_index(n_frames, n_up)
        flat = cc.reshape(-1)
        a = np.take(flat, idx, mode="clip")        # the indices are in range by construction: no bounds checks
        b = np.take(flat, idx1, mode="clip")
        f = self._frac[:, None, :]
        return (a * (1 - f) + b * f) / (norm[..., None] / np.float32(UPSAMPLE)), el + er

    def _gather_index(self, n_frames: int, n_up: int) -> tuple[np.ndarray, np.ndarray]:
        """Flat indices (C, F, 181) of lags ``_i0`` and ``_i0 + 1`` of each unit in an irfft output (C, F, n_up),
        cached per F."""
        key = (n_frames, n_up)
        idx = self._gather_cache.get(key)
        if idx is None:
            c = self.cfg.n_channels
            rows = (np.arange(c)[:, None] * n_frames + np.arange(n_frames)[None, :]) * n_up     # (C, F)
            i0 = rows[..., None] + self._i0[:, None, :]
            idx = (i0, i0 + 1)
            self._gather_cache = {key: idx}   # one block size at a time is the normal use
        return idx

    def process(self, left: np.ndarray, right: np.ndarray) -> AzimuthFrames:
        """Localize one block (``left``, ``right``: (n,) at ``fs_hz``); frames complete 1 ms after their end."""
        left = np.asarray(left, dtype=np.float32)
        right = np.asarray(right, dtype=np.float32)
        if left.ndim != 1 or left.shape != right.shape:
            raise ValueError(f"left/right: expected two 1-D blocks of one length, got {left.shape}, {right.shape}")
        if not (np.isfinite(left).all() and np.isfinite(right).all()):
            raise ValueError("left/right: samples must be finite")
        cfg = self.cfg
        T, L = self.T, self.L
        raw_new = self.fb.process(np.stack([left, right]))              # (2, C, n)
        self._raw = np.concatenate([self._raw, raw_new], axis=-1)
        self._rates = np.concatenate([self._rates, self._precedence(hair_cell(raw_new))], axis=-1)
        n_frames = max(0, (self._rates.shape[-1] - 2 * L - T) // T + 1)
        grid = AZIMUTH_GRID_DEG
        if n_frames == 0:
            empty = np.zeros((0, len(grid)))
            return AzimuthFrames(grid, np.zeros(0), empty, empty.copy(), [], {})
        C, e_rates = self._correlogram(self._rates, n_frames)          # (Ch, F, 181), (Ch, F)
        # unit energies of the raw filter outputs over each frame (Eq. 3 and the precedence weights)
        seg = self._raw[..., L:L + n_frames * T].reshape(2, cfg.n_channels, n_frames, T)
        e_lr = np.einsum("sctk,k->sct", seg ** 2, self.win)            # (2, Ch, F)
        energy = e_lr.sum(axis=0)                                      # (Ch, F)
        unit_signal = seg.sum(axis=0) * 0.5                            # (Ch, F, T) mid signal of the unit
        # Eq. 3: ILD per unit and the azimuth it points to, per channel table
        ild = 10 * np.log10((e_lr[0] + 1e-20) / (e_lr[1] + 1e-20))     # (Ch, F)
        peaks = local_maxima(C) & (C > 0)
        # spine selection: above spine_min_hz (channels sp.. on) keep only the maximum nearest the ILD's azimuth
        sp = self._spine_from
        ild_az_idx = np.argmin(np.abs(self.ild_db[sp:, None, :] - ild[sp:, :, None]), axis=-1)   # (Ch - sp, F)
        k = np.arange(len(grid), dtype=np.int32)
        dist = np.where(peaks[sp:], np.abs(k[None, None, :] - ild_az_idx[..., None].astype(np.int32)),
                        np.int32(10 ** 6))
        nearest = np.argmin(dist, axis=-1)
        spine_mask = np.zeros_like(peaks[sp:])
        np.put_along_axis(spine_mask, nearest[..., None], True, axis=-1)
        peaks[sp:] &= spine_mask
        # location cue of each unit (Eq. 6): its strongest kept spine
        cq = np.where(peaks, C, -np.inf)
        loc_idx = np.argmax(cq, axis=-1)
        has_peak = peaks.any(axis=-1)
        unit_loc = np.where(has_peak, grid[loc_idx], np.nan)
        # Eq. 4: Q keeps the maxima weighted by the unit's energy; S = Q * Gaussian(sigma_i)
        q_energy = e_rates if cfg.skeleton_energy == "precedence" else energy
        lo = self._locate_from                     # only the channels that vote in A_j need Q
        Q = np.where(peaks[lo:], C[lo:], 0.0).astype(np.float32) * q_energy[lo:, :, None]
        # Eq. 5: precedence weights and the automatic threshold
        prev = self._prev_energy
        e_prev = np.concatenate([(prev if prev is not None else energy[:, :1]), energy[:, :-1]], axis=1) \
            if n_frames > 1 else (prev if prev is not None else energy[:, :1])
        w = energy / (e_prev + 1e-12 * (energy.mean() + 1e-30))
        # the automatic control looks at the past pe_horizon_s of units, not at this block alone (a block of
        # reverberant decay has no onsets, and 25 % of *its* energy would let the tail in); the threshold is
        # renewed every PE_UPDATE_FRAMES frames from the frames before, so blocks of any size give the same result
        thr = np.empty(n_frames, dtype=np.float32)
        keep_n = max(1, int(round(cfg.pe_horizon_s / cfg.frame_s)))
        j = 0
        while j < n_frames:
            g = self._frames_done + j
            if g % PE_UPDATE_FRAMES == 0 and self._pe_hist_w.shape[1] > 0:
                self._thr = precedence_threshold(self._pe_hist_w, self._pe_hist_e, cfg.pe_threshold,
                                                 cfg.pe_min_energy)
            end = min(n_frames, j + PE_UPDATE_FRAMES - g % PE_UPDATE_FRAMES)
            thr[j:end] = self._thr
            self._pe_hist_w = np.concatenate([self._pe_hist_w, w[:, j:end].astype(np.float32)], axis=1)[:, -keep_n:]
            self._pe_hist_e = np.concatenate([self._pe_hist_e, energy[:, j:end].astype(np.float32)],
                                             axis=1)[:, -keep_n:]
            j = end
        kept = (w > thr[None, :]) & has_peak
        weight = np.where(kept, np.minimum(w, cfg.pe_max_weight), 0.0).astype(np.float32)
        # A_j = sum_i w_ij S_ij = sum_i (w_ij Q_ij) @ G_i, over the channels at or above locate_min_hz
        qw = Q * weight[lo:, :, None]
        rf = self._refine_from
        if rf is None:
            frame_curve = np.einsum("cfk,ckm->fm", qw, self._gauss[lo:], optimize=True).astype(float)
        else:   # the same sum in two parts: the channels below refine_min_hz and those at or above (refinement)
            high = np.einsum("cfk,ckm->fm", qw[rf - lo:], self._gauss[rf:], optimize=True).astype(float)
            frame_curve = np.einsum("cfk,ckm->fm", qw[:rf - lo], self._gauss[lo:rf], optimize=True) + high
        # several talkers: each frame's A_j enters the window's sum with its maximum compressed to
        # max^frame_compress, so that the frames of a quieter talker are not drowned by the louder one's
        scale = 1.0
        if cfg.frame_compress < 1.0:
            top = frame_curve.max(axis=1, keepdims=True)
            scale = np.where(top > 0, np.maximum(top, 1e-300) ** (cfg.frame_compress - 1.0), 0.0)
        curve = self._integrate(frame_curve * scale)
        times = (self._frames_done + np.arange(n_frames)) * T / cfg.fs_hz + 0.5 * T / cfg.fs_hz
        self._frames_done += n_frames
        self._prev_energy = energy[:, -1:]
        used = n_frames * T
        self._rates = self._rates[..., used:]
        self._raw = self._raw[..., used:]
        sep = cfg.peak_min_separation_deg
        pk = [find_peaks(c, cfg.max_peaks, cfg.peak_min_rel, min_separation_deg=sep) for c in curve]
        extra = {}
        if rf is not None:
            # the peaks' positions from the high channels' window curve (module docstring: peak refinement)
            curve_refine = self._integrate_refine(high * scale)
            pk = [refine_peaks(p, c, cfg.refine_range_deg) for p, c in zip(pk, curve_refine)]
            extra["curve_refine"] = curve_refine
        extra |= {"unit_loc_deg": unit_loc, "unit_energy": energy, "unit_kept": kept, "unit_weight": weight,
                 "unit_signal": unit_signal, "pe_threshold": thr, "ild_db": ild,
                 "centre_hz": self.fb.centre_hz}
        return AzimuthFrames(grid, times, curve, frame_curve, pk, extra)


def extract_speaker(frames: AzimuthFrames, azimuth_deg: float, range_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """000 Eq. 6: the audio of the speaker at ``azimuth_deg`` (the video's location), per frame.

    ``Audio_sp(j) = sum_i u_ij`` over the units kept by the precedence filter (``w_ij > Thres_PE``) whose location
    cue is within ``range_deg`` (``Range_A``) of the speaker. Returns ``(power, signal)``: the summed unit energies
    (n_frames,) and the summed unit signals (n_frames * T,) (mid of the two ears' filter outputs).
    """
    ex = frames.extra
    if "unit_loc_deg" not in ex:
        raise ValueError("frames: not from the seed 000 localizer (no per-unit location cues)")
    loc = ex["unit_loc_deg"]
    with np.errstate(invalid="ignore"):
        chosen = ex["unit_kept"] & (np.abs(loc - azimuth_deg) < range_deg)
    power = np.sum(np.where(chosen, ex["unit_energy"], 0.0), axis=0)
    sig = np.sum(np.where(chosen[..., None], ex["unit_signal"], 0.0), axis=0).reshape(-1)
    return power, sig
