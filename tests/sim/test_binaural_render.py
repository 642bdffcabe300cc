"""The binaural renderer (agents/sim/binaural.py, issue 23 item 2) against the sphere head model and the geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from agents.robot.head.sphere import itd_s
from agents.sim.binaural import (BinauralScene, HeadPose, RoomSpec, Talker, active_segments, benchmark_scene,
                                 mouth_opening, render_binaural, speech_like_signal)

FS = 16000
HEAD = HeadPose(3.0, 2.5, 1.2, heading_deg=30.0, pan_deg=-10.0)  # faces 20 deg in the room frame


def _at(az_deg: float, dist_m: float = 2.0, head: HeadPose = HEAD) -> tuple[float, float, float]:
    a = math.radians(head.azimuth_deg + az_deg)
    return (head.x_m + dist_m * math.cos(a), head.y_m + dist_m * math.sin(a), head.z_m)


def _noise(seed: int = 1, n: int = FS) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal(n) * 0.05


def _anechoic(az_deg: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = render_binaural(BinauralScene(RoomSpec(rt60_s=0.0), HEAD, (Talker("a", _at(az_deg), x),), FS,
                                      noise_spl_db=None))
    return r.left, r.right


def _ild_db(left, right, lo_hz, hi_hz) -> float:
    sos = butter(4, [lo_hz, hi_hz], "bandpass", fs=FS, output="sos")
    return 10 * np.log10(np.sum(sosfiltfilt(sos, left) ** 2) / np.sum(sosfiltfilt(sos, right) ** 2))


def _gcc_phat_s(left, right, lo_hz, hi_hz, up: int = 16) -> float:
    """Arrival at the right ear minus at the left (s), GCC-PHAT in a band, interpolated ``up`` times."""
    n = len(left)
    G = np.conj(np.fft.rfft(left, 2 * n)) * np.fft.rfft(right, 2 * n)
    f = np.fft.rfftfreq(2 * n, 1 / FS)
    G /= np.abs(G) + 1e-12
    G[(f < lo_hz) | (f > hi_hz)] = 0
    cc = np.fft.irfft(G, 2 * n * up)
    m = int(0.001 * FS * up)
    cc = np.concatenate([cc[-m:], cc[: m + 1]])
    return (np.argmax(cc) - m) / (FS * up)


BANDS = ((200, 500), (1000, 2000), (3000, 6000))


def test_ild_grows_with_frequency_and_azimuth():
    x = _noise()
    ilds = {az: [_ild_db(*_anechoic(az, x), lo, hi) for lo, hi in BANDS] for az in (0, 20, 45, 70, -45)}
    assert all(abs(v) < 0.1 for v in ilds[0])  # straight ahead: no level difference
    for az in (20, 45, 70):
        low, mid, high = ilds[az]
        assert 0 < low < mid < high, (az, ilds[az])  # the left ear (source side) louder, more so at high f
    highs = [ilds[az][2] for az in (20, 45, 70)]
    assert highs[0] + 2.0 < highs[1] and highs[1] + 2.0 < highs[2], highs  # and with azimuth
    assert ilds[70][2] > 10.0  # the head shadow at 3-6 kHz is > 10 dB at 70 deg
    assert np.allclose(ilds[-45], [-v for v in ilds[45]], atol=0.05)  # mirror symmetry


@pytest.mark.parametrize("az_deg", [-75.0, -30.0, 10.0, 50.0, 85.0])
def test_itd_matches_sphere_itd(az_deg):
    """Above 1.5 kHz the sphere's interaural delay is Woodworth's (sphere.itd_s) within 8 % (+ the 4 us lag
    resolution); at low frequency it is longer (the sphere's 1.5x limit), which is the physics, not a bug."""
    left, right = _anechoic(az_deg, _noise())
    itd = _gcc_phat_s(left, right, 1500, 6000)
    want = itd_s(az_deg)
    assert abs(itd - want) <= 0.08 * abs(want) + 8e-6, (itd, want)
    low = _gcc_phat_s(left, right, 100, 1000)
    assert abs(low) >= abs(want) - 8e-6  # low-frequency ITD not shorter than the high-frequency one


def test_room_rt60_and_reverberant_ild_shrinks():
    x = _noise()
    for rt60 in (0.2, 0.6):
        r = render_binaural(BinauralScene(RoomSpec(rt60_s=rt60), HEAD, (Talker("a", _at(45.0), x),), FS,
                                          noise_spl_db=None))
        assert abs(r.rt60_measured_s / rt60 - 1.0) <= 0.06, r.rt60_measured_s
        # reverberation arrives from everywhere: the level difference is smaller than anechoic, same sign
        dry = _ild_db(*_anechoic(45.0, x), 3000, 6000)
        wet = _ild_db(r.left, r.right, 3000, 6000)
        assert 0.0 < wet < dry - 2.0, (rt60, wet, dry)


def test_several_talkers_superpose_false_lips_are_silent_and_truth_azimuths():
    room = RoomSpec(rt60_s=0.4)
    rng = np.random.default_rng(7)
    a = Talker("a", _at(30.0, 1.8), speech_like_signal(1.0, FS, rng))
    b = Talker("b", _at(-40.0, 2.2), speech_like_signal(1.0, FS, rng), start_s=0.2)
    mute = Talker("m", _at(5.0, 2.0), speech_like_signal(1.0, FS, rng), speaking=False)  # false lip movement
    still = Talker("s", _at(-5.0, 2.5))  # no signal at all
    kw = dict(fs_hz=FS, noise_spl_db=None)
    both = render_binaural(BinauralScene(room, HEAD, (a, b, mute, still), **kw), duration_s=1.5)
    only_a = render_binaural(BinauralScene(room, HEAD, (a,), **kw), duration_s=1.5)
    only_b = render_binaural(BinauralScene(room, HEAD, (b,), **kw), duration_s=1.5)
    assert np.allclose(both.left, only_a.left + only_b.left, atol=1e-12)
    assert np.allclose(both.right, only_a.right + only_b.right, atol=1e-12)
    assert np.max(np.abs(only_b.left[: int(0.2 * FS)])) == 0.0  # b starts at 0.2 s (plus its flight time)
    assert both.azimuth_deg == pytest.approx({"a": 30.0, "b": -40.0, "m": 5.0, "s": -5.0}, abs=1e-9)
    assert both.distance_m["b"] == pytest.approx(2.2, abs=1e-9)
    assert both.audible == {"a": True, "b": True, "m": False, "s": False}
    assert both.lips_move == {"a": True, "b": True, "m": True, "s": False}
    # the mute talker's lips follow the sentence it mouths; the still one's stay shut
    t = np.arange(0.0, 1.0, 0.02)
    o = mouth_opening(mute, FS, t)
    assert o.max() > 0.8 and o.min() == 0.0 and np.all(mouth_opening(still, FS, t) == 0.0)


def test_seeded_noise_and_bad_input():
    sc = BinauralScene(RoomSpec(rt60_s=0.0), HEAD, (Talker("a", _at(0.0), _noise(n=FS // 4)),), FS,
                       noise_spl_db=30.0)
    r1, r2, r3 = render_binaural(sc, seed=3), render_binaural(sc, seed=3), render_binaural(sc, seed=4)
    assert np.array_equal(r1.left, r2.left) and not np.array_equal(r1.left, r3.left)
    with pytest.raises(ValueError, match="rt60_s"):
        RoomSpec(rt60_s=-1.0)
    with pytest.raises(ValueError, match="position_m"):
        BinauralScene(RoomSpec(), HEAD, (Talker("a", (9.0, 1.0, 1.0), None),))
    with pytest.raises(ValueError, match="ids must be unique"):
        BinauralScene(RoomSpec(), HEAD, (Talker("a", _at(0.0)), Talker("a", _at(10.0))))
    with pytest.raises(ValueError, match="signal_pa"):
        BinauralScene(RoomSpec(), HEAD, (Talker("a", _at(0.0), np.array([np.nan, 1.0])),))
    # the finite check of a read-only signal is done once; a writeable one is checked every time
    ok = np.ones(8)
    ok.flags.writeable = False
    BinauralScene(RoomSpec(), HEAD, (Talker("a", _at(0.0), ok),))
    BinauralScene(RoomSpec(), HEAD, (Talker("a", _at(0.0), ok),))
    bad = np.array([1.0, np.inf])
    bad.flags.writeable = False
    w = np.ones(8)
    BinauralScene(RoomSpec(), HEAD, (Talker("a", _at(0.0), w),))
    w[3] = np.nan
    for sig in (bad, w):
        with pytest.raises(ValueError, match="signal_pa"):
            BinauralScene(RoomSpec(), HEAD, (Talker("a", _at(0.0), sig),))


def test_benchmark_scene_and_activity_truth():
    sc = benchmark_scene(3, 0.4, 2, false_lip=True, occluded=1)
    assert [t.id for t in sc.talkers] == ["t0", "t1", "lips"]
    assert [t.audible for t in sc.talkers] == [True, True, False]
    assert [t.visible for t in sc.talkers] == [False, True, True]
    az = [render_binaural(BinauralScene(sc.room, sc.head, (t,), FS, noise_spl_db=None), duration_s=0.1)
          .azimuth_deg[t.id] for t in sc.talkers]
    assert all(abs(a) <= 60.0 for a in az)
    assert min(abs(a - b) for i, a in enumerate(az) for b in az[i + 1:]) >= 20.0
    assert benchmark_scene(3, 0.4, 2, false_lip=True, occluded=1).talkers[0].position_m == sc.talkers[0].position_m
    starts = np.arange(0.0, 4.0, 0.5)
    assert active_segments(sc.talkers[2], FS, starts, 0.5).sum() == 0  # the false lip movement never speaks
    t0 = active_segments(sc.talkers[0], FS, starts, 0.5)
    assert t0.mean() > 0.6
    silent_start = Talker("x", sc.talkers[0].position_m, sc.talkers[0].signal_pa, start_s=10.0)
    assert active_segments(silent_start, FS, starts, 0.5).sum() == 0
    with pytest.raises(ValueError, match="n_talkers"):
        benchmark_scene(0, 0.4, 4)
