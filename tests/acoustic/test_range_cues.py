"""Echo ranging (agents/acoustic/localization/range_cues.py): image-source geometry against an independent
computation, range from rendered reverberant scenes against the simulator's truth, and the
fallback to 'bearing' when the emitter class (so its height) is unknown."""

import numpy as np
import pytest
from pydantic import ValidationError

from agents.acoustic.localization import range_cues as rc
from agents.acoustic.array import ArrayConfig, mic_positions_sensor, mic_positions_site
from agents.acoustic.localization.localize import Localizer, LocalizerConfig, sound_class
from agents.sim.acoustics import BlockRenderer, Emission, RoomAcoustics, footstep_signal, spl_to_pa

FS = 16000
ROOM = (6.0, 5.0, 2.6)
ARR = ArrayConfig(x_m=2.2, y_m=2.0, heading_rad=0.4, height_m=1.1)


def test_image_heights_and_echo_delay_match_mirrored_sources():
    """dz of the floor / ceiling images and Eq. (1) equal the path lengths of explicitly mirrored
    3-D sources (independent: mirror the point, measure the distance)."""
    z, za, H = 1.55, 1.1, 2.6
    dzk = rc.image_dz_m(z, za, H)
    mirrored = [-z, 2 * H - z, 2 * H + z, -2 * H + z]  # floor, ceiling, floor+ceiling, ceiling+floor
    np.testing.assert_allclose(np.sort(dzk), np.sort(np.array(mirrored) - za), atol=1e-12)
    r = 2.3
    src, arr = np.array([r, 0.0, z]), np.array([0.0, 0.0, za])
    for zk, dk in zip(mirrored, np.array(mirrored) - za):
        path = np.linalg.norm(np.array([r, 0.0, zk]) - arr) - np.linalg.norm(src - arr)
        assert rc.echo_delay_samples(r, z - za, dk, 343.0, FS) == pytest.approx(path / 343.0 * FS, abs=1e-9)
    # a footstep's floor echo merges with the direct sound and is not used
    assert not np.any(np.isclose(rc.image_dz_m(0.1, za, H), -0.1 - za))


def test_echo_score_peaks_at_the_true_range_on_synthetic_gccs():
    """GCCs built from delta peaks at the exact direct x image lags: the score peaks at the range."""
    mics = mic_positions_sensor(ARR)
    pairs = np.array([(a, b) for a in range(16) for b in range(a + 1, 16)])
    lags = np.arange(-200 * 4, 200 * 4 + 1) / 4.0
    theta, r_true, z = 0.7, 2.9, 1.6
    dz0, dzk = z - ARR.height_m, rc.image_dz_m(z, ARR.height_m, ROOM[2])
    t0 = rc.arrival_samples(theta, np.array([r_true]), dz0, mics, 343.0, FS)[0]
    cc = np.zeros((len(pairs), len(lags)))
    for k in dzk:
        tk = rc.arrival_samples(theta, np.array([r_true]), k, mics, 343.0, FS)[0]
        for lag in (tk[pairs[:, 0]] - t0[pairs[:, 1]], t0[pairs[:, 0]] - tk[pairs[:, 1]]):
            cc[np.arange(len(pairs)), np.round((lag - lags[0]) * 4).astype(int)] += 1.0
    er = rc.echo_range(cc, lags, pairs, mics, theta, z, ARR.height_m, ROOM[2], 343.0, FS, 0.5, 6.0, 0.25)
    assert er.ok and abs(er.r_m - r_true) < 0.03


