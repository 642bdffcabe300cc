"""Training data for the localization network: a grid of simulated emitter positions plus virtual
shifted positions (002 Fig. 9), rendered in the deployment room with agents/sim/acoustics.py.

For every grid point p ("big points") a short signal is rendered at the array (image-source
reflections at the exact position, diffuse noise). Virtual positions p' ("small points") reuse that
recording with each channel shifted by the extra propagation delay (|p' - m| - |p - m|) / c and
scaled by |p - m| / |p' - m|, as the paper did with its real recordings. Each rendering is cut into
localization windows; each window gives one sample: the 8 MCSP delays of the chosen Table 1
configuration -> the emitter position in the arc frame (see agents/acoustic/nn.py).
"""

from __future__ import annotations

import sys

import numpy as np

from agents.acoustic.array import ArrayConfig, mic_positions_site, rotation, site_to_sensor
from agents.acoustic.localize import LocalizerConfig, localize_frames
from agents.acoustic.nn import NNModel


def grid_points(dims_m, array: ArrayConfig, spacing_m: float, range_min_m: float, range_max_m: float,
                wall_margin_m: float = 0.3, origin_xy=(0.0, 0.0)) -> np.ndarray:
    """Site-frame grid points (K, 2) inside the room, within [range_min, range_max] of the array."""
    o = np.asarray(origin_xy, dtype=float)
    xs = np.arange(wall_margin_m, dims_m[0] - wall_margin_m + 1e-9, spacing_m) + o[0]
    ys = np.arange(wall_margin_m, dims_m[1] - wall_margin_m + 1e-9, spacing_m) + o[1]
    P = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    r = np.hypot(P[:, 0] - array.x_m, P[:, 1] - array.y_m)
    return P[(r >= range_min_m) & (r <= range_max_m)]


def shift_to_virtual(x: np.ndarray, mics_xyz: np.ndarray, p_xyz: np.ndarray, q_xyz: np.ndarray,
                     fs_hz: float, c_mps: float) -> np.ndarray:
    """Recording x (M, n) of an emitter at p -> as if emitted at q: per-channel fractional delay
    (|q-m| - |p-m|)/c (FFT phase shift) and gain |p-m|/|q-m| (002 Fig. 9 virtual points)."""
    dp = np.linalg.norm(mics_xyz - p_xyz, axis=1)
    dq = np.linalg.norm(mics_xyz - q_xyz, axis=1)
    n = x.shape[1]
    nfft = 1 << int(np.ceil(np.log2(n + 64)))
    f = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
    Xf = np.fft.rfft(x, nfft, axis=1) * np.exp(-2j * np.pi * f[None] * ((dq - dp) / c_mps)[:, None])
    return (np.fft.irfft(Xf, nfft, axis=1)[:, :n] * (dp / dq)[:, None]).astype(np.float32)


def make_dataset(array: ArrayConfig, dims_m, rt60_s: float, spacing_m: float = 0.5,
                 range_min_m: float = 1.0, range_max_m: float = 5.0, n_virtual: int = 4,
                 virtual_step_m: float | None = None, signal_s: float = 1.0, snr_db: float = 20.0,
                 source_height_m: float = 1.6, loc_cfg: LocalizerConfig | None = None,
                 pair_config: int = 5, seed: int = 0, quiet: bool = False, origin_xy=(0.0, 0.0),
                 signal: str = "speech") -> tuple[np.ndarray, np.ndarray, dict]:
    """Render the grid and extract (features (N, 8) s, xy_arc (N, 2) m, metadata)."""
    from agents.sim.acoustics import BlockRenderer, Emission, RoomAcoustics, speech_signal, spl_to_pa

    rng = np.random.default_rng(seed)
    fs = array.sample_rate_hz
    c = array.sound_speed_mps
    o = np.asarray(origin_xy, dtype=float)
    mics = np.c_[mic_positions_site(array) - o, np.full(array.n_mics, array.height_m)]
    room = RoomAcoustics(tuple(dims_m), rt60_s, mics, fs, quiet=True) if rt60_s > 0 else None
    cfg = loc_cfg or LocalizerConfig(source_height_m=source_height_m)
    n_sig = int(signal_s * fs)
    if signal == "speech":
        base = speech_signal("Vieni qui. Vai al sito A. Prendi l'oggetto B.", "it", fs, spl_to_pa(65.0))
    pts = grid_points(dims_m, array, spacing_m, range_min_m, range_max_m, origin_xy=o)
    step = virtual_step_m if virtual_step_m is not None else spacing_m / 2.0
    offsets = [np.zeros(2)] + [step * np.array([np.cos(a), np.sin(a)])
                               for a in 2 * np.pi * (np.arange(n_virtual) + 0.5) / max(n_virtual, 1)]
    win = cfg.frame_len * max(1, int(round(cfg.window_s * fs / cfg.frame_len)))
    feats, targets = [], []
    for k, p in enumerate(pts):
        if signal == "speech":
            start = int(rng.integers(0, max(1, len(base) - n_sig)))
            sig = base[start : start + n_sig].copy()
        else:
            sig = (rng.standard_normal(n_sig) * spl_to_pa(65.0)).astype(np.float32)
        p_room = p - o
        em = Emission("train", "speech", 0.0, sig, lambda t, q=p_room: q, source_height_m, static=True)
        r = BlockRenderer(mics, fs, [em], room, noise_spl_db=65.0 - 6.02 - snr_db,
                          seed=int(rng.integers(2**31)))
        x = np.concatenate([r.render(1024) for _ in range(-(-n_sig // 1024))], axis=1)
        p3 = np.array([*p_room, source_height_m])
        for off in offsets:
            q = p + off
            if np.any(q - o < 0.1) or np.any(q - o > np.asarray(dims_m[:2]) - 0.1):
                continue
            xq = x if not off.any() else shift_to_virtual(x, mics, p3, np.array([*(q - o), source_height_m]), fs, c)
            for s0 in range(0, xq.shape[1] - win + 1, win):
                frames = np.stack([xq[:, i : i + cfg.frame_len] for i in range(s0, s0 + win, cfg.frame_len)])
                fx = localize_frames(frames, array, cfg, 0.0, feature_pair_config=pair_config)
                if fx is None or "nn_delays" not in fx.attrs:
                    continue
                rot = NNModel.arc_rotation_rad(np.array([fx.attrs["arc_start"]]), array)
                feats.append(fx.attrs["nn_delays"])
                targets.append(rotation(-rot) @ site_to_sensor(q, array))
        if not quiet:
            print(f"\rrendering training grid: {k + 1}/{len(pts)} points, {len(feats)} samples",
                  end="\n" if k + 1 == len(pts) else "", file=sys.stderr, flush=True)
    meta = dict(array=array.model_dump(), room=dict(dims_m=list(map(float, dims_m)), rt60_s=rt60_s,
                origin_xy=o.tolist()), grid=dict(spacing_m=spacing_m, range_min_m=range_min_m,
                range_max_m=range_max_m, n_points=int(len(pts)), n_virtual=n_virtual,
                virtual_step_m=step), signal=signal, snr_db=snr_db, source_height_m=source_height_m)
    return np.asarray(feats), np.asarray(targets), meta
