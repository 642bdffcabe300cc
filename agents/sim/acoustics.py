"""Acoustic rendering of a simulated scene at a circular microphone array (issue 4, acoustics).

Signal model at microphone m for emitter e at position p_e(t) (site frame, metres, Pascal):
    y_m(t) = sum_e [ s_e(t - |p_e - m|/c) / |p_e - m|             direct path, exact, moving
                     + (h^refl_m(p_e) * s_e)(t) ]                  reflections (image sources)
             + n_m(t)                                              diffuse background noise
- Direct path: per block, windowed-sinc fractional delays at the block-start and block-end
  positions, linearly crossfaded across the block (continuous for moving sources).
- Floor and ceiling echoes of a moving emitter: the vertical image sources up to order
  ``VERTICAL_ORDER`` (heights -z, 2H - z, 2H + z, -2H + z; gain beta^order / distance, beta =
  sqrt(1 - absorption), pyroomacoustics' convention) are rendered like the direct path: exact,
  moving, fractional delays. They sit at the source's own (x, y), so their delays carry its range
  (the acoustic agent's echo range cue, agents/acoustic/localization/range_cues.py); blending grid RIRs
  0.75 m apart would smear them.
- Other reflections: pyroomacoustics image-source method (shoebox = the room's bounding box). The
  reflections-only RIR (full RIR minus the order-0 RIR, same pra filter so the direct term cancels
  exactly; for the grid also minus the vertical images above, computed by pra in the same room with
  absorbing walls so they cancel exactly too) is precomputed once on a grid of source positions,
  cached on disk (key: hash of room, absorption, array, grid) under ``$DPS_CACHE_DIR/rir`` or
  ``~/.cache/dps/rir`` (as are the designed absorption and the synthesised voices; every cache file is
  written to a temporary name and renamed, so a killed process never leaves a half-written one, and an
  unreadable file is recomputed), and blended bilinearly between grid points per block (a crossfade between
  neighbouring RIRs). A static emitter with ``exact_static`` uses its exact full reflections instead.
- RT60: inverse Sabine gives an absorption that overshoots once images are truncated; the
  absorption is corrected iteratively until pyroomacoustics' ``measure_rt60`` (T30) on a test RIR
  matches the target within 5 %.
- Noise: spatially diffuse (coherence sin(kd)/(kd)), pink, generated per STFT frame and mixed by
  the square root of the coherence matrix; level ``noise_spl_db``.
Levels: signals are in Pascal at 1 m (``spl_to_pa``); WAV files store Pascal as float32.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.signal import butter, resample_poly, sosfilt

from common.files import atomic_write
from common.progress import step as progress_step

C_MPS = 343.0
P_REF_PA = 20e-6
SPEECH_HEIGHT_M = 1.6  # what an installer assumes for a talker's mouth (installer_localizer), not the truth
MOUTH_BELOW_TOP_M = 0.12  # a talker's mouth is this far below the top of the head (adult anthropometry)
FOOTSTEP_HEIGHT_M = 0.1
VERTICAL_ORDER = 2  # floor / ceiling images rendered exactly for moving emitters (orders 1..2)


def grid_height(z_m: float) -> float:
    """RIR grids exist at 0.1 + 0.5 k m; reflections of an emitter use the nearest (the direct
    path always uses the exact height)."""
    return round(0.1 + 0.5 * round((z_m - 0.1) / 0.5), 3)


def spl_to_pa(spl_db: float) -> float:
    """RMS pressure (Pa) of a sound pressure level (dB re 20 uPa)."""
    return P_REF_PA * 10.0 ** (spl_db / 20.0)


def cache_dir() -> Path:
    """RIR cache directory: $DPS_CACHE_DIR/rir or ~/.cache/dps/rir."""
    base = os.environ.get("DPS_CACHE_DIR")
    root = Path(base) if base else Path.home() / ".cache" / "dps"
    d = root / "rir"
    d.mkdir(parents=True, exist_ok=True)
    return d


#: what a simulated agent reports when it cannot render its voices (the guard sees it as the failure reason)
ESPEAK_MISSING = "espeak-ng missing: simulated voices cannot be rendered (apt-get install espeak-ng)"

#: progress(text): a start-up step in words ("computing room impulse responses 12/160"), or None
Progress = Callable[[str], None] | None


class VoiceSynthesisError(RuntimeError):
    """espeak-ng is missing or failed: the scenario's voices cannot be rendered (message says which)."""


def _progress(msg: str, i: int, n: int, quiet: bool) -> None:
    progress_step(msg, i, n, quiet)  # a bar on a terminal, periodic lines in a log


# ---------------------------------------------------------------------------------------------
# signals
# ---------------------------------------------------------------------------------------------
def speech_cached(text: str, voice: str) -> bool:
    """True when the voice of ``text`` is in the disk cache (no espeak-ng run needed)."""
    return _speech_path(text, voice).exists()


def _speech_path(text: str, voice: str) -> Path:
    key = hashlib.sha1(json.dumps([text, voice]).encode()).hexdigest()[:16]
    return cache_dir().parent / "speech" / f"{key}.wav"


def _synthesise(text: str, voice: str, path: Path) -> None:
    """espeak-ng's WAV of ``text`` into the cache file ``path`` (atomically)."""
    exe = shutil.which("espeak-ng")
    if exe is None:
        raise VoiceSynthesisError(ESPEAK_MISSING)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.wav")
    try:
        subprocess.run([exe, "-v", voice, "-w", str(tmp), text], check=True, capture_output=True, timeout=60)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except (OSError, subprocess.SubprocessError) as exc:
        detail = exc.stderr.decode(errors="replace").strip() if getattr(exc, "stderr", None) else str(exc)
        raise VoiceSynthesisError(f"espeak-ng failed for voice {voice!r}: {detail}") from exc
    finally:
        tmp.unlink(missing_ok=True)