def _render(src_xy, z, sig, room, seed, noise_db=35.0):
    mics = np.c_[mic_positions_site(ARR), np.full(ARR.n_mics, ARR.height_m)]
    em = Emission("s", "x", 0.0, sig, lambda t: np.asarray(src_xy), z, static=True)
    r = BlockRenderer(mics, FS, [em], room, noise_spl_db=noise_db, seed=seed)
    return np.concatenate([r.render(1024) for _ in range(len(sig) // 1024 + 3)], axis=1)


def _run(x, cfg):
    loc = Localizer(ARR, cfg)
    out = []
    for i in range(0, x.shape[1] - 1023, 1024):
        out += loc.process(x[:, i : i + 1024], i / FS)
    return out + loc.finish()


SOURCES = [(4.6, 3.1), (0.9, 3.6), (3.3, 0.5)]  # 1.6-2.6 m from the array


@pytest.fixture(scope="module")
def room():
    return RoomAcoustics(ROOM, 0.4, np.c_[mic_positions_site(ARR), np.full(ARR.n_mics, ARR.height_m)], FS, quiet=True)


def test_footsteps_ranged_from_the_ceiling_echoes_with_consistent_covariance(room):
    """Rendered footsteps (0.1 m, RT60 0.4 s): the published positions sit within 0.15 m of the
    truth and inside their 99.9 % ellipse; every fix is classified impulsive."""
    cfg = LocalizerConfig(range_cue="echo", ceiling_height_m=ROOM[2], impulsive_max_frames=4)
    rng = np.random.default_rng(3)
    n_pos = 0
    for k, src in enumerate(SOURCES):
        sig = np.zeros(int(1.6 * FS), np.float32)
        for t0 in (0.2, 0.9):
            st = footstep_signal(FS, spl_to_pa(70.0), rng)
            sig[int(t0 * FS) : int(t0 * FS) + len(st)] += st
        fixes = _run(_render(src, 0.1, sig, room, seed=k), cfg)
        assert fixes
        for f in fixes:
            assert f.attrs["source_class"] == "impulsive"
            if f.kind == "position":
                n_pos += 1
                e = f.z - np.asarray(src)
                assert np.hypot(*e) < 0.15, (src, f.z)
                assert e @ np.linalg.solve(f.R, e) < 13.8  # chi2(2) 99.9 %
    assert n_pos >= 4


def test_unknown_class_publishes_bearing_only(room):
    """0.1 s noise bursts: no click (time spread ~27 ms) and, with voiced_min_frames 8, not a long
    voiced segment either (their reverberant segments last 5 frames), so the class is unknown,
    the echo cue is off and only bearings are published."""
    cfg = LocalizerConfig(range_cue="echo", ceiling_height_m=ROOM[2], impulsive_max_frames=4, voiced_min_frames=8)
    rng = np.random.default_rng(5)
    sig = np.zeros(int(1.5 * FS), np.float32)
    for t0 in (0.2, 0.9):
        sig[int(t0 * FS) : int((t0 + 0.1) * FS)] = rng.standard_normal(int(0.1 * FS)) * spl_to_pa(65.0)
    fixes = _run(_render(SOURCES[0], 1.6, sig, room, seed=9), cfg)
    assert fixes
    assert all(f.kind == "bearing" and f.attrs["source_class"] is None for f in fixes)


def test_sound_class_rules_and_config_validation():
    cfg = LocalizerConfig(impulsive_max_frames=4)
    assert sound_class(2, 0.005, cfg) == "impulsive"
    assert sound_class(3, 0.08, cfg) is None
    assert sound_class(9, 0.15, cfg) == "voiced"
    assert sound_class(2, 0.005, LocalizerConfig()) == "voiced"  # classes off: the configured height
    with pytest.raises(ValidationError, match="range_cue"):
        LocalizerConfig(range_cue="drr")
    with pytest.raises(ValidationError, match="ceiling_height_m"):
        LocalizerConfig(ceiling_height_m=0.1)


def test_height_scan_recovers_a_talker_off_the_assumed_mouth_height():
    """Synthetic GCCs of a talker at 1.74 m (0.14 m above the assumed 1.6 m): the floor and ceiling
    echoes split; assuming the height misplaces the range, scanning it finds both (height within 3 cm,
    range within 3 cm). The joint range std with the height estimated is reported."""
    mics = mic_positions_sensor(ARR)
    pairs = np.array([(a, b) for a in range(16) for b in range(a + 1, 16)])
    lags = np.arange(-200 * 4, 200 * 4 + 1) / 4.0
    theta, r_true, z_true, z0 = 0.7, 3.1, 1.74, 1.6
    keep = rc._image_mask(z0, ARR.height_m, ROOM[2])
    dzk = rc._vertical_images(z_true, ARR.height_m, ROOM[2])[keep]
    t0 = rc.arrival_samples(theta, np.array([r_true]), z_true - ARR.height_m, mics, 343.0, FS)[0]
    cc = np.zeros((len(pairs), len(lags)))
    for k in dzk:   # band-limited cross-term peaks (~1 sample wide, as whitened speech GCCs have)
        tk = rc.arrival_samples(theta, np.array([r_true]), k, mics, 343.0, FS)[0]
        for lag in (tk[pairs[:, 0]] - t0[pairs[:, 1]], t0[pairs[:, 0]] - tk[pairs[:, 1]]):
            cc += np.exp(-0.5 * ((lags[None, :] - lag[:, None]) / 0.6) ** 2)
    args = (cc, lags, pairs, mics, theta, z0, ARR.height_m, ROOM[2], 343.0, FS, 0.5, 6.0, 0.25)
    fixed = rc.echo_range(*args, height_std_m=0.06)
    scan = rc.echo_range(*args, height_std_m=0.06, height_search_m=0.15)
    assert abs(fixed.r_m - r_true) > 0.1                      # the assumed height misleads
    assert scan.ok and abs(scan.r_m - r_true) < 0.03 and abs(scan.height_m - z_true) < 0.03
    # joint std: larger than with the height known exactly, smaller than the height error propagated alone
    known = rc.range_std_m(scan.r_m, z_true, ARR.height_m, ROOM[2], 343.0, FS, 0.25, 0.0)
    assumed = rc.range_std_m(scan.r_m, z_true, ARR.height_m, ROOM[2], 343.0, FS, 0.25, 0.06)
    assert known < scan.sigma_r_m < assumed
