"""Microphone selection and pairing (002 section 4.1, Table 1).

Out of the 32 microphones the 16 facing the source are chosen "on the basis of energetic
considerations": we take the contiguous half circle with the largest summed frame energy
(circular sliding window), numbered 1..16 counter-clockwise as in 002 Fig. 6. The 8 pairs of the
chosen configuration of 002 Table 1 are then formed from those 16 (configuration 5 performed
best in the paper and is the default).

Selection can be re-centred on a first bearing estimate (``select_facing_bearing``): energy
differences across a 30 cm array are only ~1 dB at 2 m, so the localizer picks by energy first
and re-selects around the bearing it found.

Any other array (issue 21: few microphones, odd counts, a centre capsule, linear or irregular layouts)
uses a rule instead of the half circle (``selection_mode``): with fewer than 8 microphones every pair;
otherwise every pair that is informative for the hypothesised direction (``informative_pairs``): a
pair seen end-on (baseline along the direction) carries no bearing, one seen broadside the most, so a
pair is kept when |sin| of the angle between its baseline and the direction, |d tau / d theta| over
its largest value |m_a - m_b| / c, is at least ``min_fraction`` of the best pair's. Short and long
baselines alike are kept (short ones resolve the long ones' ambiguities in reverberation).
"""

from __future__ import annotations

import numpy as np

# 002 Table 1: 1-based indices into the 16 selected microphones.
PAIR_CONFIGS: dict[int, tuple[tuple[int, int], ...]] = {
    1: ((1, 9), (2, 10), (3, 11), (4, 12), (5, 13), (6, 14), (7, 15), (8, 16)),
    2: ((1, 8), (2, 7), (3, 6), (4, 5), (9, 16), (10, 15), (11, 14), (12, 13)),
    3: ((1, 2), (3, 4), (5, 6), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16)),
    4: ((1, 3), (2, 4), (5, 7), (6, 8), (9, 11), (10, 12), (13, 15), (14, 16)),
    5: ((1, 5), (2, 6), (3, 7), (4, 8), (9, 13), (10, 14), (11, 15), (12, 16)),
    # The paper prints 12-15 as the last pair of configuration 6, which would reuse mic 12 and
    # leave 14 out; the pattern of the row (outer pair, inner pair per group of 4) gives 14-15.
    6: ((1, 4), (2, 3), (5, 8), (6, 7), (9, 12), (10, 11), (13, 16), (14, 15)),
    7: ((1, 16), (2, 15), (3, 14), (4, 13), (5, 12), (6, 11), (7, 10), (8, 9)),
    8: ((1, 8), (2, 5), (3, 6), (4, 7), (9, 16), (10, 13), (11, 14), (12, 15)),
}
DEFAULT_CONFIG = 5


def select_facing_energy(energy: np.ndarray, n_select: int = 16) -> np.ndarray:
    """The ``n_select`` contiguous microphones with the largest summed energy (002 4.1).

    energy: (n_mics,) per-microphone frame energy (any linear unit), mics ordered CCW.
    Returns (n_select,) 0-based mic indices, CCW order (paper's mic 1 first).
    """
    energy = np.asarray(energy, dtype=np.float64)
    n = energy.shape[0]
    if not 0 < n_select <= n:
        raise ValueError(f"n_select: {n_select} not in 1..{n}")
    ext = np.concatenate([energy, energy[: n_select - 1]])
    window = np.convolve(ext, np.ones(n_select), mode="valid")[:n]  # window[s] = sum e[s..s+n_select)
    start = int(np.argmax(window))
    return (start + np.arange(n_select)) % n


def select_facing_bearing(
    mic_angles_rad: np.ndarray, bearing_rad: float, n_select: int = 16
) -> np.ndarray:
    """The ``n_select`` contiguous mics centred on ``bearing_rad`` (sensor frame), CCW order."""
    score = np.cos(mic_angles_rad - bearing_rad)  # facing = largest projection on the bearing
    return select_facing_energy(score - score.min() + 1e-9, n_select)


def pair_indices(selected: np.ndarray, config: int = DEFAULT_CONFIG) -> np.ndarray:
    """Pairs of 002 Table 1 as 0-based array mic indices.

    selected: (16,) selected mics in CCW order (paper mic j is ``selected[j-1]``).
    Returns (8, 2) int array, row p = (mic a, mic b) of pair p.
    """
    if config == 0:  # extension: all 120 pairs of the 16 (SRP-like; pairs share microphones)
        sel = np.asarray(selected)
        i, j = np.triu_indices(sel.shape[0], 1)
        return np.stack([sel[i], sel[j]], axis=1)
    if config not in PAIR_CONFIGS:
        raise ValueError(f"pair_config: {config} not one of {sorted(PAIR_CONFIGS)}")
    selected = np.asarray(selected)
    if selected.shape[0] != 16:
        raise ValueError(f"selected: Table 1 pairs need 16 microphones, got {selected.shape[0]}")
    table = np.asarray(PAIR_CONFIGS[config]) - 1
    return selected[table]


def all_pairs(n_mics: int) -> np.ndarray:
    """Every pair (i, j), i < j, of n_mics microphones: (n (n - 1) / 2, 2)."""
    i, j = np.triu_indices(n_mics, 1)
    return np.stack([i, j], axis=1)


def is_paper_ring(n_mics: int, positions_given: bool, layout: str, center_mic: bool) -> bool:
    """The paper's kind of array: a uniform ring (no centre capsule, no explicit positions) of at least 16
    microphones, a multiple of 4 (quarter-circle chords and a contiguous facing half)."""
    return layout == "circular" and not positions_given and not center_mic and n_mics >= 16 and n_mics % 4 == 0


def selection_mode(requested: str, n_mics: int, paper_ring: bool) -> str:
    """The selection rule in force: 'facing_half' (002 4.1, the paper's ring), 'informative' or 'all'.

    requested 'auto': 'all' below 8 microphones, 'facing_half' for the paper's kind of ring, else
    'informative'. 'facing_half' asked of another array falls back to 'informative'."""
    if requested == "auto":
        if n_mics < 8:
            return "all"
        return "facing_half" if paper_ring else "informative"
    if requested == "facing_half" and not paper_ring:
        return "informative"
    return requested


def informative_pairs(mics_m: np.ndarray, pairs: np.ndarray, theta_rad: float, min_fraction: float = 0.3,
                      min_pairs: int = 3) -> np.ndarray:
    """The pairs whose delay moves with the bearing near ``theta_rad`` (sensor frame).

    mics_m: (M, 2 or 3) sensor frame; pairs: (P, 2). Far-field bearing sensitivity of pair (a, b):
    |(m_a - m_b) . u_perp(theta)| / c (the Jacobian of 002 Eq. 6), here over its baseline |m_a - m_b|
    (|sin| of the angle between baseline and direction). Keeps those within ``min_fraction`` of the
    best, and at least ``min_pairs`` (the most sensitive). Returns (P', 2), in the input order."""
    up = np.array([-np.sin(theta_rad), np.cos(theta_rad)])
    d = mics_m[pairs[:, 0], :2] - mics_m[pairs[:, 1], :2]
    sens = np.abs(d @ up) / np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    keep = sens >= min_fraction * sens.max()
    if keep.sum() < min(min_pairs, len(pairs)):
        keep[np.argsort(-sens)[:min_pairs]] = True
    return pairs[keep]
