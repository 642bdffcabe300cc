"""Simulated binaural audio at the robot's head: the two ear signals of every talker in a room (issue 23, item 2).

Signal model at ear ``e`` (left, right) for the talkers ``k`` that speak:

    y_e(t) = sum_k (h_{e,k} * s_k)(t) + n_e(t)
    h_{e,k}(f) = sum_i g_i exp(-i 2 pi f d_i / c) H_e(f, theta_{e,i})

- Image sources of a shoebox room (pyroomacoustics' image-source model, one energy absorption for every
  surface designed for the wanted RT60, orders up to ``max_order``): image ``i`` of the talker at distance
  ``d_i`` from the head centre with gain ``g_i = beta^order / d_i`` (signals are Pa at 1 m, as in
  :mod:`agents.sim.acoustics`), delayed by a Hann-windowed sinc fractional delay.
- Each image reaches the head from its own direction: its incidence angle on each ear (3-D, the angle between
  the ear's outward axis and the direction of arrival) selects the rigid-sphere transfer function
  ``H_e`` of :func:`agents.robot.head.sphere.sphere_transfer` (Duda and Martens 1998, plane wave), so the level
  difference grows with frequency and azimuth and the interaural delay is the sphere's. Incidences are
  quantised to 1 degree (images are grouped by incidence, each group's impulse train is filtered once).
- ``n_e``: independent white sensor noise per ear at ``noise_spl_db`` (seeded).

Talkers whose ``speaking`` is False move their lips (``signal_pa`` drives the face camera's mouth, see
:func:`mouth_opening`) but make no sound: the "false lip movement" case of seed 000.

Binaural RIRs are cached in memory per (room, head, talker position, fs, radius), so a scene re-rendered with
other signals (or a benchmark sweeping seeds) pays the image-source model once; the image sources are cached per
talker position and the sphere transfer per FFT grid, so that a new head pose (the robot's head turning, a short
block rendered every 0.1 s) costs only the images' delays and one FFT.
Conventions: room frame x, y on the floor, z up (m); the head's azimuth ``heading_deg + pan_deg`` is
counter-clockwise from +x; a talker's azimuth relative to the head is positive to the LEFT (sphere.py's).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.signal import fftconvolve

from agents.robot.head.sphere import DEFAULT_RADIUS_M, SOUND_SPEED_MPS, sphere_transfer

P_REF_PA = 20e-6
SINC_HALF_TAPS = 40  # fractional-delay kernel: 2 * 40 + 1 taps, Hann-windowed sinc (pyroomacoustics' length)
_TABLE_BINS = 129  # sphere transfer sampled on this many bins up to Nyquist, interpolated to the RIR's grid
MAX_ORDER_CAP = 40  # enough images for a T20 RT60 of 0.6 s in a 6 x 5 x 3 m room


@dataclass(frozen=True)
class RoomSpec:
    """A shoebox room: ``dims_m`` (Lx, Ly, Lz) m with its corner at the origin, ``rt60_s`` (0 = anechoic: the
    direct path only), ``max_order`` of the image sources (None: pyroomacoustics' inverse Sabine order, capped
    at ``MAX_ORDER_CAP``)."""

    dims_m: tuple[float, float, float] = (6.0, 5.0, 3.0)
    rt60_s: float = 0.4
    max_order: int | None = None

    def __post_init__(self):
        if len(self.dims_m) != 3 or not all(math.isfinite(d) and d > 0 for d in self.dims_m):
            raise ValueError(f"dims_m: three finite lengths > 0 expected, got {self.dims_m}")
        if not (math.isfinite(self.rt60_s) and 0.0 <= self.rt60_s <= 3.0):
            raise ValueError(f"rt60_s: must be within 0..3 s, got {self.rt60_s}")
        if self.max_order is not None and not 0 <= self.max_order <= 60:
            raise ValueError(f"max_order: must be within 0..60, got {self.max_order}")


@dataclass(frozen=True)
class HeadPose:
    """Where the head is: centre ``(x_m, y_m, z_m)`` in the room frame, the robot's ``heading_deg`` and the head's
    ``pan_deg`` relative to the robot (both counter-clockwise)."""

    x_m: float
    y_m: float
    z_m: float = 1.2
    heading_deg: float = 0.0
    pan_deg: float = 0.0

    @property
    def azimuth_deg(self) -> float:
        """The direction the head faces in the room frame (deg, counter-clockwise from +x)."""
        return self.heading_deg + self.pan_deg


@dataclass(frozen=True)
class Talker:
    """One person of the scene. ``position_m`` (x, y, z of the mouth, room frame, m); ``signal_pa`` (n,) at the
    scene's ``fs_hz`` what the mouth does, Pa at 1 m (None: silent with still lips); ``speaking`` False: false
    lip movement (the lips follow ``signal_pa``, the audio is silent); ``start_s`` delays the signal;
    ``visible`` False: occluded for the camera (still heard)."""

    id: str
    position_m: tuple[float, float, float]
    signal_pa: np.ndarray | None = field(default=None, compare=False, hash=False)
    speaking: bool = True
    start_s: float = 0.0
    visible: bool = True

    @property
    def audible(self) -> bool:
        return self.speaking and self.signal_pa is not None


_FINITE_READONLY: dict[int, weakref.ref] = {}  # id -> the read-only signal found finite (a weak reference)


def _finite_signal(x) -> bool:
    """``x`` is a finite 1-D array. A read-only numpy array (it cannot change) is checked once: a simulator that
    builds a scene with the same whole-scenario signals for every camera frame does not scan them every time."""
    if isinstance(x, np.ndarray) and not x.flags.writeable and x.base is None:
        ref = _FINITE_READONLY.get(id(x))
        if ref is not None and ref() is x:
            return True
        ok = x.ndim == 1 and bool(np.all(np.isfinite(x)))
        if ok:
            if len(_FINITE_READONLY) > 256:
                _FINITE_READONLY.clear()
            _FINITE_READONLY[id(x)] = weakref.ref(x)
        return ok
    return np.ndim(x) == 1 and bool(np.all(np.isfinite(x)))


@dataclass(frozen=True)
class BinauralScene:
    """Everything the renderer needs. ``radius_m`` of the sphere head (ears 2 r apart), ``noise_spl_db`` of the
    sensor noise per ear (None: none)."""

    room: RoomSpec
    head: HeadPose
    talkers: tuple[Talker, ...]
    fs_hz: int = 16000
    radius_m: float = DEFAULT_RADIUS_M
    noise_spl_db: float | None = 20.0

    def __post_init__(self):
        if not 8000 <= int(self.fs_hz) <= 96000:
            raise ValueError(f"fs_hz: must be within 8000..96000, got {self.fs_hz}")
        if not 0.03 <= self.radius_m <= 0.3:
            raise ValueError(f"radius_m: must be within 0.03..0.3 m, got {self.radius_m}")
        ids = [t.id for t in self.talkers]
        if len(set(ids)) != len(ids):
            raise ValueError(f"talkers: ids must be unique, got {ids}")
        for t in self.talkers:
            if t.signal_pa is not None and not _finite_signal(t.signal_pa):
                raise ValueError(f"talkers[{t.id}].signal_pa: a finite 1-D array expected")
            if not (len(t.position_m) == 3 and all(math.isfinite(v) for v in t.position_m)):
                raise ValueError(f"talkers[{t.id}].position_m: three finite coordinates expected")
            if not all(0.0 < v < d for v, d in zip(t.position_m, self.room.dims_m)):
                raise ValueError(f"talkers[{t.id}].position_m: must be inside the room {self.room.dims_m}")
        h = self.head
        if not all(0.0 < v < d for v, d in zip((h.x_m, h.y_m, h.z_m), self.room.dims_m)):
            raise ValueError(f"head: must be inside the room {self.room.dims_m}")


@dataclass
class BinauralRender:
    """The ear signals ``left``, ``right`` (n,) float64 Pa at ``fs_hz`` and the ground truth per talker id:
    ``azimuth_deg`` relative to the head (+ left, -180..180), ``distance_m`` from the head centre,
    ``audible``/``lips_move``/``visible``; ``rt60_measured_s`` of the room's omnidirectional image-source RIR
    (:func:`room_absorption`; nan when anechoic)."""

    left: np.ndarray
    right: np.ndarray
    fs_hz: int
    azimuth_deg: dict[str, float]
    distance_m: dict[str, float]
    audible: dict[str, bool]
    lips_move: dict[str, bool]
    visible: dict[str, bool]
    rt60_measured_s: float


# ---------------------------------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------------------------------
def relative_azimuth_deg(head: HeadPose, xy_m) -> float:
    """Azimuth (deg, -180..180, + left) of the point ``xy_m`` seen from the head."""
    az = math.degrees(math.atan2(xy_m[1] - head.y_m, xy_m[0] - head.x_m)) - head.azimuth_deg
    return (az + 180.0) % 360.0 - 180.0


def left_incidence_deg(head: HeadPose, points_m: np.ndarray) -> np.ndarray:
    """3-D incidence angle (deg, 0..180) on the LEFT ear of sources at ``points_m`` (K, 3); the right ear's is
    180 minus it (its axis is opposite). ``cos theta_left = u . y_head`` for the unit direction ``u``."""
    d = np.asarray(points_m, dtype=float) - np.array([head.x_m, head.y_m, head.z_m])
    a = math.radians(head.azimuth_deg)
    y_head = np.array([-math.sin(a), math.cos(a), 0.0])  # the head's left axis in the room frame
    c = (d @ y_head) / np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


# ---------------------------------------------------------------------------------------------------------------
# room impulse responses
# ---------------------------------------------------------------------------------------------------------------
@lru_cache(maxsize=64)
def room_absorption(dims_m: tuple[float, float, float], rt60_s: float, max_order: int | None,
                    fs_hz: int = 16000, tol: float = 0.05) -> tuple[float, int, float]:
    """(energy absorption, max order, measured RT60 s) of a shoebox for ``rt60_s``.

    Start from pyroomacoustics' inverse Sabine (the order capped at ``MAX_ORDER_CAP``, or ``max_order``), then
    correct ``alpha <- alpha * measured / target`` until the T20 RT60 (``pra.experimental.measure_rt60``) of the
    omnidirectional image-source RIR between two fixed points is within ``tol`` (at most 6 rounds; a truncated
    image set decays too early, so the absorption goes down). Cached in memory."""
    import pyroomacoustics as pra

    alpha, order = pra.inverse_sabine(float(rt60_s), list(dims_m))
    order = int(min(order, MAX_ORDER_CAP)) if max_order is None else int(max_order)
    dims = np.asarray(dims_m, dtype=float)
    src, mic = dims * np.array([0.3, 0.4, 0.55]), dims * np.array([0.65, 0.55, 0.45])
    meas = float("nan")
    for _ in range(6):
        pos, gains = _pra_images(dims_m, float(alpha), order, src, fs_hz)
        meas = float(pra.experimental.measure_rt60(_omni(pos, gains, mic, fs_hz), fs_hz, decay_db=20))
        if abs(meas / rt60_s - 1.0) <= tol:
            break
        alpha = float(np.clip(alpha * meas / rt60_s, 0.005, 0.99))
    return float(alpha), order, meas


def _pra_images(dims_m, alpha: float, order: int, src: np.ndarray, fs_hz: int) -> tuple[np.ndarray, np.ndarray]:
    import pyroomacoustics as pra

    shoebox = pra.ShoeBox(list(dims_m), fs=int(fs_hz), materials=pra.Material(alpha), max_order=order,
                          air_absorption=False)
    shoebox.add_source(src)
    shoebox.add_microphone(np.asarray(dims_m, dtype=float) / 2.0)  # the image model needs a microphone; unused
    shoebox.image_source_model()
    s = shoebox.sources[0]
    gains = np.asarray(s.damping, dtype=float).reshape(-1, s.images.shape[1])[0]
    return np.asarray(s.images, dtype=float).T, gains


def _omni(pos: np.ndarray, gains: np.ndarray, point: np.ndarray, fs_hz: int) -> np.ndarray:
    """Omnidirectional RIR (L,) at ``point`` of image sources (linear-interpolated delays, gain / distance)."""
    dist = np.linalg.norm(pos - point, axis=1)
    delay = dist / SOUND_SPEED_MPS * fs_hz
    out = np.zeros(int(np.ceil(delay.max())) + 2)
    i0 = np.floor(delay).astype(int)
    w = delay - i0
    np.add.at(out, i0, gains / dist * (1 - w))
    np.add.at(out, i0 + 1, gains / dist * w)
    return out


def image_sources(room: RoomSpec, source_m, fs_hz: int) -> tuple[np.ndarray, np.ndarray]:
    """Image sources of ``source_m`` in ``room``: positions (K, 3) m and pressure gains ``beta^order`` (K,)
    (pyroomacoustics' image-source model with :func:`room_absorption`; only the direct source when anechoic)."""
    src = np.asarray(source_m, dtype=float)
    if room.rt60_s <= 0:
        return src[None, :], np.ones(1)
    pos, gains = _image_sources_cached(room, tuple(float(v) for v in src), int(fs_hz))
    return pos.copy(), gains.copy()


@lru_cache(maxsize=64)
def _image_sources_cached(room: RoomSpec, source_m: tuple[float, float, float], fs_hz: int):
    """The images of a talker standing at ``source_m``, computed once (the head turning or walking past needs new
    binaural RIRs of the same images)."""
    alpha, order, _ = room_absorption(tuple(map(float, room.dims_m)), float(room.rt60_s), room.max_order)
    return _pra_images(room.dims_m, alpha, order, np.asarray(source_m, dtype=float), fs_hz)


def _ear_delay_s(theta_deg: np.ndarray, radius_m: float) -> np.ndarray:
    """Woodworth's arrival time at an ear relative to the head centre for incidence ``theta_deg``: ``-(a/c) cos
    theta`` on the lit side, ``(a/c)(theta - pi/2)`` in the shadow (the creeping wave). Removed from the table
    before interpolation so that what is interpolated varies slowly with frequency."""
    th = np.radians(np.asarray(theta_deg, dtype=float))
    return np.where(th <= np.pi / 2, -np.cos(th), th - np.pi / 2) * radius_m / SOUND_SPEED_MPS


@lru_cache(maxsize=8)
def _sphere_table(fs_hz: int, radius_m: float) -> np.ndarray:
    """Left-ear sphere transfer (181, _TABLE_BINS) for incidence 0..180 deg on a coarse grid up to Nyquist, with
    the ear's Woodworth delay removed (``exp(+i 2 pi f tau)``)."""
    f = np.linspace(0.0, fs_hz / 2.0, _TABLE_BINS)
    th = np.arange(181.0)
    tau = _ear_delay_s(th, radius_m)
    return sphere_transfer(f[None, :], th[:, None], radius_m) * np.exp(2j * np.pi * f[None, :] * tau[:, None])


def _transfer_on_grid(fs_hz: int, radius_m: float, theta_idx: np.ndarray, n_bins: int) -> np.ndarray:
    """Sphere transfer of the incidences ``theta_idx`` (J,) on an rFFT grid of ``n_bins`` (J, n_bins): linear
    interpolation (real and imaginary parts) of :func:`_sphere_table`, the ear's delay put back exactly (rows of
    :func:`_transfer_table`, computed once per grid: a turning head needs new RIRs every block)."""
    return _transfer_table(int(fs_hz), float(radius_m), int(n_bins))[np.asarray(theta_idx, dtype=int)]


@lru_cache(maxsize=8)
def _transfer_table(fs_hz: int, radius_m: float, n_bins: int) -> np.ndarray:
    """:func:`_transfer_on_grid` of every incidence 0..180 deg (181, n_bins)."""
    theta_idx = np.arange(181)
    tab = _sphere_table(int(fs_hz), float(radius_m))[theta_idx]
    x = np.linspace(0.0, _TABLE_BINS - 1.0, n_bins)
    i0 = np.minimum(np.floor(x).astype(int), _TABLE_BINS - 2)
    w = x - i0
    f = np.linspace(0.0, fs_hz / 2.0, n_bins)
    tau = _ear_delay_s(theta_idx, radius_m)
    return (tab[:, i0] * (1.0 - w) + tab[:, i0 + 1] * w) * np.exp(-2j * np.pi * f[None, :] * tau[:, None])


def binaural_rir(room: RoomSpec, head: HeadPose, source_m, fs_hz: int = 16000,
                 radius_m: float = DEFAULT_RADIUS_M) -> np.ndarray:
    """Binaural room impulse response (2, L) float64 of a source at ``source_m``: row 0 the left ear, row 1 the
    right; time 0 = emission, input Pa at 1 m. Cached in memory (see the module docstring for the model)."""
    key = (room, head, tuple(round(float(v), 6) for v in source_m), int(fs_hz), round(float(radius_m), 6))
    return _binaural_rir_cached(*key).copy()


@lru_cache(maxsize=128)
def _binaural_rir_cached(room, head, source_m, fs_hz, radius_m) -> np.ndarray:
    pos, gains = image_sources(room, source_m, fs_hz)
    centre = np.array([head.x_m, head.y_m, head.z_m])
    dist = np.linalg.norm(pos - centre, axis=1)
    if np.any(dist <= radius_m * 1.5):
        raise ValueError("source_m: too close to the head (inside 1.5 head radii)")
    amp = gains / dist
    delay = dist / SOUND_SPEED_MPS * fs_hz
    theta = np.rint(left_incidence_deg(head, pos)).astype(int)
    n_len = int(np.ceil(delay.max())) + 2 * SINC_HALF_TAPS + 64
    n_fft = 1 << int(np.ceil(np.log2(n_len)))
    # windowed-sinc fractional delays, one impulse train per incidence group
    groups, inv = np.unique(theta, return_inverse=True)
    k = np.arange(-SINC_HALF_TAPS, SINC_HALF_TAPS + 1)
    base = np.floor(delay).astype(int)
    frac = delay - base
    taps = np.sinc(k[None, :] - frac[:, None]) * (0.5 + 0.5 * np.cos(np.pi * (k[None, :] - frac[:, None])
                                                                    / (SINC_HALF_TAPS + 1)))
    trains = np.zeros((len(groups), n_fft))
    cols = base[:, None] + k[None, :] + SINC_HALF_TAPS  # shifted by the kernel half-length (removed below)
    np.add.at(trains, (np.repeat(inv, k.size), cols.ravel()), (amp[:, None] * taps).ravel())
    spec = np.fft.rfft(trains, axis=1)  # (G, B)
    n_bins = spec.shape[1]
    shift = np.exp(2j * np.pi * np.arange(n_bins) * SINC_HALF_TAPS / n_fft)  # undo the half-kernel offset
    h_left = _transfer_on_grid(fs_hz, radius_m, groups, n_bins)
    h_right = _transfer_on_grid(fs_hz, radius_m, 180 - groups, n_bins)
    out = np.fft.irfft(np.stack([(h_left * spec).sum(axis=0), (h_right * spec).sum(axis=0)]) * shift, n_fft,
                       axis=1)
    return out[:, :n_len]


# ---------------------------------------------------------------------------------------------------------------
# rendering
# ---------------------------------------------------------------------------------------------------------------
def render_binaural(scene: BinauralScene, duration_s: float | None = None, seed: int = 0) -> BinauralRender:
    """The two ear signals of ``scene`` (see the module docstring) for ``duration_s`` (None: until the last
    talker's signal ends, reverberation included). Deterministic from (scene, seed)."""
    fs = int(scene.fs_hz)
    parts = []
    for t in scene.talkers:
        if not t.audible:
            continue
        rir = binaural_rir(scene.room, scene.head, t.position_m, fs, scene.radius_m)
        x = np.asarray(t.signal_pa, dtype=float)
        parts.append((int(round(t.start_s * fs)), fftconvolve(rir, x[None, :], axes=1)))
    if duration_s is None:
        ends = [s + p.shape[1] for s, p in parts] + [int(round((t.start_s * fs))) + len(t.signal_pa)
                                                    for t in scene.talkers if t.signal_pa is not None]
        n = max(ends) if ends else fs
    else:
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s: must be > 0, got {duration_s}")
        n = int(round(duration_s * fs))
    out = np.zeros((2, n))
    for start, p in parts:
        if start < n:
            m = min(n - start, p.shape[1])
            out[:, start:start + m] += p[:, :m]
    if scene.noise_spl_db is not None:
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 23])
        out += rng.standard_normal(out.shape) * P_REF_PA * 10.0 ** (scene.noise_spl_db / 20.0)
    head = scene.head
    rt60 = float("nan")
    if scene.room.rt60_s > 0:
        rt60 = room_absorption(tuple(map(float, scene.room.dims_m)), float(scene.room.rt60_s), scene.room.max_order)[2]
    return BinauralRender(
        left=out[0], right=out[1], fs_hz=fs,
        azimuth_deg={t.id: relative_azimuth_deg(head, t.position_m) for t in scene.talkers},
        distance_m={t.id: float(np.linalg.norm(np.subtract(t.position_m, (head.x_m, head.y_m, head.z_m))))
                    for t in scene.talkers},
        audible={t.id: t.audible for t in scene.talkers},
        lips_move={t.id: t.signal_pa is not None for t in scene.talkers},
        visible={t.id: t.visible for t in scene.talkers},
        rt60_measured_s=rt60,
    )


