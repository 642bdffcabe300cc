"""Training samples for the localization network from recordings at a grid of emitter positions plus
virtual shifted positions (002 Fig. 9). The recordings come from the caller: the simulator renders them in
the deployment room (agents/sim/acoustic_tools.py ``make_dataset``, behind ``dps acoustic train``).

For every grid point p ("big points") the caller gives a short recording at the array (in simulation:
image-source reflections at the exact position, diffuse noise). Virtual positions p' ("small points")
reuse that recording with each channel shifted by the extra propagation delay (|p' - m| - |p - m|) / c
and scaled by |p - m| / |p' - m|, as the paper did with its real recordings. Each recording is cut into
localization windows; each window gives one sample: the 8 MCSP delays of the chosen Table 1
configuration -> the emitter position in the arc frame (see agents/acoustic/localization/nn.py).
"""

from __future__ import annotations

import numpy as np

from agents.acoustic.array import ArrayConfig, rotation, site_to_sensor
from agents.acoustic.localization.localize import localize_frames
from agents.acoustic.localization.nn import NNModel
from agents.acoustic.settings import LocalizerConfig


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


def virtual_offsets(step_m: float, n_virtual: int) -> list[np.ndarray]:
    """Offsets (2,) m of the virtual positions around a grid point: (0, 0) (the point itself), then
    ``n_virtual`` points at ``step_m`` evenly spread on a circle (002 Fig. 9 "small points")."""
    return [np.zeros(2)] + [step_m * np.array([np.cos(a), np.sin(a)])
                            for a in 2 * np.pi * (np.arange(n_virtual) + 0.5) / max(n_virtual, 1)]


def window_samples(cfg: LocalizerConfig, fs_hz: float) -> int:
    """Samples of one localization window: whole frames, about ``cfg.window_s``."""
    return cfg.frame_len * max(1, int(round(cfg.window_s * fs_hz / cfg.frame_len)))


def recording_samples(x: np.ndarray, array: ArrayConfig, mics_xyz: np.ndarray, p_xy: np.ndarray,
                      offsets: list[np.ndarray], dims_m, cfg: LocalizerConfig, source_height_m: float = 1.6,
                      pair_config: int = 5, origin_xy=(0.0, 0.0)) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Training samples of one recording ``x (M, n)`` of an emitter at grid point ``p_xy`` (site frame, m).

    mics_xyz (M, 3): the microphones in the room frame (site minus ``origin_xy``, m), as rendered;
    offsets: :func:`virtual_offsets`; virtual positions closer than 0.1 m to a wall of the room
    ``dims_m`` are skipped. Each virtual recording (:func:`shift_to_virtual`) is cut into localization
    windows; each window gives the 8 MCSP delays (s) of Table 1 configuration ``pair_config`` and the
    position in the arc frame (m, agents/acoustic/localization/nn.py). Returns (features, targets)."""
    fs, c = array.sample_rate_hz, array.sound_speed_mps
    o = np.asarray(origin_xy, dtype=float)
    win = window_samples(cfg, fs)
    p_room = p_xy - o
    p3 = np.array([*p_room, source_height_m])
    feats, targets = [], []
    for off in offsets:
        q = p_xy + off
        if np.any(q - o < 0.1) or np.any(q - o > np.asarray(dims_m[:2]) - 0.1):
            continue
        xq = x if not off.any() else shift_to_virtual(x, mics_xyz, p3, np.array([*(q - o), source_height_m]), fs, c)
        for s0 in range(0, xq.shape[1] - win + 1, win):
            frames = np.stack([xq[:, i : i + cfg.frame_len] for i in range(s0, s0 + win, cfg.frame_len)])
            fx = localize_frames(frames, array, cfg, 0.0, feature_pair_config=pair_config)
            if fx is None or "nn_delays" not in fx.attrs:
                continue
            rot = NNModel.arc_rotation_rad(np.array([fx.attrs["arc_start"]]), array)
            feats.append(fx.attrs["nn_delays"])
            targets.append(rotation(-rot) @ site_to_sensor(q, array))
    return feats, targets
