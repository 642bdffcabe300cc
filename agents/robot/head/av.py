"""Audio-visual fusion in two stages (issue 23, item 5; seed 000, Section III).

Stage 1, speaker activity (000 Algorithm I, Eq. 7): per face, the audio power extracted for that face's direction
(000 Eq. 6, ``binaural_bob.extract_speaker``) and the dark-pixel measure of its mouth (``faces.py``) are cut into
segments (0.5 s); the video is interpolated onto the audio frames; the segment is active when the maximum of their
cross-correlation over small lags exceeds ``threshold``. The cross-correlation is normalised (a correlation
coefficient, so one threshold serves faces at any distance) and the "location-adaptive threshold ... based on the
audio power and video data" that the paper mentions is two gates: a segment whose extracted audio is more than
``audio_floor_db`` below the loudest face's, or whose mouth does not move (std of the dark fraction below
``mouth_min_std``), is inactive. A false lip movement fails the first gate or the correlation (its direction
carries only the others' leakage, which follows their mouths, not its own); a still face fails the second.
Seed 000 reports that its failures are false lip movements close to active speakers, whose extracted audio is
reverberant leakage that can correlate with the silent mouth by chance; our addition (``exclusive``): a segment
is active only when the face's audio correlates better with its own mouth than with any other moving mouth in
view (the leakage follows the speaker's mouth). And a 0.5 s segment holds only a syllable or two, so two
unrelated syllable trains can correlate by chance: the decision stays per segment, but the cross-correlation
spans the segment with ``context_s`` on each side (first 0.5 s, now 1.5 s: see below). With these two, on simulated rooms (RT60 0.3-0.6 s,
seed 000's localizer and Eq. 6 extraction) every false-lip segment was rejected and every speaking one kept;
the defaults were first chosen on those runs (``threshold`` 0.5: the false lips' scores stayed below it, single
talkers' above 0.8, two close talkers' in a reverberant room down to 0.55); on issue 23's benchmark scenes
(seeds 5 and 7, RT60 0.2-0.6 s, talkers 12-40 deg apart) false lips beside two talkers reached 0.50-0.67 and
the exclusive test vetoed real talkers by 0.05-0.1, hence ``threshold`` 0.55 and ``exclusive_margin`` 0.1; the
quieter of two talkers was often still speaking 10-13 dB below the louder one's extraction, hence
``audio_floor_db`` 13, and the extracted power enters the correlation in dB floored ``range_db`` 20 dB below its
mean (30 let low-level leakage shape the correlation; seeds 5, 7 and 9).

The same idea the other way round, for leakage from a direction whose mouth the camera cannot check (issue 23's
benchmark, seeds 5 and 7: a false lip movement beside an occluded talker scored 0.51-0.72 on its own leaked
audio): a face whose MOUTH follows the audio of a louder direction about as well as its own audio (``source_*``:
an audio peak of the recording more than ``source_sep_deg`` from every face, its extracted power more than
``source_db`` above the face's, its correlation with the face's mouth above the face's score plus
``source_margin``; ``louder_*``: the same with another face's audio, that face still active) is judged silent:
its direction only carries that louder direction's reverberant copy. A face judged silent by these tests leaks
nothing, so it no longer vetoes its neighbours in the ``exclusive`` test (``exclusive_active_only``).

Which face is "louder" (the ``louder_*`` test): with the localizer's curve given (``audio_curve``, 000 Eq. 5
per frame), the curve summed over the segment at the face's direction (its maximum within ``curve_half_deg``),
not the Eq. 6 power. Eq. 6 sums the kept units within Range_A (8 deg) of a face; in a
reverberant room many kept units are diffuse and spread over all directions, so a false lip movement between
two talkers 12-18 deg away gathers both talkers' reverberant units: on issue 23's benchmark (seed 11, RT60
0.6 s) its Eq. 6 power was 1.5 and 2.9 dB above the louder talker's in two segments while the Eq. 5 curve there was
9-10 dB below the louder talker's; the power-ordered ``louder`` test then took the false lip as the louder face
and judged the real talkers beside it to be its leakage. The curve's precedence-weighted skeleton peaks at
the sources, which is what "louder direction" means for leakage. The unseen-source test (``source_*``) still
compares Eq. 6 powers: with the curve there, one false-lip segment of the tuning seeds (seed 5, RT60 0.6 s,
beside an occluded talker, a segment whose reverberant curve peaked 3 deg from the false lip) turned from
silent to active and none was fixed; with the power it stays silent, by a 0.1 dB margin (a coin flip, not a
reason: the Eq. 6 power is simply what that test was tuned with).

Own voice (``own_voice_min``, the physically direct form of the leakage tests): a face's audio is its own
voice only if it still follows its mouth once the audio of the louder active faces (by the curve when given)
is regressed out: the partial correlation (:func:`partial_xcorr`) of the face's power with its mouth given the
louder faces' powers must reach ``own_voice_min`` (0.4). A quiet talker's extraction is its own speech plus the
louder talker's leakage, and its own part survives the regression; a false lip movement's is only that
leakage, which the regression removes however well it happened to follow the silent mouth. On the tuning
seeds (context 1.5 s) it changed one segment: seed 13, RT60 0.2 s, a false lip beside one talker whose mouth
had moved like the talker's at the scene's start (0.63 correlation with its leaked audio, 0.58 for the
talker's audio, so neither the louder nor the exclusive test caught it) - judged silent; 0.3 left it active,
0.5 silenced quiet talkers at RT60 0.6 s (seeds 7 and 11).

The context (``context_s``, 1.5 s on each side, so 3.5 s of audio and video for a 0.5 s decision): a window of
1.5 s holds only 5-8 syllables, and two unrelated mouths (a false lip movement and a talker's) then correlated
by chance up to 0.9 on issue 23's benchmark (seed 11, RT60 0.6 s), and a real quiet talker's own audio followed
a louder talker's mouth 0.1-0.2 better than its own (the ``exclusive`` veto). The benchmark's 2-talker + false
lip activity with context 0.5 / 1.0 / 1.5 s (RT60 0.2 / 0.4 / 0.6 s, 6 scenes each, curve levels on): seed 5
0.992 0.984 0.952 / 0.992 0.992 0.984 / 0.992 0.992 0.992; seed 7 0.992 0.968 0.960 / 0.992 1.000 0.984 /
0.992 1.000 0.992; seed 11 0.992 0.960 0.944 / 0.992 0.992 0.952 / 0.992 0.992 0.976 (tuned on seeds 5, 7,
11, 13, never on the evaluation seed 23). The decision stays per segment (its own audio gate, mouth gate and
the live head decides its newest segment with the past context only); what the longer context can cost is a
segment beside a change (a talker who starts or stops) judged partly on audio and video of the other state.

Stage 2, integration (000 Algorithm II, Eq. 8-10): the video curve is 0.5 where nothing is known and, around each
active face seen in view, ``V(phi) = 0.5 + (p - 0.5) Gau(phi; phi_0, sigma)`` (Eq. 9) with ``p`` the activity
probability from stage 1 (``p_active`` = 0.99) and ``sigma`` half the audio's maximum error; an inactive face
leaves V at 0.5 as Eq. 8 says (``inactive_dip``: our option to give it ``1 - p_active`` instead, which removes
audio peaks at silent faces but also lets a false face detection hide a speaker); ``F(phi) = A(phi) V(phi)`` (Eq. 10), median-filtered; peaks below ``min_rel`` of the highest
are removed; the remaining peaks are the speakers. "The location of each active speaker in view can be used as the
final localization result" (000 III-B): a peak within ``2 sigma`` of an active face is reported at that face's
azimuth (video accuracy, < 1 degree); a peak with no face (occluded, out of view) keeps its audio azimuth, which
with a flat ``V`` is exactly the audio-only peak. An active face that no peak claimed is reported at its azimuth
too, as the paper says, unless F there is under ``face_min_rel`` (0.1 %, 30 dB) of F's top, i.e. no audio
arrives from it at all: with two talkers the quieter one's audio peak is often under the louder one's skirt or
below the ``min_rel`` floor (issue 23's benchmark: this was 4-6 degrees of the 2-talker audio-visual error; a
1 % floor still lost talkers whose segment curve is dominated by the other's louder frames), while stage 1 has
already found that face's own extracted audio following its mouth and above its audio gate.

Azimuths: degrees relative to the head, positive LEFT, on the 181-point grid -90..90 of the localizers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import median_filter

AZIMUTH_GRID_DEG = np.arange(-90.0, 91.0)


# ---------------------------------------------------------------------------------------------------------------
# stage 1: speaker activity (Algorithm I)
# ---------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ActivityConfig:
    """Algorithm I's parameters: ``segment_s`` (0.5 s in seed 000), ``max_lag_s`` of the cross-correlation,
    ``threshold`` on its maximum (Eq. 7), the gates ``audio_floor_db`` and ``mouth_min_std`` (dark fraction, or
    count when counts are given), ``smooth_s`` the moving average of the audio power (one video frame: the video
    cannot resolve faster changes), ``range_db`` the level range of the audio power in dB (below the loudest
    face's mean power) and ``exclusive``: a face's audio that follows another face's moving mouth better than
    its own (by more than ``exclusive_margin``) is that face's leakage, not speech, and ``context_s`` of audio
    and video on each side of a segment enter its cross-correlation (both our additions, see the module
    docstring). The leakage tests (module docstring; None for ``louder_margin`` turns that one off):
    ``source_sep_deg`` (deg), ``source_db``, ``louder_db`` (dB a direction must be louder than the face),
    ``source_margin``, ``louder_margin`` (added to the face's score), ``exclusive_active_only``; with an audio curve
    given, ``curve_half_deg`` (deg): a direction's level is the curve's maximum within that many degrees of it;
    ``own_voice_min``: the partial correlation a face's audio must keep with its mouth once the louder active
    faces' audio is regressed out (None: that test off; module docstring)."""

    segment_s: float = 0.5
    max_lag_s: float = 0.08
    threshold: float = 0.55
    audio_floor_db: float = 13.0
    mouth_min_std: float = 0.004
    smooth_s: float = 0.04
    range_db: float = 20.0
    exclusive: bool = True
    exclusive_margin: float = 0.1
    context_s: float = 1.5
    source_sep_deg: float = 10.0
    source_margin: float = -0.1
    louder_margin: float | None = 0.0
    louder_db: float = 0.0
    source_db: float = 0.0
    exclusive_active_only: bool = True
    curve_half_deg: int = 2
    own_voice_min: float | None = 0.4

    def __post_init__(self):
        if not 0.1 <= self.segment_s <= 5.0:
            raise ValueError(f"segment_s: must be within 0.1..5 s, got {self.segment_s}")
        if not 0.0 <= self.max_lag_s <= self.segment_s / 2:
            raise ValueError(f"max_lag_s: must be within 0..segment_s/2, got {self.max_lag_s}")
        if not -1.0 < self.threshold < 1.0:
            raise ValueError(f"threshold: must be within -1..1, got {self.threshold}")
        if not 0.0 < self.audio_floor_db <= 60.0:
            raise ValueError(f"audio_floor_db: must be within 0..60 dB, got {self.audio_floor_db}")


@dataclass
class Activity:
    """Algorithm I's result for one face: per segment its start ``seg_start_s`` (S,), the cross-correlation
    maximum ``score`` (S,) (nan where a gate decided or the face was missing), ``active`` (S,) bool and
    ``valid`` (S,) (False where the face was not seen, then ``active`` is False)."""

    seg_start_s: np.ndarray
    score: np.ndarray
    active: np.ndarray
    valid: np.ndarray
    audio_db: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def active_at(self, t_s: float) -> bool:
        """Whether the segment holding ``t_s`` is active."""
        i = int(np.searchsorted(self.seg_start_s, t_s, side="right")) - 1
        return bool(0 <= i < len(self.active) and self.active[i])


def max_xcorr(a: np.ndarray, v: np.ndarray, max_lag: int) -> float:
    """Maximum over lags ``|l| <= max_lag`` of the normalised cross-correlation of ``a`` and ``v`` (000 Algorithm
    I step 3, ``xcorr(A_seg, V_seg)``, each centred and scaled to unit norm; video lagging audio or leading)."""
    a = np.asarray(a, float) - np.mean(a)
    v = np.asarray(v, float) - np.mean(v)
    na, nv = np.linalg.norm(a), np.linalg.norm(v)
    if na == 0 or nv == 0:
        return 0.0
    best = -1.0
    n = len(a)
    for lag in range(-max_lag, max_lag + 1):
        if lag >= 0:
            c = float(np.dot(a[lag:], v[: n - lag]))
        else:
            c = float(np.dot(a[: n + lag], v[-lag:]))
        best = max(best, c / (na * nv))
    return best


def partial_xcorr(a: np.ndarray, v: np.ndarray, controls: list[np.ndarray], max_lag: int) -> float:
    """Maximum over lags ``|l| <= max_lag`` of the partial correlation of ``a`` and ``v`` given ``controls`` (each
    aligned with ``a``): with the covariance matrix of (a, v, controls) over the lag's overlap split into the
    (a, v) block ``S_av``, the cross block ``S_ac`` and the controls' ``S_cc``, ``S = S_av - S_ac S_cc^-1 S_ca``
    (the covariance of both least-squares residuals on the controls) and ``rho = S_01 / sqrt(S_00 S_11)``; with
    one control that is ``(r_av - r_ac r_vc) / sqrt((1 - r_ac^2) (1 - r_vc^2))``. The lag as in
    :func:`max_xcorr` (000 Algorithm I step 3's ``xcorr`` with the controls' part taken out); a lag whose
    residual vanishes counts 0. All lags at once from running sums."""
    a = np.asarray(a, dtype=float)
    v = np.asarray(v, dtype=float)
    n = len(a)
    x = np.vstack([a] + [np.asarray(c, dtype=float) for c in controls])  # (1 + m, n), on a's time
    k = x.shape[0]
    cx = np.concatenate([np.zeros((k, 1)), np.cumsum(x, axis=1)], axis=1)
    cxx = np.concatenate([np.zeros((k, k, 1)), np.cumsum(x[:, None, :] * x[None, :, :], axis=2)], axis=2)
    cv = np.concatenate([[0.0], np.cumsum(v)])
    cvv = np.concatenate([[0.0], np.cumsum(v * v)])
    lags = np.arange(-max_lag, max_lag + 1)
    lo, hi = np.maximum(0, lags), np.minimum(n, n + lags)  # a[i] pairs v[i - lag], i in [lo, hi)
    cnt = (hi - lo).astype(float)
    sx = (cx[:, hi] - cx[:, lo]).T / cnt[:, None]  # means (L, k)
    sxx = np.moveaxis(cxx[:, :, hi] - cxx[:, :, lo], 2, 0) / cnt[:, None, None]
    sv = (cv[hi - lags] - cv[lo - lags]) / cnt
    svv = (cvv[hi - lags] - cvv[lo - lags]) / cnt
    sxv = np.array([x[:, i0:i1] @ v[i0 - g:i1 - g] for g, i0, i1 in zip(lags, lo, hi)]) / cnt[:, None]
    cov_xx = sxx - sx[:, :, None] * sx[:, None, :]
    cov_xv = sxv - sx * sv[:, None]
    var_v = svv - sv ** 2
    s = np.empty((len(lags), 2, 2))
    s[:, 0, 0], s[:, 1, 1] = cov_xx[:, 0, 0], var_v
    s[:, 0, 1] = s[:, 1, 0] = cov_xv[:, 0]
    if k > 1:
        b = np.stack([cov_xx[:, 0, 1:], cov_xv[:, 1:]], axis=1)  # (L, 2, m)
        s = s - b @ np.linalg.solve(cov_xx[:, 1:, 1:] + 1e-12 * np.eye(k - 1), np.swapaxes(b, 1, 2))
    den = np.sqrt(np.maximum(s[:, 0, 0], 0.0) * np.maximum(s[:, 1, 1], 0.0))
    ok = den > 1e-9 * np.sqrt(np.abs(cov_xx[:, 0, 0] * var_v)) + 1e-300
    return float(np.max(np.where(ok, s[:, 0, 1] / np.where(ok, den, 1.0), 0.0)))


def curve_levels_db(audio_curve: np.ndarray, azimuth_deg: float, per_seg: int, n_seg: int, half_deg: int,
                    grid_deg: np.ndarray = AZIMUTH_GRID_DEG) -> np.ndarray:
    """The level (dB, arbitrary reference) of the direction ``azimuth_deg`` per segment of ``per_seg`` frames: the
    maximum within ``half_deg`` of it of the audio curve ``audio_curve`` (F, 181) (000 Eq. 5 per frame) summed over
    the segment's frames (000 Algorithm II step 1 sums the curve the same way)."""
    c = np.asarray(audio_curve, dtype=float)[: n_seg * per_seg].reshape(n_seg, per_seg, -1).sum(axis=1)
    near = np.abs(grid_deg - float(azimuth_deg)) <= half_deg + 1e-9
    if not np.any(near):
        near = np.abs(grid_deg - float(azimuth_deg)) == np.min(np.abs(grid_deg - float(azimuth_deg)))
    return 10.0 * np.log10(c[:, near].max(axis=1) + 1e-30)


def speaker_activity(audio_times_s, audio_power: dict, video_times_s, mouth_dark: dict,
                     cfg: ActivityConfig = ActivityConfig(), face_azimuth_deg: dict | None = None,
                     source_power: dict | None = None, audio_curve: np.ndarray | None = None) -> dict:
    """000 Algorithm I for every face: ``audio_power[face]`` (F,) extracted power per audio frame at
    ``audio_times_s`` (F,) s (Eq. 6), ``mouth_dark[face]`` (N,) the mouth's dark-pixel fraction (or count) per
    video frame at ``video_times_s`` (N,) s, NaN where the face was not seen. Returns ``{face: Activity}``.
    With ``face_azimuth_deg`` ``{face: deg}`` and ``source_power`` ``{azimuth_deg: (F,)}`` (Eq. 6 power toward
    the audio curve's peaks) the unseen-source leakage test runs (module docstring). With ``audio_curve`` (F, 181)
    (000 Eq. 5 per audio frame, on :data:`AZIMUTH_GRID_DEG`) and ``face_azimuth_deg``, the louder-face leakage test
    judges which face is louder on that curve (:func:`curve_levels_db`, module docstring), not on the Eq. 6 power.

    Segments follow the audio frames from the first one; a face's segment is invalid when it was seen in less
    than half of its video frames."""
    ta = np.asarray(audio_times_s, dtype=float)
    tv = np.asarray(video_times_s, dtype=float)
    if ta.ndim != 1 or len(ta) < 2 or not np.all(np.diff(ta) > 0):
        raise ValueError("audio_times_s: increasing times expected (at least 2)")
    if tv.ndim != 1 or len(tv) < 2 or not np.all(np.diff(tv) > 0):
        raise ValueError("video_times_s: increasing times expected (at least 2)")
    if set(audio_power) != set(mouth_dark):
        raise ValueError(f"audio_power/mouth_dark: the same faces expected, got {sorted(audio_power)} and "
                         f"{sorted(mouth_dark)}")
    dt = float(np.median(np.diff(ta)))
    per_seg = max(2, int(round(cfg.segment_s / dt)))
    n_seg = len(ta) // per_seg
    max_lag = int(round(cfg.max_lag_s / dt))
    starts = ta[: n_seg * per_seg: per_seg] - dt / 2.0 if n_seg else np.zeros(0)
    # segment audio levels of every face, for the audio gate (relative to the loudest face in that segment)
    levels = {}
    for k, p in audio_power.items():
        p = np.asarray(p, dtype=float)
        if p.shape != ta.shape or not np.all(np.isfinite(p)) or np.any(p < 0):
            raise ValueError(f"audio_power[{k}]: {ta.shape} finite powers >= 0 expected, got {p.shape}")
        levels[k] = 10 * np.log10(p[: n_seg * per_seg].reshape(n_seg, per_seg).mean(axis=1) + 1e-30)
    loudest = np.max(np.stack(list(levels.values())), axis=0) if levels else np.zeros(n_seg)
    # the levels the leakage tests compare: the Eq. 5 curve at each direction when given (module docstring)
    louder_lv = levels
    if audio_curve is not None and face_azimuth_deg:
        audio_curve = np.asarray(audio_curve, dtype=float)
        if audio_curve.shape != (len(ta), len(AZIMUTH_GRID_DEG)) or not np.all(np.isfinite(audio_curve)):
            raise ValueError(f"audio_curve: ({len(ta)}, {len(AZIMUTH_GRID_DEG)}) finite values expected, got "
                             f"{audio_curve.shape}")
        if set(face_azimuth_deg) != set(audio_power):
            raise ValueError("face_azimuth_deg: the faces of audio_power expected")
        louder_lv = {k: curve_levels_db(audio_curve, face_azimuth_deg[k], per_seg, n_seg, cfg.curve_half_deg)
                     for k in audio_power}
    ref = max((float(np.mean(p)) for p in audio_power.values()), default=1.0) + 1e-30
    width = max(1, int(round(cfg.smooth_s / dt)))
    ctx = int(round(cfg.context_s / dt))

    def window(s: int) -> slice:  # the segment and its context on both sides
        return slice(max(0, s * per_seg - ctx), min(len(ta), (s + 1) * per_seg + ctx))

    out = {}
    prepared = {}
    for k, p in audio_power.items():
        p = np.convolve(np.asarray(p, dtype=float), np.ones(width) / width, mode="same")
        p = 10.0 * np.log10(np.maximum(p, ref * 10.0 ** (-cfg.range_db / 10.0)))  # dB, range_db below the mean
        v = np.asarray(mouth_dark[k], dtype=float)
        if v.shape != tv.shape:
            raise ValueError(f"mouth_dark[{k}]: {tv.shape} values expected, got {v.shape}")
        seen = np.isfinite(v)
        v_on_audio = np.interp(ta, tv[seen], v[seen]) if seen.sum() >= 2 else np.full(ta.shape, np.nan)
        seen_on_audio = np.interp(ta, tv, seen.astype(float)) > 0.5
        score = np.full(n_seg, np.nan)
        active = np.zeros(n_seg, bool)
        valid = np.zeros(n_seg, bool)
        for s in range(n_seg):
            sl = slice(s * per_seg, (s + 1) * per_seg)
            valid[s] = seen_on_audio[sl].mean() >= 0.5
            if not valid[s]:
                continue
            if levels[k][s] < loudest[s] - cfg.audio_floor_db or np.std(v_on_audio[sl]) < cfg.mouth_min_std:
                continue
            cw = window(s)
            score[s] = max_xcorr(p[cw], v_on_audio[cw], max_lag)
            active[s] = score[s] > cfg.threshold  # Eq. 7
        out[k] = Activity(starts, score, active, valid, levels[k])
        prepared[k] = (p, v_on_audio)
    if cfg.own_voice_min is not None:
        speaking = {k: a.active.copy() for k, a in out.items()}
        for k, act in out.items():
            for s in np.flatnonzero(act.active):
                louder = [j for j in out if j != k and speaking[j][s] and louder_lv[j][s] > louder_lv[k][s]]
                if not louder:
                    continue
                cw = window(s)
                own = partial_xcorr(prepared[k][0][cw], prepared[k][1][cw], [prepared[j][0][cw] for j in louder],
                                    max_lag)
                if own < cfg.own_voice_min:
                    act.active[s] = False
    if source_power and face_azimuth_deg:
        src = {}
        for az, sp in source_power.items():
            sp = np.asarray(sp, dtype=float)
            if sp.shape != ta.shape or not np.all(np.isfinite(sp)) or np.any(sp < 0):
                raise ValueError(f"source_power[{az}]: {ta.shape} finite powers >= 0 expected, got {sp.shape}")
            sp = np.convolve(sp, np.ones(width) / width, mode="same")
            src[float(az)] = (10.0 * np.log10(np.maximum(sp, ref * 10.0 ** (-cfg.range_db / 10.0))),
                              10 * np.log10(np.asarray(source_power[az], float)[: n_seg * per_seg]
                                            .reshape(n_seg, per_seg).mean(axis=1) + 1e-30))
        for k, act in out.items():
            far = [q for az, q in src.items()
                   if all(abs(az - float(fa)) > cfg.source_sep_deg for fa in face_azimuth_deg.values())]
            for s in np.flatnonzero(act.active):
                cw = window(s)
                v_k = prepared[k][1][cw]
                if any(lev[s] > levels[k][s] + cfg.source_db and
                       max_xcorr(q[cw], v_k, max_lag) > act.score[s] + cfg.source_margin for q, lev in far):
                    act.active[s] = False
    if cfg.exclusive:
        speaking = {k: a.active.copy() for k, a in out.items()}  # a face judged silent above leaks nothing
        for k, act in out.items():
            for s in np.flatnonzero(act.active):
                cw = window(s)
                a_seg = prepared[k][0][cw]
                for j, other in out.items():
                    v_j = prepared[j][1][cw]
                    if j == k or not other.valid[s] or not np.all(np.isfinite(v_j)) or np.std(v_j) < cfg.mouth_min_std:
                        continue
                    if cfg.exclusive_active_only and not speaking[j][s]:
                        continue
                    if max_xcorr(a_seg, v_j, max_lag) > act.score[s] + cfg.exclusive_margin:
                        act.active[s] = False
                        break
    if cfg.louder_margin is not None:
        speaking = {k: a.active.copy() for k, a in out.items()}  # a face judged silent above leaks nothing
        for k, act in out.items():
            for s in np.flatnonzero(act.active):
                cw = window(s)
                v_k = prepared[k][1][cw]
                for j in out:
                    if j != k and speaking[j][s] and louder_lv[j][s] > louder_lv[k][s] + cfg.louder_db and \
                            max_xcorr(prepared[j][0][cw], v_k, max_lag) > act.score[s] + cfg.louder_margin:
                        act.active[s] = False
                        break
    return out


# ---------------------------------------------------------------------------------------------------------------
# stage 2: integration (Algorithm II)
# ---------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FaceInView:
    """A face for stage 2: ``azimuth_deg`` from the video, ``active`` from stage 1 (None: unknown, V stays 0.5)."""

    id: str
    azimuth_deg: float
    active: bool | None


@dataclass(frozen=True)
class FusedSpeaker:
    """A speaker found by Algorithm II: ``azimuth_deg`` (the face's when ``face_id`` is set, else the fused
    curve's peak), ``peak_deg`` the peak of F, ``strength`` F there, ``face_id`` or None (audio only)."""

    azimuth_deg: float
    peak_deg: float
    strength: float
    face_id: str | None


@dataclass
class Fusion:
    """Algorithm II's curves on :data:`AZIMUTH_GRID_DEG`: ``video`` V (Eq. 9), ``fused`` F (Eq. 10, median
    filtered), and the ``speakers``, strongest first."""

    video: np.ndarray
    fused: np.ndarray
    speakers: list[FusedSpeaker]


def video_curve(faces: list[FaceInView], sigma_deg: float, p_active: float = 0.99, inactive_dip: bool = False,
                grid_deg: np.ndarray = AZIMUTH_GRID_DEG) -> np.ndarray:
    """000 Eq. 8-9: ``V(phi) = 0.5 + sum_k (p_k - 0.5) exp(-(phi - phi_k)^2 / (2 sigma^2))``, clipped to 0..1;
    ``p_k = p_active`` for an active face; an inactive face has no effect (Eq. 8: 0.5 "otherwise"), or with
    ``inactive_dip`` ``p_k = 1 - p_active``; a face of unknown activity (None) has no effect."""
    if not sigma_deg > 0:
        raise ValueError(f"sigma_deg: must be > 0, got {sigma_deg}")
    if not 0.5 < p_active < 1.0:
        raise ValueError(f"p_active: must be within 0.5..1, got {p_active}")
    v = np.full(len(grid_deg), 0.5)
    for f in faces:
        if f.active is None or not math.isfinite(f.azimuth_deg) or (not f.active and not inactive_dip):
            continue
        p = p_active if f.active else 1.0 - p_active
        v += (p - 0.5) * np.exp(-((grid_deg - f.azimuth_deg) ** 2) / (2.0 * sigma_deg ** 2))
    return np.clip(v, 0.0, 1.0)


def _peaks(curve: np.ndarray, floor: float, max_peaks: int) -> list[int]:
    """Local maxima of ``curve`` at or above ``floor`` (> 0), strongest first, at most ``max_peaks``."""
    c = np.asarray(curve, dtype=float)
    if c.size < 3 or not np.any(c > 0):
        return []
    pad = np.concatenate([[-np.inf], c, [-np.inf]])
    idx = [i for i in range(len(c)) if pad[i + 1] > pad[i] and pad[i + 1] >= pad[i + 2] and c[i] >= floor]
    return sorted(idx, key=lambda i: -c[i])[:max_peaks]


def fuse(audio_curve: np.ndarray, faces: list[FaceInView], sigma_deg: float = 5.0, p_active: float = 0.99,
         median_width: int = 5, min_rel: float = 0.3, max_speakers: int = 4, gate_deg: float | None = None,
         inactive_dip: bool = False, face_min_rel: float = 0.001,
         grid_deg: np.ndarray = AZIMUTH_GRID_DEG) -> Fusion:
    """000 Algorithm II on one audio azimuth curve ``A`` (181,) (Eq. 5, >= 0) and the faces in view.

    1) ``F = A V`` (Eq. 10) with V from :func:`video_curve`, median-filtered over ``median_width`` degrees;
    2) peaks below ``min_rel`` of the highest peak of ``A min(V, 0.5)`` (F without the active faces' boost, so
       that a boosted face does not push an occluded speaker under the floor) removed (at most
       ``max_speakers``), each placed at the maximum of the unfiltered F within the filter's half width;
    3) each remaining peak within ``gate_deg`` (None: 2 ``sigma_deg``) of an active face is that face (reported
       at the face's azimuth), else an audio-only speaker at the peak; an active face that no peak claimed (two
       close speakers under one audio peak, 000 Fig. 8, or a quieter talker beside a louder one) is a speaker too
       where F at it clears the floor or is at least ``face_min_rel`` of F's highest value. With no faces (occluded, out of view) this is the audio-only result
       of the same curve."""
    a = np.asarray(audio_curve, dtype=float)
    if a.shape != grid_deg.shape or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"audio_curve: {grid_deg.shape} finite values >= 0 expected, got {a.shape}")
    if median_width < 1 or median_width % 2 == 0:
        raise ValueError(f"median_width: must be odd and >= 1, got {median_width}")
    gate = 2.0 * sigma_deg if gate_deg is None else float(gate_deg)
    v = video_curve(faces, sigma_deg, p_active, inactive_dip, grid_deg)
    raw = a * v  # Eq. 10
    smooth = (lambda x: median_filter(x, size=median_width, mode="nearest")) if median_width > 1 else (lambda x: x)
    f = smooth(raw)
    # the floor is relative to F without the boost of the active faces (V capped at 0.5): a face that doubles its
    # speaker's peak must not push an occluded speaker's peak under the floor (000 Fig. 7); the dip of an
    # inactive face (with inactive_dip) still removes the audio peak at it and does not raise the floor
    floor = max(min_rel * float(smooth(a * np.minimum(v, 0.5)).max()), 1e-300)
    speakers = []
    used: set[str] = set()
    half = median_width // 2
    for i in _peaks(f, floor, max_speakers):
        # the median filter removes narrow spurious peaks but flattens the top: the peak is the product's
        # maximum within the filter's reach
        lo, hi = max(0, i - half), min(len(raw), i + half + 1)
        i = lo + int(np.argmax(raw[lo:hi]))
        peak = float(grid_deg[i])
        near = [fc for fc in faces if fc.active and fc.id not in used and abs(fc.azimuth_deg - peak) <= gate]
        if near:
            fc = min(near, key=lambda fc: abs(fc.azimuth_deg - peak))
            used.add(fc.id)
            speakers.append(FusedSpeaker(float(fc.azimuth_deg), peak, float(f[i]), fc.id))
        else:
            speakers.append(FusedSpeaker(peak, peak, float(f[i]), None))
    # an active face that no peak claimed (a louder neighbour's peak hides it, or two close speakers under one
    # audio peak, 000 Fig. 8) is a speaker too, at its azimuth ("the location of each active speaker in view can
    # be used as the final localization result", 000 III-B), when some audio arrives from it: F at the face is at
    # least ``face_min_rel`` of F's highest value. Stage 1 has already found that face's extracted audio
    # following its mouth; here the fused curve only has to show that the face is not silent.
    top = float(raw.max())
    for fc in faces:
        if fc.active and fc.id not in used and math.isfinite(fc.azimuth_deg) and len(speakers) < max_speakers:
            j = int(np.argmin(np.abs(grid_deg - fc.azimuth_deg)))
            if raw[j] > 0 and (f[j] >= floor or raw[j] >= face_min_rel * top):
                used.add(fc.id)
                speakers.append(FusedSpeaker(float(fc.azimuth_deg), float(grid_deg[j]), float(raw[j]), fc.id))
    return Fusion(v, f, speakers)


def audio_only(audio_curve: np.ndarray, median_width: int = 5, min_rel: float = 0.3, max_speakers: int = 4,
               grid_deg: np.ndarray = AZIMUTH_GRID_DEG) -> list[FusedSpeaker]:
    """The speakers of the audio curve alone (the same peak picking as :func:`fuse`, no video)."""
    return fuse(audio_curve, [], median_width=median_width, min_rel=min_rel, max_speakers=max_speakers,
                grid_deg=grid_deg).speakers
