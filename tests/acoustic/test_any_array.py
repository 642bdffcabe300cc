"""Any microphone array (issue 21): every sample array of deploy/arrays/ localizes an anechoic source,
odd counts with a centre capsule use all pairs, linear arrays state their front-back ambiguity, and a
degenerate pair geometry is a "no fix, reason" while the stream goes on."""

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from agents.acoustic.array import (ArrayConfig, linear_axis_rad, load_array_yaml, mic_positions_sensor_3d,
                                   mic_positions_site, site_to_sensor)
from agents.acoustic.localization.localize import Localizer, LocalizerConfig, array_mode
from agents.acoustic.localization.selection import all_pairs, informative_pairs
from agents.sim.acoustics import BlockRenderer, Emission, spl_to_pa

FS = 16000
ARRAYS = sorted(Path(__file__).resolve().parents[2].joinpath("deploy", "arrays").glob("*.yaml"))


def _mics_3d(arr):
    p = mic_positions_sensor_3d(arr)
    return np.c_[mic_positions_site(arr), arr.height_m + p[:, 2]]


def _render(arr, bursts, seed, noise_db=30.0):
    """bursts: [(site xy, t0_s)] of 0.35 s white-noise bursts at 65 dB SPL, 1.5 m high; anechoic."""
    rng = np.random.default_rng(seed)
    ems = []
    n = int(0.35 * FS)
    for k, (src, t0) in enumerate(bursts):
        sig = (rng.standard_normal(n) * spl_to_pa(65.0)).astype(np.float32)
        ems.append(Emission(f"s{k}", "speech", t0, sig, (lambda s: lambda t: np.asarray(s))(src), 1.5, static=True))
    r = BlockRenderer(_mics_3d(arr), FS, ems, None, noise_spl_db=noise_db, seed=seed)
    dur = max(t0 for _, t0 in bursts) + 0.6
    return np.concatenate([r.render(1024) for _ in range(int(dur * FS) // 1024 + 1)], axis=1)


def _run(arr, x, cfg):
    loc = Localizer(arr, cfg)
    out = []
    for i in range(0, x.shape[1], 1024):
        out += loc.process(x[:, i : i + 1024], i / FS)
    return out + loc.finish(), loc


def _true_bearing(arr, src):
    q = site_to_sensor(np.asarray(src), arr)
    return float(np.arctan2(q[1], q[0]))


def _fix_bearing(f, arr):
    if f.kind == "bearing":
        return float(f.z[0])
    q = site_to_sensor(f.z, arr)
    return float(np.arctan2(q[1], q[0]))


def _err(a, b):
    return abs(float(np.angle(np.exp(1j * (a - b)))))


@pytest.mark.parametrize("path", ARRAYS, ids=[p.stem for p in ARRAYS])
def test_every_sample_array_locates_an_anechoic_source_within_2_deg(path):
    arr = load_array_yaml(path).model_copy(update=dict(channel_map=None, n_channels=None, x_m=2.0, y_m=2.5,
                                                       heading_rad=0.3))
    linear = linear_axis_rad(arr) is not None
    # front half-plane sources for the linear array (y > 0 in the sensor frame), all around otherwise
    srcs = [(4.0, 4.2), (0.5, 4.0), (3.5, 3.0)] if linear else [(4.0, 4.2), (0.3, 3.4), (1.0, 0.8)]
    x = _render(arr, [(s, 0.1 + 0.6 * k) for k, s in enumerate(srcs)], seed=7)
    fixes, _ = _run(arr, x, LocalizerConfig(source_height_m=1.5))
    assert len(fixes) >= len(srcs), [f.t for f in fixes]
    for f in fixes:
        k = min(int((f.t - 0.1) // 0.6), len(srcs) - 1)
        err = np.rad2deg(_err(_fix_bearing(f, arr), _true_bearing(arr, srcs[k])))
        assert err < 2.0, (path.stem, k, err)
        assert np.sqrt(f.R[0, 0] if f.kind == "bearing" else np.trace(f.R)) > 0
        assert f.attrs.get("front_back_ambiguous", False) == linear


def test_seven_mics_with_centre_capsule_use_all_pairs():
    arr = ArrayConfig(n_mics=7, diameter_m=0.0926, center_mic=True, sample_rate_hz=FS)
    p = mic_positions_sensor_3d(arr)
    assert np.allclose(p[6], 0.0) and np.allclose(np.linalg.norm(p[:6, :2], axis=1), 0.0463)
    assert array_mode(arr, LocalizerConfig()) == "all"
    src = (2.0, 1.2)
    x = _render(arr, [(src, 0.1)], seed=3)
    fixes, _ = _run(arr, x, LocalizerConfig(source_height_m=1.5))
    assert fixes
    for f in fixes:
        assert f.attrs["n_pairs"] == 21 and f.attrs["n_mics_used"] == 7
        assert np.rad2deg(_err(_fix_bearing(f, arr), _true_bearing(arr, src))) < 2.0


def test_informative_pairs_drop_end_on_pairs():
    arr = ArrayConfig(n_mics=8, layout="linear", spacing_m=0.04)
    mics = mic_positions_sensor_3d(arr)
    pr = all_pairs(8)
    assert len(informative_pairs(mics, pr, np.pi / 2)) == 28  # broadside: every pair moves with the bearing
    end_on = informative_pairs(mics, pr, 0.05)  # near end-fire: all alike small, still all kept
    assert len(end_on) == 28
    ring = ArrayConfig(n_mics=12, layout="circular", diameter_m=0.2, first_mic_angle_rad=0.1)
    assert array_mode(ring, LocalizerConfig()) == "informative"  # 12 mics: not the paper's kind of ring
    kept = informative_pairs(mic_positions_sensor_3d(ring), all_pairs(12), 0.0, 0.3)
    assert 12 < len(kept) < 66


def test_linear_array_states_front_back_ambiguity_and_mirror():
    arr = ArrayConfig(n_mics=4, layout="linear", spacing_m=0.05, sample_rate_hz=FS)
    back = (1.5, -2.0)  # behind the axis (y < 0): published as its mirror in front, the truth as mirror
    x = _render(arr, [(back, 0.1)], seed=5)
    fixes, _ = _run(arr, x, LocalizerConfig(source_height_m=1.5))
    assert fixes
    tb = _true_bearing(arr, back)
    for f in fixes:
        assert f.kind == "bearing" and f.attrs["front_back_ambiguous"] is True
        assert np.sin(f.z[0]) >= 0.0
        assert np.rad2deg(_err(f.attrs["mirror_bearing_rad"], tb)) < 2.0
        assert np.rad2deg(_err(f.z[0], -tb)) < 2.0


def test_degenerate_geometry_is_no_fix_with_reason_and_the_stream_goes_on():
    """A source exactly end-on to a linear array: every pair's delay is stationary in the bearing, the
    Fisher information of the bearing is singular. No fix, a reason; the next burst (broadside) is fixed."""
    arr = ArrayConfig(n_mics=4, layout="linear", spacing_m=0.05, sample_rate_hz=FS)
    endfire, broadside = (6.0, 0.0), (0.0, 3.0)
    x = _render(arr, [(endfire, 0.1), (broadside, 0.7)], seed=9, noise_db=20.0)
    fixes, loc = _run(arr, x, LocalizerConfig(source_height_m=1.5))
    assert any(k.startswith("bearing unobservable") for k in loc.no_fix), dict(loc.no_fix)
    late = [f for f in fixes if f.t > 0.65]
    assert late and all(np.rad2deg(_err(f.z[0], np.pi / 2)) < 2.0 for f in late)


@pytest.mark.parametrize("kw,field", [
    (dict(layout="irregular"), "positions_m"),
    (dict(n_mics=3, positions_m=[(0.0, 0.0), (0.0, 0.0005), (0.0, 0.0)]), "positions_m"),
    (dict(n_mics=2, center_mic=True), "n_mics"),
    (dict(n_mics=1), "n_mics"),
])
def test_bad_array_configs_name_the_field(kw, field):
    with pytest.raises(ValidationError, match=field):
        ArrayConfig(**kw)


def test_odd_count_and_3d_positions_accepted(tmp_path):
    from agents.acoustic.array import save_array_yaml

    arr = ArrayConfig(n_mics=5, layout="irregular", sample_rate_hz=FS,
                      positions_m=[(0.05, 0.0, 0.0), (0.0, 0.05, 0.02), (-0.05, 0.0, 0.0), (0.0, -0.05, 0.02),
                                   (0.0, 0.0, 0.04)])
    save_array_yaml(arr, tmp_path / "a.yaml")
    assert load_array_yaml(tmp_path / "a.yaml") == arr
    src = (1.2, 2.0)
    x = _render(arr, [(src, 0.1)], seed=11)
    fixes, _ = _run(arr, x, LocalizerConfig(source_height_m=1.5))
    assert fixes and all(np.rad2deg(_err(_fix_bearing(f, arr), _true_bearing(arr, src))) < 2.0 for f in fixes)


def test_second_peak_ratio_of_a_two_lobe_response():
    from agents.acoustic.localization.localize import _THETA_GRID, second_peak

    th = _THETA_GRID
    lobe = lambda c, w: np.exp(-0.5 * (np.angle(np.exp(1j * (th - c))) / w) ** 2)  # noqa: E731
    s = 1.0 + lobe(0.5, 0.2) + 0.6 * lobe(-2.0, 0.2)
    ratio, off = second_peak(s, int(np.argmax(s)), None)
    assert abs(ratio - 0.6) < 0.03 and abs(np.angle(np.exp(1j * (off - (-2.5))))) < np.deg2rad(2.0)
    one = 1.0 + lobe(0.5, 0.2)
    assert second_peak(one, int(np.argmax(one)), None)[0] < 0.05
    # a linear array's mirror lobe (axis 0: theta -> -theta) is not a second direction
    mir = 1.0 + lobe(0.5, 0.2) + lobe(-0.5, 0.2) * 0.99
    assert second_peak(mir, int(np.argmax(mir)), 0.0)[0] < 0.05
