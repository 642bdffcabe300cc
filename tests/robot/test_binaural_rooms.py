"""Seed 000's localizer with two talkers in a reverberant room (issue 23's two-talker floor) and its peak
refinement on the high channels (``binaural_bob``'s module docstring)."""

from __future__ import annotations

import math

import numpy as np
import pytest

FS = 16000


def test_refine_peaks_moves_to_the_sharp_curves_maximum_within_range():
    from agents.robot.head.binaural import AZIMUTH_GRID_DEG, refine_peaks
    az = AZIMUTH_GRID_DEG
    sharp = np.exp(-0.5 * ((az - 46.3) / 1.5) ** 2) + 0.8 * np.exp(-0.5 * ((az + 20.0) / 1.5) ** 2)
    out = refine_peaks([(40.5, 2.0), (-20.4, 1.0)], sharp, 7.5)
    assert out[0][0] == pytest.approx(46.3, abs=0.3) and out[0][1] == 2.0     # moved, strength kept
    assert out[1][0] == pytest.approx(-20.0, abs=0.3)
    # the range bounds the move: 46.3 is 11 deg away from 35, so the peak goes only to the range's end
    assert refine_peaks([(35.0, 1.0)], sharp, 5.0)[0][0] == pytest.approx(40.0, abs=1e-9)
    # nothing to refine on: the peak stays
    assert refine_peaks([(10.0, 1.0)], np.zeros(181), 7.5) == [(10.0, 1.0)]
    assert refine_peaks([(10.0, 1.0)], np.full(181, np.nan), 7.5) == [(10.0, 1.0)]
    assert refine_peaks([(10.0, 1.0)], sharp, 0.0) == [(10.0, 1.0)]


def _two_talkers_in_a_room(rt60_s: float, azimuths_deg, dur_s: float = 3.0):
    """Two synthetic voiced talkers (those of ``test_binaural``'s anechoic two-talker test: 120 and 210 Hz,
    syllables out of phase, the second 3 dB quieter; 0.05 Pa) 1.5 and 1.8 m from the head in a 6 x 5 x 3 m room
    (``agents.sim.binaural``: image sources through the rigid-sphere head)."""
    from agents.sim.binaural import BinauralScene, HeadPose, RoomSpec, Talker, render_binaural
    from tests.robot.test_binaural import voiced
    a = voiced(dur_s, 120.0, seed=11) * 0.1
    b = voiced(dur_s, 210.0, seed=12, syllable_hz=2.3, phase=1.3) * 0.1 * 10 ** (-3 / 20)
    head = HeadPose(3.0, 2.5, 1.6, 0.0, 0.0)
    talkers = []
    for k, (az, r, x) in enumerate(zip(azimuths_deg, (1.5, 1.8), (a, b))):
        q = math.radians(az)
        talkers.append(Talker(f"t{k}", (head.x_m + r * math.cos(q), head.y_m + r * math.sin(q), 1.6), x))
    ren = render_binaural(BinauralScene(RoomSpec((6.0, 5.0, 3.0), rt60_s), head, tuple(talkers), FS),
                          duration_s=dur_s, seed=1)
    return ren, [ren.azimuth_deg[t.id] for t in talkers], [a, b]


def _window_errors(ren, truth, dry, **cfg_kw) -> list[float]:
    """Per 1 s window where both talkers speak (as bench_binaural: >= 10 % of their mean window energy): the
    larger of the two talkers' distances to the nearest of the window's two strongest peaks (deg)."""
    from agents.robot.head.binaural import BinauralConfig
    from agents.robot.head.localize import make_localizer
    loc = make_localizer(BinauralConfig(method="bob", integration_s=1.0, **cfg_kw))
    peaks, times = [], []
    for i in range(0, len(ren.left), 1600):                     # 0.1 s blocks, as the head's agent feeds it
        out = loc.process(ren.left[i:i + 1600], ren.right[i:i + 1600])
        peaks += out.peaks
        times.append(out.times_s)
    t = np.concatenate(times)
    n_w = int(len(ren.left) / FS)
    e = np.array([[np.sum(x[w * FS:(w + 1) * FS] ** 2) for w in range(n_w)] for x in dry])
    active = (e >= 0.1 * e.mean(axis=1, keepdims=True)).all(axis=0)
    errs = []
    for w in np.flatnonzero(active):
        j = int(np.searchsorted(t, w + 1 - 0.005 + 1e-9)) - 1
        top = [p[0] for p in peaks[j][:2]]
        errs.append(max(min(abs(a - x) for a in top) if top else 90.0 for x in truth))
    return errs


@pytest.mark.parametrize("azimuths", [(-35.0, 20.0), (-30.0, 15.0)])
def test_two_reverberant_talkers_both_found_within_5_deg(azimuths):
    """RT60 0.4 s: in every 1 s window where both speak, both talkers are within 5 deg of the two strongest
    peaks. Without the refinement (``refine_min_hz: 0``) one window reports a talker 7-10 deg off, its peak
    pulled toward the other talker by the low channels' shared lobes. (At RT60 0.6 s these steady synthetic
    voices are lost in some windows with or without the refinement; bench_binaural measures real speech.)"""
    ren, truth, dry = _two_talkers_in_a_room(0.4, azimuths)
    errs = _window_errors(ren, truth, dry)
    assert len(errs) == 3, errs
    assert max(errs) <= 5.0, errs
    plain = _window_errors(ren, truth, dry, refine_min_hz=0.0)
    assert max(plain) > 5.0, plain
