"""Voice verification: the robot asks the person to present themselves and identifies the reply.

"Moreover the mobile robot might ask the intruder to present itself using speech and verify if the person is
authorized or not with a speaker recognition system" (002 Sec. 2).

Steps of one verification:

1. the prompt is synthesised with espeak-ng into a WAV file (``speak_prompt``; played on the robot's loudspeaker
   on a real robot, no audio device is needed here);
2. the reply is recorded. In the simulator it is the person's scripted voice (``voice:`` of the intruder in the
   scenario, an espeak-ng voice) as heard at the robot's microphone (``heard_at_mic``): spherical spreading
   from ``level_db`` at 1 m to the robot's distance plus the microphone's noise floor;
3. the speaker models (``agents.acoustic.speaker.database.SpeakerDB``, HMMs with open-set rejection) identify it;
4. the verdict (``verdict``): ``authorized NAME`` (enrolled and on the allow-list), ``unauthorized`` (enrolled,
   not allowed) or ``unknown`` (rejected by the open-set test, or nothing to identify).

Levels: digital full scale is tied to sound pressure by ``FS_DB_SPL`` (an RMS of 1.0 = 120 dB SPL).
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

FS_DB_SPL = 120.0  # dB SPL of a full-scale RMS of 1.0


class VoiceConfig(BaseModel):
    """Prompt, microphone and decision settings of voice verification."""

    model_config = ConfigDict(extra="forbid")
    prompt: str = Field("Please state your name and why you are here.", min_length=1, max_length=300)
    prompt_voice: str = Field("en", description="espeak-ng voice of the robot")
    rate_hz: int = Field(16000, ge=8000, le=48000, description="sample rate of the recording")
    mic_noise_db_spl: float = Field(35.0, description="noise floor of the robot microphone, dB SPL")
    min_distance_m: float = Field(0.3, gt=0, description="spreading loss is capped at this distance")
    record_s: float = Field(6.0, gt=0.5, le=30.0, description="maximum length of the reply recording")
    speaker_db: str | None = Field(None, description="speaker database directory (None = DPS default)")
    authorized: list[str] = Field(default_factory=list, description="enrolled names allowed on the site")
    cache_dir: str | None = Field(None, description="espeak-ng output cache (None = a temp dir)")
    seed: int = Field(0, description="seed of the microphone noise")


def have_espeak() -> bool:
    return shutil.which("espeak-ng") is not None


def _cache_dir(cfg: VoiceConfig) -> Path:
    p = Path(cfg.cache_dir) if cfg.cache_dir else Path(tempfile.gettempdir()) / f"dps-robot-voice-{os.getuid()}"
    p.mkdir(parents=True, exist_ok=True)
    return p


def synthesize(text: str, voice: str, rate_hz: int, cache_dir: Path) -> np.ndarray:
    """Mono float waveform (N,) at ``rate_hz``, peak 0.5, of ``text`` spoken by espeak-ng voice ``voice``.

    Raises RuntimeError when espeak-ng is missing or fails (the message names the voice).
    """
    import soundfile as sf
    from scipy.signal import resample_poly

    if not have_espeak():
        raise RuntimeError("espeak-ng is not installed")
    key = hashlib.sha1(f"{voice}|{text}|{rate_hz}".encode()).hexdigest()[:16]
    path = cache_dir / f"{key}.wav"
    if not path.exists():
        raw = cache_dir / f"{key}.{os.getpid()}.raw.wav"
        r = subprocess.run(["espeak-ng", "-v", voice, "-w", str(raw), text], capture_output=True, text=True)
        if r.returncode != 0 or not raw.exists():
            raise RuntimeError(f"espeak-ng failed for voice {voice!r}: {r.stderr.strip()[:200]}")
        x, fs0 = sf.read(raw, dtype="float64")
        raw.unlink(missing_ok=True)
        g = math.gcd(int(fs0), rate_hz)
        x = resample_poly(x, rate_hz // g, int(fs0) // g)
        x = x / (np.max(np.abs(x)) + 1e-12) * 0.5
        tmp = cache_dir / f"{key}.{os.getpid()}.tmp.wav"
        sf.write(tmp, x.astype(np.float32), rate_hz, subtype="FLOAT")
        tmp.replace(path)
    x, _ = sf.read(path, dtype="float64")
    return x


def speak_prompt(text: str, cfg: VoiceConfig, out_path: Path) -> Path | None:
    """Write the robot's spoken prompt to ``out_path`` (WAV); None when espeak-ng is not available."""
    if not have_espeak():
        return None
    text = " " + text if text.startswith("-") else text  # the text is never read as an espeak-ng option
    r = subprocess.run(["espeak-ng", "-v", cfg.prompt_voice, "-w", str(out_path), text], capture_output=True)
    return out_path if r.returncode == 0 and out_path.exists() else None