# ---------------------------------------------------------------------------------------------------------------
# signals and lips
# ---------------------------------------------------------------------------------------------------------------
def talk_signal(seed: int, person_id: str, k: int, duration_s: float, level_db: float, fs_hz: int) -> np.ndarray:
    """The sound of a person's ``k``-th stretch of talking (scenario ``talking``; issue 23): the seeded
    speech-like signal (n,) Pa at 1 m at ``level_db`` SPL. The one definition the robot's ears and the static
    arrays both render, so that everyone in the room hears the same voice."""
    from agents.sim.world import stable_rng

    level_pa = 20e-6 * 10.0 ** (level_db / 20.0)
    return speech_like_signal(duration_s, fs_hz, stable_rng(seed, "talk", person_id, str(k)), level_pa)


def speech_like_signal(duration_s: float, fs_hz: int, rng: np.random.Generator, level_pa: float = 0.05,
                       syllable_s: tuple[float, float] = (0.12, 0.35), pause_s: tuple[float, float] = (0.05, 0.4),
                       f0_hz: tuple[float, float] = (95.0, 220.0)) -> np.ndarray:
    """A seeded speech-like signal (n,) Pa at 1 m: syllables (harmonic complex on a gliding f0 plus 10 % noise,
    shaped by a Hann envelope and a pre-emphasis) separated by pauses, RMS over the syllables ``level_pa``
    (0.05 Pa = 68 dB SPL at 1 m, conversational). Broadband like speech (harmonics up to Nyquist / 2)."""
    n = int(round(duration_s * fs_hz))
    out = np.zeros(n)
    t0 = int(rng.uniform(*pause_s) * fs_hz)
    f_base = rng.uniform(*f0_hz)
    while t0 < n:
        m = int(rng.uniform(*syllable_s) * fs_hz)
        m = min(m, n - t0)
        if m < 16:
            break
        tt = np.arange(m) / fs_hz
        f0 = f_base * (1.0 + 0.15 * rng.uniform(-1, 1)) * (1.0 + 0.1 * (tt / max(tt[-1], 1e-9) - 0.5))
        phase = 2 * np.pi * np.cumsum(f0) / fs_hz
        n_h = int(fs_hz / 4 / f0.max())
        amps = 1.0 / np.arange(1, n_h + 1) ** 0.7
        syl = (amps[:, None] * np.sin(np.arange(1, n_h + 1)[:, None] * phase[None, :])).sum(axis=0)
        syl /= np.sqrt(np.mean(syl ** 2)) + 1e-12
        syl += 0.1 * rng.standard_normal(m)
        out[t0:t0 + m] = syl * np.hanning(m) * rng.uniform(0.6, 1.0)
        t0 += m + int(rng.uniform(*pause_s) * fs_hz)
    out = np.append(out[0], np.diff(out) * 0.5 + out[1:] * 0.5)  # mild pre-emphasis
    frame = max(1, int(0.02 * fs_hz))
    fe = np.mean(out[: n // frame * frame].reshape(-1, frame) ** 2, axis=1)
    voiced = fe > fe.max() * 1e-3 if fe.size else np.zeros(0, bool)
    rms = math.sqrt(float(np.mean(fe[voiced]))) if voiced.any() else 1.0
    return out * (level_pa / rms)


def speech_envelope_db(signal_pa: np.ndarray, fs_hz: int, frame_s: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Frame times (F,) s (frame centres) and levels (F,) dB SPL of ``signal_pa`` in ``frame_s`` frames."""
    frame = max(1, int(round(frame_s * fs_hz)))
    x = np.asarray(signal_pa, dtype=float)
    n_fr = len(x) // frame
    rms = np.sqrt(np.mean(x[: n_fr * frame].reshape(n_fr, frame) ** 2, axis=1) + (P_REF_PA ** 2) * 1e-3)
    return (np.arange(n_fr) + 0.5) * frame / fs_hz, 20.0 * np.log10(rms / P_REF_PA)


def mouth_opening(talker: Talker, fs_hz: int, t_s, range_db: float = 30.0) -> np.ndarray:
    """How open the talker's mouth is at times ``t_s`` (any shape, scene seconds): 0 closed .. 1 wide open.

    The 20 ms speech envelope of ``signal_pa`` (also for a false lip movement, whose signal is only mouthed),
    ``range_db`` below its loudest frame mapping to 0, interpolated in time; 0 before ``start_s``, after the
    signal and for a talker without a signal."""
    t = np.asarray(t_s, dtype=float)
    curve = mouth_curve(talker, fs_hz, range_db)
    if curve is None:
        return np.zeros_like(t)
    return np.interp(t - talker.start_s, *curve, left=0.0, right=0.0)


def mouth_curve(talker: Talker, fs_hz: int, range_db: float = 30.0) -> tuple[np.ndarray, np.ndarray] | None:
    """The opening curve of :func:`mouth_opening`: frame times (F,) s from the signal's start and openings (F,)
    0..1; None for a talker without a signal (or one shorter than 40 ms). A renderer that draws the same talker
    in many frames computes it once."""
    if talker.signal_pa is None or len(talker.signal_pa) < fs_hz * 0.04:
        return None
    tc, lev = speech_envelope_db(talker.signal_pa, fs_hz)
    return tc, np.clip((lev - (lev.max() - range_db)) / range_db, 0.0, 1.0)


def active_segments(talker: Talker, fs_hz: int, seg_start_s, seg_s: float, range_db: float = 20.0) -> np.ndarray:
    """Ground truth of speaker activity per segment (S,) bool: the talker is audible and its own dry signal has a
    20 ms frame within ``range_db`` of its loudest inside ``[start, start + seg_s)`` (scene seconds)."""
    starts = np.asarray(seg_start_s, dtype=float)
    if not talker.audible:
        return np.zeros(len(starts), bool)
    tc, lev = speech_envelope_db(talker.signal_pa, fs_hz)
    tc = tc + talker.start_s
    loud = lev > lev.max() - range_db
    return np.array([bool(np.any(loud[(tc >= s) & (tc < s + seg_s)])) for s in starts])


def benchmark_scene(seed: int, rt60_s: float, n_talkers: int, false_lip: bool = False, duration_s: float = 4.0,
                    fs_hz: int = 16000, azimuth_range_deg: float = 60.0, min_separation_deg: float = 20.0,
                    distance_m: tuple[float, float] = (1.5, 2.5), occluded: int = 0,
                    room: tuple[float, float, float] = (6.0, 5.0, 3.0), head_z_m: float = 1.2) -> BinauralScene:
    """A seeded scene for the benchmark (issue 23, item 8): ``n_talkers`` (1-3) speaking talkers plus, with
    ``false_lip``, one silent talker moving its lips, at azimuths within +-``azimuth_range_deg`` of the head, at
    least ``min_separation_deg`` apart, ``distance_m`` away, mouths at 1.6 m; the head at the middle of the room
    (``head_z_m`` high: below the mouths, two ears hear the lateral angle ``asin(cos(elevation) sin(azimuth))``,
    slightly less than the azimuth) facing +y; the first ``occluded`` speaking talkers are hidden from the camera. Talker ids are
    ``t0``, ``t1``, ... and ``lips`` for the false lip movement."""
    if not 1 <= n_talkers <= 3:
        raise ValueError(f"n_talkers: must be within 1..3, got {n_talkers}")
    if not 0 <= occluded <= n_talkers:
        raise ValueError(f"occluded: must be within 0..n_talkers, got {occluded}")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 2308])
    head = HeadPose(room[0] / 2.0, room[1] * 0.3, float(head_z_m), heading_deg=90.0)
    n = n_talkers + (1 if false_lip else 0)
    for _ in range(1000):
        az = rng.uniform(-azimuth_range_deg, azimuth_range_deg, n)
        if n == 1 or np.min(np.abs(np.subtract.outer(az, az))[~np.eye(n, dtype=bool)]) >= min_separation_deg:
            break
    else:
        raise ValueError("min_separation_deg: no placement found (too many talkers for the range)")
    talkers = []
    for k in range(n):
        d = rng.uniform(*distance_m)
        a = math.radians(head.azimuth_deg + az[k])
        pos = (head.x_m + d * math.cos(a), head.y_m + d * math.sin(a), 1.6)
        sig = speech_like_signal(duration_s, fs_hz, rng)
        if k < n_talkers:
            talkers.append(Talker(f"t{k}", pos, sig, speaking=True, visible=k >= occluded))
        else:
            talkers.append(Talker("lips", pos, sig, speaking=False))
    return BinauralScene(RoomSpec(dims_m=room, rt60_s=rt60_s), head, tuple(talkers), fs_hz)
