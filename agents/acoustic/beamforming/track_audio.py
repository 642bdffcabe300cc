"""Per-track beamformed audio and speaker labels for the acoustic agent (002 sec. 4.2-4.3).

The agent loop keeps one :class:`TrackAudio`. It holds the latest fused tracks (``Track`` messages;
confirmed intruders only, ``entity is None``) and, for each, a :class:`agents.acoustic.speaker.TrackListener`
steered on every audio block at the track position predicted to the block's mid time with the
track velocity (constant-velocity prediction ``p(t) = p + v (t - t_track)``). Per block it returns

* an ``AudioChunk`` per track (``t`` = capture time of the chunk's first sample, int16 LE mono PCM
  scaled so that ``pcm_full_scale`` maps to 32767; ``attrs.full_scale`` repeats the scale), and
* the latest speaker decision of the track (``speaker`` name or ``"unknown"`` and a confidence).

:meth:`TrackAudio.attach` copies ``speaker`` / ``speaker_score`` into the attrs of the detections of a
Measurement that fall inside a track's validation gate (chi-square on the innovation with the track
covariance projected into the measurement space plus the detection covariance ``S = H P H^T + R``).

``speaker_score`` is a confidence in (0, 1): ``sigma((llr - threshold) / score_scale_npf)`` for an
enrolled name and ``sigma((threshold - llr) / score_scale_npf)`` for ``unknown`` (``sigma`` the logistic
function, llr the open-set score in nats/frame of :mod:`agents.acoustic.speaker`). The fusion server's
``identify_score`` (0.8) is then reached at a margin of ``score_scale_npf * ln 4`` from the threshold.

Target activity: the noise covariance of the MVDR (002 Eq. 7) is learnt from blocks in which the
activity detector of the agent (:class:`agents.acoustic.localization.activity.NoiseFloor`, same settings as the
localizer) finds no open segment in any frame (a conservative rule: any sound above the floor keeps
the block out of the noise estimate). Until noise frames exist the beam is delay-and-sum.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.acoustic.localization.activity import NoiseFloor, frame_energy_db
from agents.acoustic.array import ArrayConfig, mic_positions_site
from agents.acoustic.settings import TrackAudioConfig  # noqa: F401  (re-exported)
from agents.acoustic.speaker import UNKNOWN, Identification, TrackListener

log = logging.getLogger("dps.acoustic.track_audio")


@dataclass
class TrackResult:
    """One track after one block."""

    track_id: int
    chunk: object | None                       # common.messages.AudioChunk, None if no samples yet
    identification: Identification | None      # latest decision (may be from an earlier block)
    new_identification: bool = False           # decided on this block
    speaker: str | None = None                 # name or "unknown"
    speaker_score: float | None = None         # confidence in (0, 1)


@dataclass
class _Beam:
    listener: TrackListener
    t0: float                 # capture time of the first input sample fed to the listener
    n_out: int = 0            # output samples emitted so far (output sample k <-> input sample k)
    t_next: float = 0.0       # expected capture time of the next block
    t_steer: float = -math.inf  # capture time of the last re-steering
    ident: Identification | None = None
    t_ident: float = -math.inf
    wav: object | None = None
    extra: dict = field(default_factory=dict)


def _sigmoid(u: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, u))))


def speaker_confidence(ident: Identification, scale_npf: float) -> float:
    """Confidence in (0, 1) of ``ident.name`` (see module docstring)."""
    margin = (ident.score - ident.threshold) / scale_npf
    if not math.isfinite(margin):
        margin = math.copysign(50.0, margin) if not math.isnan(margin) else 0.0
    return _sigmoid(margin if ident.name != UNKNOWN else -margin)


def predict_xy(track, t: float, max_predict_s: float) -> np.ndarray:
    """Track position (m, site frame) at ``t``: constant velocity over at most ``max_predict_s``."""
    x = np.asarray(track.x, dtype=float)
    dt = float(np.clip(t - track.t, -max_predict_s, max_predict_s))
    return x[:2] + x[2:4] * dt


def gate_distance(det, sensor, track, t: float, max_predict_s: float) -> float:
    """Squared Mahalanobis distance of a detection to a track predicted to ``t`` (inf if n/a).

    position: ``nu = z - p``, ``S = P_xy + R``; bearing: ``nu = wrap(z - (atan2(dy, dx) - heading))``,
    ``H = [-dy/r^2, dx/r^2]``, ``S = H P_xy H^T + R``.
    """
    p = predict_xy(track, t, max_predict_s)
    dt = float(np.clip(t - track.t, -max_predict_s, max_predict_s))
    P = np.asarray(track.P, dtype=float)
    F = np.array([[1.0, 0.0, dt, 0.0], [0.0, 1.0, 0.0, dt]])
    Pxy = F @ P @ F.T
    z, R = np.asarray(det.z, dtype=float), np.asarray(det.R, dtype=float)
    if det.kind == "position":
        nu = z - p
        S = Pxy + R
    elif det.kind == "bearing":
        dx, dy = p[0] - sensor.x_m, p[1] - sensor.y_m
        r2 = dx * dx + dy * dy
        if r2 < 1e-6:
            return math.inf
        pred = math.atan2(dy, dx) - sensor.heading_rad
        nu = np.array([(z[0] - pred + math.pi) % (2 * math.pi) - math.pi])
        H = np.array([[-dy / r2, dx / r2]])
        S = H @ Pxy @ H.T + R
    else:
        return math.inf
    try:
        return float(nu @ np.linalg.solve(S, nu))
    except np.linalg.LinAlgError:
        return math.inf


class TrackAudio:
    """Beams toward the fused intruder tracks, AudioChunks and speaker labels (state across blocks).

    ``update_track(msg)`` may be called from a bus thread; ``process`` and ``attach`` from the agent loop.
    ``identify`` is ``SpeakerDB(dir).load().identify`` or None (beamforming and PCM only).
    """

    def __init__(self, array: ArrayConfig, agent: str, cfg: TrackAudioConfig | None = None,
                 identify=None):
        self.array, self.agent = array, agent
        self.cfg = cfg or TrackAudioConfig()
        self.identify = identify
        self.fs_hz = int(array.sample_rate_hz)
        mic = mic_positions_site(array)
        if self.cfg.source_height_m is not None:
            mic = np.column_stack([mic, np.full(len(mic), array.height_m)])
        self.mic_xy = mic
        self.floor = NoiseFloor(threshold_db=self.cfg.activity_threshold_db,
                                frame_s=self.cfg.activity_frame_len / self.fs_hz)
        self._lock = threading.Lock()
        self._tracks: dict[int, object] = {}
        self._beams: dict[int, _Beam] = {}
        self.counters = {"tracks_seen": 0, "chunks": 0, "identifications": 0, "attached": 0,
                         "noise_blocks": 0, "bad_tracks": 0, "gaps": 0}

    # ------------------------------------------------------------------------------ tracks
    def update_track(self, track) -> None:
        """Keep the latest state of a fused track (confirmed intruders; others are forgotten)."""
        try:
            tid = int(track.id)
            ok = (track.entity is None and track.status == "confirmed"
                  and np.asarray(track.x).shape == (4,) and np.asarray(track.P).shape == (4, 4)
                  and bool(np.all(np.isfinite(track.x))) and bool(np.all(np.isfinite(track.P))))
        except (TypeError, ValueError, AttributeError):
            self.counters["bad_tracks"] += 1
            return
        with self._lock:
            if ok:
                if tid not in self._tracks:
                    self.counters["tracks_seen"] += 1
                self._tracks[tid] = track
            else:
                self._tracks.pop(tid, None)

    def tracks(self) -> dict[int, object]:
        with self._lock:
            return dict(self._tracks)

    def _live_tracks(self, t: float) -> dict[int, object]:
        with self._lock:
            for tid in [k for k, tr in self._tracks.items() if t - tr.t > self.cfg.track_timeout_s]:
                del self._tracks[tid]
            live = sorted(self._tracks.values(), key=lambda tr: tr.t, reverse=True)[: self.cfg.max_tracks]
        return {int(tr.id): tr for tr in live}

    # ------------------------------------------------------------------------------ audio
    def target_silent(self, block: np.ndarray) -> bool:
        """True when the activity detector finds no open segment in the block (conservative)."""
        N = self.cfg.activity_frame_len
        n = block.shape[1] // N
        if n == 0:
            frames = block[None, :, :]
        else:
            frames = block[:, : n * N].reshape(block.shape[0], n, N).transpose(1, 0, 2)
        _, _, is_open = self.floor.update(frame_energy_db(frames))
        return not bool(np.any(is_open))

    def process(self, block: np.ndarray, t_capture: float, target_silent: bool | None = None) -> list[TrackResult]:
        """Feed one mic-ordered block ``(n_mics, L)`` captured from ``t_capture`` (UNIX s).

        target_silent: override of the activity rule (None = :meth:`target_silent`).
        Returns one :class:`TrackResult` per beamed track.
        """
        from common.messages import AudioChunk

        x = np.asarray(block, dtype=float)
        if x.ndim != 2 or x.shape[0] != self.mic_xy.shape[0]:
            raise ValueError(f"block: shape {x.shape}, expected ({self.mic_xy.shape[0]}, L)")
        L = x.shape[1]
        silent = self.target_silent(x) if target_silent is None else bool(target_silent)
        if silent:
            self.counters["noise_blocks"] += 1
        t_mid = t_capture + 0.5 * L / self.fs_hz
        live = self._live_tracks(t_capture)
        for tid in [k for k in self._beams if k not in live]:
            self._close_beam(tid)
        out = []
        for tid, tr in live.items():
            b = self._beams.get(tid)
            if b is not None and abs(t_capture - b.t_next) > 0.5 * L / self.fs_hz:
                self.counters["gaps"] += 1          # dropped audio: restart the stream (new t0)
                b.listener.reset()
                b.t0, b.n_out = t_capture, 0
            if b is None:
                lis = TrackListener(self.mic_xy, self.fs_hz, identify=self.identify,
                                    window_s=self.cfg.window_s, hop_s=self.cfg.hop_s,
                                    steer_tol_m=self.cfg.steer_tolerance_m,
                                    noise_refresh_s=self.cfg.noise_refresh_s,
                                    noise_stride=self.cfg.noise_frame_stride)
                b = self._beams[tid] = _Beam(lis, t_capture)
                b.wav = self._open_wav(tid)
            src = predict_xy(tr, t_mid, self.cfg.max_predict_s)
            if self.cfg.source_height_m is not None:
                src = np.array([src[0], src[1], self.cfg.source_height_m])
            steer = not silent or t_capture - b.t_steer >= self.cfg.silent_steer_s
            if steer:
                b.t_steer = t_capture
            r = b.listener.process(x, src, target_silent=silent, steer=steer)
            b.t_next = t_capture + L / self.fs_hz
            new = r.identification is not None
            if new:
                b.ident, b.t_ident = r.identification, t_capture
                self.counters["identifications"] += 1
            spk = score = None
            if b.ident is not None:
                spk, score = b.ident.name, speaker_confidence(b.ident, self.cfg.score_scale_npf)
            chunk = None
            if r.pcm.size:
                t0 = b.t0 + b.n_out / self.fs_hz
                b.n_out += r.pcm.size
                q = np.clip(np.round(r.pcm / self.cfg.pcm_full_scale * 32767.0), -32768, 32767)
                attrs = {"full_scale": self.cfg.pcm_full_scale, "array": self.array.array_id,
                         "x_m": float(src[0]), "y_m": float(src[1])}
                if spk is not None:
                    attrs.update(speaker=spk, speaker_score=score)
                chunk = AudioChunk(agent=self.agent, t=float(t0), track_id=tid, rate_hz=self.fs_hz,
                                   pcm=q.astype("<i2").tobytes(), attrs=attrs)
                self.counters["chunks"] += 1
                if b.wav is not None:
                    b.wav.write(r.pcm.astype(np.float32))
            out.append(TrackResult(tid, chunk, b.ident, new, spk, score))
        return out

    # ------------------------------------------------------------------------------ measurements
    def attach(self, meas) -> int:
        """Add ``speaker``/``speaker_score`` to detections of ``meas`` gated to a labelled track.

        The nearest gated track (smallest Mahalanobis distance) with a decision younger than
        ``label_max_age_s`` wins. Returns the number of detections labelled.
        """
        live = self.tracks()
        cands = [(tid, self._beams[tid]) for tid in live if tid in self._beams
                 and self._beams[tid].ident is not None
                 and meas.t - self._beams[tid].t_ident <= self.cfg.label_max_age_s]
        if not cands:
            return 0
        n = 0
        for det in meas.detections:
            if det.entity is not None:
                continue
            gate = self.cfg.gate_chi2_1d if det.kind == "bearing" else self.cfg.gate_chi2_2d
            best = None
            for tid, b in cands:
                d2 = gate_distance(det, meas.sensor, live[tid], meas.t, self.cfg.max_predict_s)
                if d2 <= gate and (best is None or d2 < best[0]):
                    best = (d2, tid, b)
            if best is None:
                continue
            _, tid, b = best
            det.attrs["speaker"] = b.ident.name
            det.attrs["speaker_score"] = speaker_confidence(b.ident, self.cfg.score_scale_npf)
            det.attrs["speaker_track"] = tid
            n += 1
        self.counters["attached"] += n
        return n

    # ------------------------------------------------------------------------------ files
    def _open_wav(self, tid: int):
        if self.cfg.wav_dir is None:
            return None
        try:
            import soundfile as sf

            d = Path(self.cfg.wav_dir)
            d.mkdir(parents=True, exist_ok=True)
            return sf.SoundFile(d / f"{self.agent}_track{tid}.wav", "w", samplerate=self.fs_hz,
                                channels=1, subtype="FLOAT")
        except Exception as exc:  # noqa: BLE001 - a bad directory never stops the beams
            log.warning("cannot write track WAV in %s: %s", self.cfg.wav_dir, exc)
            return None

    def _close_beam(self, tid: int) -> None:
        b = self._beams.pop(tid, None)
        if b is not None and b.wav is not None:
            b.wav.close()

    def close(self) -> None:
        for tid in list(self._beams):
            self._close_beam(tid)


# ---------------------------------------------------------------------------------- agent hook
def open_track_audio(cfg, array: ArrayConfig) -> TrackAudio | None:
    """The agent's TrackAudio from an ``AcousticAgentConfig`` (fields ``beamform``, ``speaker_db``,
    ``track_audio``); None when beamforming is off. Raises ValueError naming the field when the speaker
    database cannot be used (missing, empty or corrupt)."""
    if not getattr(cfg, "beamform", True):
        return None
    identify = None
    if getattr(cfg, "speaker_db", None):
        from agents.acoustic.speaker.database import SpeakerDB, SpeakerDBError

        try:
            identify = SpeakerDB(cfg.speaker_db).load().identify
        except SpeakerDBError as exc:
            raise ValueError(f"speaker_db: {exc}") from exc
    return TrackAudio(array, cfg.agent_id, getattr(cfg, "track_audio", None) or TrackAudioConfig(), identify)


def publish_block(ta: TrackAudio, node, block: np.ndarray, t_capture: float) -> None:
    """Beam one block toward the tracks and publish the AudioChunks on ``node.keys.audio(agent)``.
    A failure is counted (``track_audio_error``) and never stops the agent."""
    try:
        results = ta.process(block, t_capture)
    except Exception as exc:  # noqa: BLE001 - bad block or numerical failure: count, keep serving
        node.reject("track_audio_error", repr(exc))
        return
    key = node.keys.audio(ta.agent)
    for r in results:
        if r.chunk is not None:
            node.publish(key, r.chunk)