def speech_signal(text: str, voice: str, fs_hz: int, level_pa: float) -> np.ndarray:
    """Speech from espeak-ng (``espeak-ng -v VOICE -w out.wav TEXT``), resampled to fs, scaled so
    the RMS over voiced samples is ``level_pa`` at 1 m. (n,) float32 Pa. Cached on disk (an unreadable
    cache file is synthesised again). Raises VoiceSynthesisError (``ESPEAK_MISSING`` without espeak-ng)."""
    import soundfile as sf

    path = _speech_path(text, voice)
    if not path.exists():
        _synthesise(text, voice, path)
    try:
        x, fs0 = sf.read(str(path), dtype="float64")
    except Exception:  # noqa: BLE001 - a damaged cache file (e.g. from an old version): render it again
        _synthesise(text, voice, path)
        x, fs0 = sf.read(str(path), dtype="float64")
    if x.ndim > 1:
        x = x.mean(axis=1)
    g = np.gcd(int(fs_hz), int(fs0))
    x = resample_poly(x, fs_hz // g, fs0 // g)
    n20 = max(1, int(0.02 * fs_hz))
    fe = np.mean(x[: len(x) // n20 * n20].reshape(-1, n20) ** 2, axis=1)
    voiced = fe > fe.max() * 1e-3  # 20 ms frames within 30 dB of the loudest
    rms = np.sqrt(np.mean(fe[voiced])) if voiced.any() else 1.0
    return (x * (level_pa / rms)).astype(np.float32)


def footstep_signal(fs_hz: int, level_pa: float, rng: np.random.Generator) -> np.ndarray:
    """One impulsive footstep: a heel-strike click plus a damped thud, 80 ms, RMS over the first
    30 ms = level_pa at 1 m. (n,) float32 Pa."""
    n = int(0.08 * fs_hz)
    t = np.arange(n) / fs_hz
    burst = rng.standard_normal(n) * np.exp(-t / 0.006)
    burst = sosfilt(butter(2, [150, 5000], "bandpass", fs=fs_hz, output="sos"), burst)
    thud = np.sin(2 * np.pi * rng.uniform(70, 110) * t) * np.exp(-t / 0.02)
    x = burst / (np.abs(burst).max() + 1e-12) + 0.5 * thud
    rms = np.sqrt(np.mean(x[: int(0.03 * fs_hz)] ** 2))
    return (x * level_pa / rms).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# room
# ---------------------------------------------------------------------------------------------
class _NoHPF:
    """Disable pyroomacoustics' RIR high-pass (its filtfilt differs between RIR lengths, which would
    break the exact full-minus-direct cancellation)."""

    def __enter__(self):
        import pyroomacoustics as pra

        self._old = pra.constants.get("rir_hpf_enable")
        pra.constants.set("rir_hpf_enable", False)

    def __exit__(self, *exc):
        import pyroomacoustics as pra

        pra.constants.set("rir_hpf_enable", self._old)


def design_absorption_cached(dims_m, rt60_s: float, fs_hz: int) -> tuple[float, float]:
    """:func:`design_absorption` with its result cached on disk (``absorption-<key>.json`` beside the
    RIR grids): the same (alpha, measured_rt60_s)."""
    import pyroomacoustics as pra

    spec = dict(dims=[float(d) for d in dims_m], rt60=float(rt60_s), fs=int(fs_hz), pra=pra.__version__, v=1)
    path = cache_dir() / f"absorption-{hashlib.sha1(json.dumps(spec).encode()).hexdigest()[:20]}.json"
    try:
        d = json.loads(path.read_text())
        return float(d["alpha"]), float(d["rt60_measured_s"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    alpha, meas = design_absorption(dims_m, rt60_s, fs_hz)
    text = json.dumps({"alpha": alpha, "rt60_measured_s": meas, **spec})
    atomic_write(path, lambda f: f.write(text.encode()))
    return alpha, meas


def design_absorption(dims_m, rt60_s: float, fs_hz: int, tol: float = 0.05, max_iter: int = 8,
                      max_order_cap: int = 60) -> tuple[float, float]:
    """Energy absorption of a shoebox whose image-source RIR has the measured RT60 ``rt60_s``.

    Inverse Sabine overshoots (measured RT60 > target), so the absorption is corrected,
    alpha <- alpha * measured / target, until pyroomacoustics' ``measure_rt60`` (T30 extrapolated)
    on a single-microphone, high-order test RIR is within ``tol``. Returns (alpha, measured_rt60_s).
    """
    import pyroomacoustics as pra

    dims = np.asarray(dims_m, dtype=float)
    alpha, order = pra.inverse_sabine(rt60_s, dims)
    order = int(min(order, max_order_cap))
    src = dims * np.array([0.3, 0.4, 0.55])
    mic = dims * np.array([0.65, 0.55, 0.45])
    meas = float("nan")
    with _NoHPF():
        for _ in range(max_iter):
            room = pra.ShoeBox(dims, fs=fs_hz, materials=pra.Material(float(alpha)), max_order=order)
            room.add_source(src)
            room.add_microphone(mic)
            room.compute_rir()
            meas = float(pra.experimental.measure_rt60(room.rir[0][0], fs_hz, decay_db=30))
            if abs(meas / rt60_s - 1.0) <= tol:
                break
            alpha = float(np.clip(alpha * meas / rt60_s, 0.005, 0.99))
    return float(alpha), meas


@dataclass
class RoomAcoustics:
    """Shoebox room + array for image-source reflections. mics_xyz: (M, 3) site frame metres."""

    dims_m: tuple[float, float, float]
    rt60_s: float
    mics_xyz: np.ndarray
    fs_hz: int
    grid_spacing_m: float = 0.5
    max_order_cap: int = 20
    quiet: bool = False
    absorption: float = 0.0
    max_order: int = 0
    rt60_measured_s: float = 0.0
    _grids: dict = field(default_factory=dict)
    _exact: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.rt60_s > 0:
            self.absorption, self.rt60_measured_s = design_absorption_cached(self.dims_m, self.rt60_s, self.fs_hz)
            self.max_order = int(self.max_order_cap)

    @property
    def crossover_s(self) -> float:
        """Time after which the truncated image set is sparse and the stochastic tail takes over."""
        return 0.8 * self.max_order * min(self.dims_m) / C_MPS

    @property
    def anechoic(self) -> bool:
        return self.rt60_s <= 0

    @property
    def beta(self) -> float:
        """Pressure reflection coefficient of every surface, sqrt(1 - energy absorption)."""
        return float(np.sqrt(max(0.0, 1.0 - self.absorption)))

    def vertical_images(self, z_m: float) -> list[tuple[float, float]]:
        """(image height z' (m), gain beta^order) of the floor / ceiling images of an emitter at
        height z_m, orders 1..VERTICAL_ORDER: z' = 2kH + z (order 2|k|), 2kH - z (order |2k - 1|)."""
        H, out = self.dims_m[2], []
        for k in range(-VERTICAL_ORDER, VERTICAL_ORDER + 1):
            for zi, order in ((2 * k * H + z_m, 2 * abs(k)), (2 * k * H - z_m, abs(2 * k - 1))):
                if 1 <= order <= VERTICAL_ORDER:
                    out.append((zi, self.beta**order))
        return out

    def _rirs(self, src_xyz: np.ndarray, vertical: bool = True) -> np.ndarray:
        """Reflections-only RIRs for one source: (M, L) float32 (Pa per Pa-at-1-m), time 0 = emission.

        Image sources up to ``max_order`` (pra gain 1/d: signals are Pa at 1 m), then
        beyond ``crossover_s`` an exponentially decaying noise tail at the target RT60 (-60 dB per
        RT60), level-matched to the image-source energy just before the crossover (hybrid RIR).
        vertical=False: without the floor / ceiling images of :meth:`vertical_images` (pra's own
        rendering of them, in the same room with fully absorbing walls, is subtracted: exact).
        """
        import pyroomacoustics as pra

        walls = ("east", "west", "north", "south")
        rooms = [(pra.Material(self.absorption), self.max_order), (pra.Material(self.absorption), 0)]
        if not vertical:
            rooms.append(({k: pra.Material(1.0 if k in walls else self.absorption)
                           for k in (*walls, "floor", "ceiling")}, VERTICAL_ORDER))
        out = []
        with _NoHPF():
            for materials, order in rooms:
                room = pra.ShoeBox(self.dims_m, fs=self.fs_hz, materials=materials, max_order=order)
                room.add_source(src_xyz)
                room.add_microphone_array(self.mics_xyz.T)
                room.compute_rir()
                out.append(room.rir)
        M = len(self.mics_xyz)
        off = pra.constants.get("frac_delay_length") // 2
        L = int(np.ceil(self.rt60_s * 0.75 * self.fs_hz))  # to about -45 dB
        H = np.zeros((M, L + off))
        for m in range(M):
            full = out[0][m][0][: L + off]
            less = out[1 if vertical else 2][m][0][: L + off]   # direct (+ vertical images)
            H[m, : len(full)] += full
            H[m, : len(less)] -= less
        H = H[:, off:]
        nx = int(self.crossover_s * self.fs_hz)
        win = int(0.02 * self.fs_hz)
        if nx < L and nx > win:
            seed = int(hashlib.sha1(np.round(src_xyz, 4).tobytes()).hexdigest()[:8], 16)
            rng = np.random.default_rng(seed)
            decay = 6.9078 / self.rt60_s  # amplitude rate: energy exp(-2 decay t) drops 60 dB per RT60
            t = np.arange(L - nx) / self.fs_hz
            tail = rng.standard_normal((M, L - nx)) * np.exp(-decay * t)[None]
            e_ref = np.mean(H[:, nx - win : nx] ** 2, axis=1, keepdims=True)
            g = np.sqrt(e_ref * np.exp(-decay * win / self.fs_hz))  # continue from the window centre
            H[:, nx:] = tail * g
        return H.astype(np.float32)

    def grid_key(self, z_m: float) -> str:
        spec = dict(dims=list(map(float, self.dims_m)), a=round(self.absorption, 6), o=self.max_order,
                    mics=np.round(self.mics_xyz, 5).tolist(), fs=self.fs_hz, z=round(z_m, 3),
                    dx=self.grid_spacing_m, rt60=self.rt60_s, v=4, vertical_order=VERTICAL_ORDER)
        return hashlib.sha1(json.dumps(spec).encode()).hexdigest()[:20]

    def _grid_axes(self) -> tuple[np.ndarray, np.ndarray]:
        dx = self.grid_spacing_m
        return (np.arange(0.5 * dx, self.dims_m[0] - 0.25 * dx, dx),
                np.arange(0.5 * dx, self.dims_m[1] - 0.25 * dx, dx))

    def grid_points(self, z_m: float) -> int:
        """Number of RIRs :meth:`grid` computes at height z (0 when cached in memory or on disk)."""
        key = self.grid_key(z_m)
        if key in self._grids or _load_grid(cache_dir() / f"{key}.npy") is not None:
            return 0
        xs, ys = self._grid_axes()
        return len(xs) * len(ys)

    def grid(self, z_m: float, progress: Callable[[int, int], None] | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xs (nx,), ys (ny,), H (nx, ny, M, L) float16) reflections on the grid at height z, without
        the vertical images (rendered exactly per emitter position, :meth:`vertical_images`).
        Computed once and cached on disk; ``progress(i, n)`` after each of the n RIRs computed."""
        key = self.grid_key(z_m)
        if key in self._grids:
            return self._grids[key]
        xs, ys = self._grid_axes()
        path = cache_dir() / f"{key}.npy"
        H = _load_grid(path)
        if H is None:
            n = len(xs) * len(ys)
            for i, (ix, iy) in enumerate(np.ndindex(len(xs), len(ys))):
                h = self._rirs(np.array([xs[ix], ys[iy], z_m]), vertical=False)
                if H is None:
                    H = np.zeros((len(xs), len(ys)) + h.shape, dtype=np.float16)
                L = min(h.shape[1], H.shape[-1])
                H[ix, iy, :, :L] = h[:, :L]
                _progress(f"RIR grid z={z_m:.2f} m ({len(xs)}x{len(ys)})", i + 1, n, self.quiet)
                if progress is not None:
                    progress(i + 1, n)
            atomic_write(path, lambda f, H=H: np.save(f, H))
            H = _load_grid(path)
        self._grids[key] = (xs, ys, H)
        return self._grids[key]

    def reflections_at(self, xy: np.ndarray, z_m: float, exact: bool = False, vertical: bool = True) -> np.ndarray:
        """Reflections-only RIRs (M, L) float32 at (x, y, z): exact (cached, every image) or grid
        bilinear (without the vertical images: the caller renders them, see BlockRenderer).
        vertical=False with exact: the exact RIR without the vertical images (what the grid stores)."""
        if exact:
            k = (round(float(xy[0]), 4), round(float(xy[1]), 4), round(z_m, 4), bool(vertical))
            if k not in self._exact:
                self._exact[k] = self._rirs(np.array([*k[:3]]), vertical=vertical)
            return self._exact[k]
        xs, ys, H = self.grid(grid_height(z_m))
        fx = np.clip((xy[0] - xs[0]) / self.grid_spacing_m, 0, len(xs) - 1.000001)
        fy = np.clip((xy[1] - ys[0]) / self.grid_spacing_m, 0, len(ys) - 1.000001)
        ix, iy = int(fx), int(fy)
        wx, wy = fx - ix, fy - iy
        ix1, iy1 = min(ix + 1, len(xs) - 1), min(iy + 1, len(ys) - 1)
        h = ((1 - wx) * (1 - wy) * H[ix, iy].astype(np.float32) + wx * (1 - wy) * H[ix1, iy].astype(np.float32)
             + (1 - wx) * wy * H[ix, iy1].astype(np.float32) + wx * wy * H[ix1, iy1].astype(np.float32))
        return h


def _load_grid(path: Path) -> np.ndarray | None:
    """The cached grid at ``path`` (memory-mapped), or None when absent or unreadable (recomputed)."""
    if not path.exists():
        return None
    try:
        H = np.load(path, mmap_mode="r")
    except (OSError, ValueError, EOFError):
        return None
    return H if H.ndim == 4 else None


# ---------------------------------------------------------------------------------------------
# noise
# ---------------------------------------------------------------------------------------------
class DiffuseNoise:
    """Spherically diffuse pink noise at the mics (coherence sin(kd)/(kd)), per-mic RMS level_pa."""

    def __init__(self, mics_xyz: np.ndarray, fs_hz: int, level_pa: float, seed: int, frame: int = 512):
        self.rng = np.random.default_rng(seed)
        self.frame, self.hop = frame, frame // 2
        self.win = np.sqrt(np.hanning(frame + 1)[:frame])  # sqrt-Hann, sum of squares = 1 at 50 %
        f = np.fft.rfftfreq(frame, 1.0 / fs_hz)
        d = np.linalg.norm(mics_xyz[:, None] - mics_xyz[None], axis=-1)
        G = np.sinc(2.0 * f[:, None, None] * d[None] / C_MPS)  # np.sinc(x) = sin(pi x)/(pi x)
        w, V = np.linalg.eigh(G)
        self.mix = (V * np.sqrt(np.clip(w, 0, None))[:, None, :]).astype(np.complex64)  # (F, M, M)
        shape = 1.0 / np.sqrt(np.maximum(f, 100.0))
        shape[f < 30] = 0.0
        self.shape = shape
        self.M = M = len(mics_xyz)
        self.gain = 1.0
        self._tail = np.zeros((M, frame - self.hop), dtype=np.float32)
        # calibrate the level on a throw-away stream (separate generator: output stays seeded)
        rng, self.rng = self.rng, np.random.default_rng([seed, 7])
        cal = self.block(64 * self.hop)[:, frame:]
        self.gain = level_pa / float(np.sqrt(np.mean(cal.astype(np.float64) ** 2)))
        self.rng = rng
        self._tail[:] = 0.0

    def block(self, n: int) -> np.ndarray:
        """Next n samples (M, n) float32 (n must be a multiple of hop)."""
        k = n // self.hop
        F = self.mix.shape[0]
        Z = (self.rng.standard_normal((k, F, self.M)) + 1j * self.rng.standard_normal((k, F, self.M)))
        # (F, M, M) @ (F, M, k) -> (k, M, F): a batched product (einsum here was 6x slower, same values)
        S = np.matmul(self.mix, Z.astype(np.complex64).transpose(1, 2, 0)).transpose(2, 1, 0) * (self.shape * self.gain).astype(np.float32)
        x = np.fft.irfft(S, n=self.frame, axis=-1) * self.frame * self.win  # (k, M, frame)
        out = np.zeros((self.M, n + self.frame - self.hop), dtype=np.float32)
        out[:, : self._tail.shape[1]] += self._tail
        for i in range(k):
            out[:, i * self.hop : i * self.hop + self.frame] += x[i]
        self._tail = out[:, n:].copy()
        return out[:, :n]


# ---------------------------------------------------------------------------------------------
# emitters and the block renderer
# ---------------------------------------------------------------------------------------------
@dataclass
class Emission:
    """One sound event: signal (n,) Pa at 1 m starting at scenario time t0_s, emitted from
    position_fn(t_s) -> (x_m, y_m) (site frame) at height z_m."""

    source_id: str
    kind: str  # "speech" | "footstep" | "interferer"
    t0_s: float
    signal: np.ndarray
    position_fn: Callable[[float], np.ndarray]
    z_m: float
    static: bool = False

    def t1_s(self, fs_hz: int) -> float:
        return self.t0_s + len(self.signal) / fs_hz


def fractional_delay_gather(sig: np.ndarray, start: int, n: int, delay_samples: np.ndarray,
                            pad: int = 64) -> np.ndarray:
    """y_m[i] = sig[start + i - delay_m] for i < n, band-limited (FFT phase shift of the needed
    segment, zero-padded against wrap-around), zero outside sig. delay_samples: (M,). Returns (M, n)."""
    lo = int(np.floor(delay_samples.min())) - pad  # segment covers sig[start - hi : start + n - lo]
    hi = int(np.ceil(delay_samples.max())) + pad
    a, b = start - hi, start + n - lo
    seg = np.zeros(b - a)
    ia, ib = max(a, 0), min(b, len(sig))
    if ib <= ia:
        return np.zeros((len(delay_samples), n))
    seg[ia - a : ib - a] = sig[ia:ib]
    nfft = 1 << int(np.ceil(np.log2(2 * len(seg))))
    S = np.fft.rfft(seg, nfft)
    adv = hi - delay_samples  # y_m[i] = seg[i + adv_m]
    Y = S[None, :] * _phase_ramp(adv, nfft, len(S))
    return np.fft.irfft(Y, nfft, axis=1)[:, :n]


def fractional_delay_sum(sig: np.ndarray, start: int, n: int, delay_samples: np.ndarray, gains: np.ndarray,
                         pad: int = 64) -> np.ndarray:
    """sum_i gains[i, m] * sig[start + i - delay[i, m]] for i < n: :func:`fractional_delay_gather` of several
    images of one signal at once (one FFT of the segment, one inverse FFT per microphone).
    delay_samples, gains: (I, M). Returns (M, n)."""
    d = np.asarray(delay_samples, dtype=float)
    lo = int(np.floor(d.min())) - pad
    hi = int(np.ceil(d.max())) + pad
    a, b = start - hi, start + n - lo
    ia, ib = max(a, 0), min(b, len(sig))
    if ib <= ia:
        return np.zeros((d.shape[1], n))
    seg = np.zeros(b - a)
    seg[ia - a : ib - a] = sig[ia:ib]
    nfft = 1 << int(np.ceil(np.log2(2 * len(seg))))
    S = np.fft.rfft(seg, nfft)
    I, M = d.shape
    ramps = _phase_ramp((hi - d).ravel(), nfft, len(S)).reshape(I, M, -1)
    g = np.asarray(gains, dtype=float)
    Y = ramps[0] * g[0][:, None]
    for i in range(1, I):
        Y += ramps[i] * g[i][:, None]
    Y *= S[None, :]
    return np.fft.irfft(Y, nfft, axis=1)[:, :n]


def _phase_ramp(adv: np.ndarray, nfft: int, n_bins: int, fine: int = 64) -> np.ndarray:
    """exp(2j pi k adv_m / nfft) for bins k < n_bins: (M, n_bins) complex128. Factored as k = a*fine + b,
    exp(..a*fine..) * exp(..b..), so only M * (n_bins/fine + fine) complex exponentials are evaluated
    (the complex exponential dominated the renderer's time)."""
    n_coarse = -(-n_bins // fine)
    w = (2j * np.pi / nfft) * adv[:, None]
    coarse = np.exp(w * (fine * np.arange(n_coarse))[None])            # (M, A)
    finer = np.exp(w * np.arange(fine)[None])                          # (M, B)
    return (coarse[:, :, None] * finer[:, None, :]).reshape(len(adv), -1)[:, :n_bins]


class BlockRenderer:
    """Sequential block renderer of the 32 microphone signals (state: reflection tails, noise).

    mics_xyz: (M, 3) site frame; emissions: sound events; room: RoomAcoustics or None (anechoic).
    render(n) returns the next n samples (M, n) float32 Pa; ``t_s`` is the time of the next sample.
    """

    def __init__(self, mics_xyz: np.ndarray, fs_hz: int, emissions: list[Emission],
                 room: RoomAcoustics | None = None, noise_spl_db: float | None = None,
                 seed: int = 0, t_start_s: float = 0.0, exact_static: bool = True):
        self.mics = np.asarray(mics_xyz, dtype=np.float64)
        self.fs = int(fs_hz)
        self.emissions = sorted(emissions, key=lambda e: e.t0_s)
        self.room = None if room is None or room.anechoic else room
        self.exact_static = exact_static
        self.noise = None if noise_spl_db is None else DiffuseNoise(self.mics, self.fs, spl_to_pa(noise_spl_db), seed)
        self.sample = int(round(t_start_s * self.fs))
        self._tail = np.zeros((len(self.mics), 0), dtype=np.float32)
        self._static_h: dict[int, np.ndarray] = {}
        self.exact_ids: set[int] = set()  # emissions given exact full reflections (set_exact_reflections)

    @property
    def t_s(self) -> float:
        return self.sample / self.fs

    def _direct(self, e: Emission, s0: int, n: int, images: tuple = ((None, 1.0),)) -> np.ndarray:
        """Direct path (image height None = the emitter's own) or point images ``(z', gain)`` at the
        emitter's (x, y): exact fractional delays at the block's start and end positions, crossfaded."""
        e0 = int(round(e.t0_s * self.fs))
        out = np.zeros((len(self.mics), n))
        ramp = np.arange(n) / n
        for k in (0, n):
            xy = e.position_fn((s0 + k) / self.fs)
            p = np.array([[*xy, e.z_m if z_img is None else z_img] for z_img, _ in images])  # (I, 3)
            d = np.linalg.norm(self.mics[None] - p[:, None], axis=2)  # (I, M)
            g = np.array([gain for _, gain in images])[:, None] / d
            y = fractional_delay_sum(e.signal, s0 - e0, n, d / C_MPS * self.fs, g)
            if e.static:
                return y
            out += y * (ramp if k else 1.0 - ramp)
        return out

    def set_exact_reflections(self, e: Emission, h: np.ndarray) -> None:
        """Give a static emission its exact full reflections RIR (M, L) (vertical images included)."""
        self._static_h[id(e)] = h
        self.exact_ids.add(id(e))

    def _grid_reflections(self, e: Emission) -> bool:
        """True when e's reflections come from the grid (so its vertical images are rendered here)."""
        return not (e.static and self.exact_static) and id(e) not in self.exact_ids

    def _reflections(self, e: Emission, s0: int, n: int, t_mid: float) -> np.ndarray:
        e0 = int(round(e.t0_s * self.fs))
        a, b = max(0, s0 - e0), min(len(e.signal), s0 - e0 + n)
        if b <= a:
            return np.zeros((len(self.mics), 0), dtype=np.float32)
        if e.static and id(e) in self._static_h:
            h = self._static_h[id(e)]
        else:
            h = self.room.reflections_at(np.asarray(e.position_fn(t_mid)), e.z_m,
                                         exact=e.static and self.exact_static)
            if e.static:
                self._static_h[id(e)] = h
        x = np.zeros(n, dtype=np.float32)
        x[a - (s0 - e0): b - (s0 - e0)] = e.signal[a:b]
        L = h.shape[1]
        nfft = 1 << int(np.ceil(np.log2(n + L - 1)))
        Y = np.fft.irfft(np.fft.rfft(h, nfft, axis=1) * np.fft.rfft(x, nfft)[None], nfft, axis=1)
        return Y[:, : n + L - 1].astype(np.float32)

    def render(self, n: int) -> np.ndarray:
        """Next n samples, (M, n) float32 Pa."""
        s0 = self.sample
        t0, t1 = s0 / self.fs, (s0 + n) / self.fs
        M = len(self.mics)
        acc = np.zeros((M, max(n, self._tail.shape[1])), dtype=np.float32)
        acc[:, : self._tail.shape[1]] += self._tail
        max_delay_s = 30.0 / C_MPS
        for e in self.emissions:
            if e.t0_s > t1:
                break
            if e.t1_s(self.fs) + max_delay_s < t0:
                continue
            images = ((None, 1.0),)  # the direct path, and the floor / ceiling images rendered exactly
            if self.room is not None and self._grid_reflections(e):
                images += tuple(self.room.vertical_images(e.z_m))
            acc[:, :n] += self._direct(e, s0, n, images).astype(np.float32)
            if self.room is not None:
                y = self._reflections(e, s0, n, 0.5 * (t0 + t1))
                if y.shape[1] > acc.shape[1]:
                    acc = np.pad(acc, ((0, 0), (0, y.shape[1] - acc.shape[1])))
                acc[:, : y.shape[1]] += y
        out = acc[:, :n].copy()
        self._tail = acc[:, n:].copy()
        if self.noise is not None:
            out += self.noise.block(n)
        self.sample += n
        return out


# ---------------------------------------------------------------------------------------------
# the simulated world -> emissions -> microphone signals
# ---------------------------------------------------------------------------------------------
REF_SPL_DB = 65.0 - 6.02  # background_snr_db is relative to a 65 dB(1 m) talker at 2 m
STEP_LENGTH_M = 0.65


def acoustic_array_config(scenario, array_id: str):
    """The scenario's array placement as an ``agents.acoustic.array.ArrayConfig``."""
    from agents.acoustic.array import ArrayConfig

    a = scenario.array(array_id)
    return ArrayConfig(array_id=a.id, n_mics=a.n_mics, diameter_m=a.diameter_m, sample_rate_hz=a.rate_hz,
                       sound_speed_mps=C_MPS, x_m=a.x_m, y_m=a.y_m, height_m=a.height_m,
                       heading_rad=a.heading_rad)


def installer_localizer(scenario) -> dict:
    """The acoustic localizer settings an installer would write for this scenario's room (the
    ``localizer`` section of an acoustic agent's config): the floor / ceiling echo range cue with the
    room's ceiling height, and the emitter heights of the two sound classes (a voice at a typical
    mouth height ``SPEECH_HEIGHT_M``, footsteps at ``FOOTSTEP_HEIGHT_M``), footsteps told apart as
    short impulsive segments. The simulated talkers speak at their own mouth height (stature minus
    ``MOUTH_BELOW_TOP_M``: 1.63 m for the default 1.75 m person), not at the assumed one: the
    localizer's height scan has to find it. Anechoic rooms (rt60 0) have no echoes: empty."""
    if scenario.room.rt60_s <= 0:
        return {}
    return {"range_cue": "echo", "ceiling_height_m": float(scenario.room.wall_height_m),
            "source_height_m": SPEECH_HEIGHT_M, "impulsive_height_m": FOOTSTEP_HEIGHT_M,
            "impulsive_max_frames": 4}


def room_box(scenario) -> tuple[np.ndarray, tuple[float, float, float]]:
    """Shoebox approximation of the room: (origin_xy (2,), dims (x, y, z) m) of the polygon's bbox."""
    poly = np.asarray(scenario.room.polygon_m, dtype=float)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    return lo, (float(hi[0] - lo[0]), float(hi[1] - lo[1]), float(scenario.room.wall_height_m))


def scenario_voices(scenario) -> list[tuple[str, str]]:
    """(text, espeak-ng voice) of every utterance a scenario renders (intruders and interferer)."""
    out = [(p.voice.text, p.voice.voice) for p in scenario.intruders if p.voice is not None]
    itf = scenario.acoustics.interferer
    if itf is not None and itf.kind == "speech":
        out.append((itf.text, itf.voice))
    return out


def emissions_from_world(world, fs_hz: int, origin_xy=(0.0, 0.0)) -> list[Emission]:
    """Sound events of a World: each intruder's utterances (moving with it) and footsteps (while
    walking, one per step length, static on the floor), and the optional interferer. Positions are
    returned in room coordinates (site minus ``origin_xy``). Deterministic in (scenario, seed)."""
    from agents.sim.binaural import talk_signal
    from agents.sim.world import interpolate_knots, stable_rng

    o = np.asarray(origin_xy, dtype=float)
    sc = world.scenario
    out: list[Emission] = []
    T = world.duration_s
    for p in sc.intruders:
        times, pos = world.timeline(p.id)
        t_end = min(T, p.end_s if p.end_s is not None else T)

        def where(t, times=times, pos=pos):
            return interpolate_knots(times, pos, t)[0] - o

        rng = stable_rng(world.seed, "acoustics", p.id)
        if p.voice is not None:
            v = p.voice
            sig = speech_signal(v.text, v.voice, fs_hz, spl_to_pa(v.level_db))
            t = max(v.start_s, p.start_s)
            while t < t_end:
                out.append(Emission(p.id, "speech", t, sig, where, p.height_m - MOUTH_BELOW_TOP_M))
                if v.repeat_s is None:
                    break
                t += v.repeat_s
        for k, span in enumerate(p.talking):  # what the robot's head hears, the arrays hear too
            n_s = min(span.end_s, t_end) - max(span.start_s, p.start_s)
            if span.lips_only or n_s * fs_hz < 16:
                continue
            sig = talk_signal(world.seed, p.id, k, span.end_s - span.start_s, span.level_db, fs_hz)
            i0 = int(round(max(0.0, p.start_s - span.start_s) * fs_hz))  # not before the person is there
            sig = sig[i0:i0 + int(n_s * fs_hz)].astype(np.float32)
            out.append(Emission(p.id, "speech", span.start_s + i0 / fs_hz, sig, where, p.height_m - MOUTH_BELOW_TOP_M))
        if p.footsteps:
            period = STEP_LENGTH_M / (p.speed_mps * world.speed_factors.get(p.id, 1.0))
            t = p.start_s + 0.1
            while t < t_end:
                _, vel = interpolate_knots(times, pos, t)
                if np.hypot(*vel) > 1e-6:
                    tj = t + rng.uniform(-0.01, 0.01)
                    lvl = spl_to_pa(p.footstep_level_db + rng.uniform(-2.0, 2.0))
                    xy = where(tj)
                    out.append(Emission(p.id, "footstep", tj, footstep_signal(fs_hz, lvl, rng),
                                        lambda t, xy=xy: xy, FOOTSTEP_HEIGHT_M, static=True))
                t += period
    itf = sc.acoustics.interferer
    if itf is not None:
        rng = stable_rng(world.seed, "acoustics", "interferer")
        stop = min(T, itf.stop_s if itf.stop_s is not None else T)
        n = int(max(0.0, stop - itf.start_s) * fs_hz)
        if itf.kind == "speech":
            base = speech_signal(itf.text, itf.voice, fs_hz, spl_to_pa(itf.level_db))
            sig = np.resize(np.concatenate([base, np.zeros(fs_hz // 2, np.float32)]), n)
        elif itf.kind == "tone":
            t = np.arange(n) / fs_hz
            sig = (np.sqrt(2) * spl_to_pa(itf.level_db) * np.sin(2 * np.pi * 440.0 * t)).astype(np.float32)
        else:
            sig = (rng.standard_normal(n) * spl_to_pa(itf.level_db)).astype(np.float32)
        xy = np.array([itf.x_m, itf.y_m]) - o
        out.append(Emission("interferer", "interferer", itf.start_s, sig, lambda t, xy=xy: xy, itf.z_m,
                            static=True))
    return out


class SceneRenderer:
    """Block renderer of one array of a World (the live sim source and ``dps sim render``).

    read(n) -> (n_mics, n) float32 Pa, consecutive blocks from scenario time ``t_start_s``.
    Reflections use the cached RIR grid (``grid_spacing_m``); footsteps use the grid too so
    rendering keeps up with real time.
    """

    def __init__(self, world, array_id: str, t_start_s: float = 0.0, grid_spacing_m: float = 0.75,
                 rt60_s: float | None = None, snr_db: float | None = None, quiet: bool = False,
                 progress: Progress = None):
        from agents.acoustic.array import mic_positions_site

        sc = world.scenario
        self.array = acoustic_array_config(sc, array_id)
        self.fs = self.array.sample_rate_hz
        origin, dims = room_box(sc)
        self.origin = origin
        mics = np.c_[mic_positions_site(self.array) - origin, np.full(self.array.n_mics, self.array.height_m)]
        rt60 = sc.room.rt60_s if rt60_s is None else rt60_s
        say = progress or (lambda text: None)
        if rt60 > 0:
            say("designing the room's absorption")
        room = RoomAcoustics(dims, rt60, mics, self.fs, grid_spacing_m=grid_spacing_m, quiet=quiet) if rt60 > 0 else None
        if not all(speech_cached(t, v) for t, v in scenario_voices(sc)):
            say("rendering the simulated voices (espeak-ng)")
        self.emissions = emissions_from_world(world, self.fs, origin)
        if room is not None:  # precompute (or load) the grids up front, with progress
            heights = sorted({grid_height(e.z_m) for e in self.emissions if e.kind != "interferer"})
            todo = [room.grid_points(z) for z in heights]
            total, done = sum(todo), 0
            for z, n in zip(heights, todo):
                room.grid(z, progress=lambda i, n, d=done: say(
                    f"computing room impulse responses {d + i}/{total} (first start; cached for the next)"))
                done += n
        snr = sc.acoustics.background_snr_db if snr_db is None else snr_db
        from agents.sim.world import stable_rng

        seed = int(stable_rng(world.seed, "noise", array_id).integers(2**31))
        self.renderer = BlockRenderer(mics, self.fs, self.emissions, room, REF_SPL_DB - snr, seed,
                                      t_start_s, exact_static=False)
        self._exact_interferer(room)

    def _exact_interferer(self, room) -> None:
        if room is None:
            return
        for e in self.emissions:
            if e.kind == "interferer":
                self.renderer.set_exact_reflections(e, room.reflections_at(e.position_fn(0.0), e.z_m, exact=True))

    @property
    def t_s(self) -> float:
        return self.renderer.t_s

    def read(self, n: int) -> np.ndarray:
        return self.renderer.render(n)


def render_audio(world, array_id: str, out_dir, block: int = 1024, duration_s: float | None = None,
                 quiet: bool = False) -> dict[str, Path]:
    """Offline rendering for ``dps sim render``: ``<array_id>.wav`` (float32 Pa, n_mics channels),
    ``<array_id>.yaml`` (its ArrayConfig) and ``<array_id>_events.jsonl`` (emitted sound events:
    time, kind, source, room-independent site position at onset). Returns the paths."""
    import soundfile as sf

    from agents.acoustic.array import save_array_yaml

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    import time

    t_wall = time.perf_counter()
    sr = SceneRenderer(world, array_id, quiet=quiet)
    T = world.duration_s if duration_s is None else min(duration_s, world.duration_s)
    n_total = int(T * sr.fs)
    wav = out / f"{array_id}.wav"
    t_render = time.perf_counter()
    with sf.SoundFile(str(wav), "w", samplerate=sr.fs, channels=sr.array.n_mics, subtype="FLOAT") as f:
        done = 0
        while done < n_total:
            n = min(block, n_total - done)
            n_r = -(-n // 256) * 256
            f.write(sr.read(n_r)[:, :n].T)
            done += n
            _progress(f"render {array_id}", done // sr.fs, int(T), quiet or done % (10 * sr.fs) >= block)
    t_done = time.perf_counter()
    yml = out / f"{array_id}.yaml"
    save_array_yaml(sr.array, yml)
    ev = out / f"{array_id}_events.jsonl"
    with open(ev, "w") as f:
        for e in sr.emissions:
            xy = np.asarray(e.position_fn(e.t0_s)) + sr.origin
            f.write(json.dumps({"t_s": round(e.t0_s, 5), "t1_s": round(e.t1_s(sr.fs), 5), "kind": e.kind,
                                "source": e.source_id, "x_m": float(xy[0]), "y_m": float(xy[1]),
                                "z_m": e.z_m}) + "\n")
    if not quiet:
        print(f"{array_id}: {T:.1f} s rendered in {t_done - t_render:.1f} s "
              f"({(t_done - t_render) / max(T, 1e-9):.3f} s per scenario second; setup "
              f"{t_render - t_wall:.1f} s)", file=sys.stderr)
    return {"wav": wav, "array": yml, "events": ev}