def speech_rms(x: np.ndarray, rate_hz: int, frame_s: float = 0.02) -> float:
    """RMS over the frames within 30 dB of the loudest one (the active-speech level)."""
    n = max(1, int(frame_s * rate_hz))
    k = max(1, x.size // n)
    e = np.mean(np.resize(x, k * n).reshape(k, n) ** 2, axis=1)
    if e.max() <= 0:
        return 0.0
    return float(np.sqrt(np.mean(e[e >= e.max() * 1e-3])))


def heard_at_mic(x: np.ndarray, rate_hz: int, level_db_at_1m: float, distance_m: float,
                 noise_db_spl: float, rng: np.random.Generator, min_distance_m: float = 0.3) -> np.ndarray:
    """The dry utterance ``x`` (N,) as recorded at ``distance_m``: speech level ``level_db_at_1m - 20 log10 r``
    dB SPL (spherical spreading), plus white noise at ``noise_db_spl``; full scale per ``FS_DB_SPL``."""
    r = max(float(distance_m), min_distance_m)
    level = level_db_at_1m - 20.0 * math.log10(r)
    s = speech_rms(x, rate_hz)
    if s <= 0:
        raise ValueError("x: silent utterance")
    y = x / s * 10 ** ((level - FS_DB_SPL) / 20)
    return y + rng.standard_normal(x.size) * 10 ** ((noise_db_spl - FS_DB_SPL) / 20)


@dataclass
class VoiceResult:
    """Outcome of one verification: verdict text and the evidence."""

    verdict: str  # "authorized NAME" | "unauthorized" | "unknown"
    speaker: str  # identified name or "unknown"
    best: str | None
    score: float
    threshold: float
    attrs: dict = field(default_factory=dict)


def verdict(name: str, authorized: list[str]) -> str:
    """``authorized NAME`` / ``unauthorized`` / ``unknown`` for an identified speaker name."""
    if not name or name == "unknown":
        return "unknown"
    return f"authorized {name}" if name in authorized else "unauthorized"


class VoiceVerifier:
    """Prompt, record (simulated) and identify. State: the loaded speaker database, the noise RNG."""

    def __init__(self, cfg: VoiceConfig | None = None):
        self.cfg = cfg or VoiceConfig()
        self._db = None
        self.rng = np.random.default_rng(self.cfg.seed)

    @property
    def db(self):
        if self._db is None:
            from agents.acoustic.speaker.room_db import open_db     # GMM-UBM or HMM database (issue 21)
            self._db = open_db(self.cfg.speaker_db).load()
        return self._db

    def prompt(self, text: str | None = None, out_dir: Path | None = None) -> Path | None:
        """Synthesise the prompt WAV (the real robot would play it)."""
        out = (out_dir or _cache_dir(self.cfg)) / "prompt.wav"
        return speak_prompt(text or self.cfg.prompt, self.cfg, out)

    def simulated_reply(self, text: str, voice: str, level_db_at_1m: float, distance_m: float) -> np.ndarray:
        """The scripted reply of a simulated person as heard by the robot's microphone (N,) at ``rate_hz``."""
        x = synthesize(text, voice, self.cfg.rate_hz, _cache_dir(self.cfg))
        x = x[: int(self.cfg.record_s * self.cfg.rate_hz)]
        return heard_at_mic(x, self.cfg.rate_hz, level_db_at_1m, distance_m, self.cfg.mic_noise_db_spl,
                            self.rng, self.cfg.min_distance_m)

    def identify(self, audio: np.ndarray | None, rate_hz: int) -> VoiceResult:
        """Identify a recorded reply; no audio or too little speech -> ``unknown``."""
        if audio is None or len(audio) == 0:
            return VoiceResult("unknown", "unknown", None, float("nan"), float("nan"), {"reason": "no reply"})
        try:
            ident = self.db.identify(np.asarray(audio, dtype=float), rate_hz)
        except ValueError as e:
            return VoiceResult("unknown", "unknown", None, float("nan"), float("nan"), {"reason": str(e)})
        if getattr(ident, "status", "ok") != "ok":          # "too little speech" (GMM-UBM database)
            return VoiceResult("unknown", "unknown", None, float("nan"), float(ident.threshold), {"reason": ident.status})
        v = verdict(ident.name, self.cfg.authorized)
        return VoiceResult(v, ident.name, ident.best, float(ident.score), float(ident.threshold),
                           {"scores": {k: round(float(s), 3) for k, s in ident.scores.items()},
                            "n_frames": int(ident.n_frames)})
