"""Simulator acoustics (issue 4): anechoic delays equal 002 Eq. 6, RT60 as designed, determinism, cache."""

import numpy as np
import pytest

from agents.acoustic.array import ArrayConfig, mic_positions_site
from agents.acoustic.localization.geometric import tdoa_eq6_samples
from agents.sim.acoustics import (BlockRenderer, DiffuseNoise, Emission, RoomAcoustics, spl_to_pa)

FS = 16000


def _mics(arr):
    return np.c_[mic_positions_site(arr), np.full(arr.n_mics, arr.height_m)]


def _render(mics, sig, src_xy, z, room=None, noise_db=None, seed=0, n_blocks=None):
    em = Emission("s", "speech", 0.05, sig, lambda t: np.asarray(src_xy), z, static=True)
    r = BlockRenderer(mics, FS, [em], room, noise_spl_db=noise_db, seed=seed)
    n_blocks = n_blocks or (len(sig) // 1024 + 3)
    return np.concatenate([r.render(1024) for _ in range(n_blocks)], axis=1)


@pytest.mark.parametrize("src", [(4.2, 3.1), (0.9, 1.2), (2.6, 4.4)])
def test_anechoic_delay_equals_eq6_within_one_sample(src):
    arr = ArrayConfig(x_m=2.5, y_m=2.0, heading_rad=0.4, height_m=1.2)
    mics = _mics(arr)
    rng = np.random.default_rng(3)
    sig = rng.standard_normal(8000).astype(np.float32)
    x = _render(mics, sig, src, 1.2)  # same height: 2-D geometry of Eq. 6 is exact
    for a, b in [(0, 16), (3, 11), (7, 8), (20, 30)]:
        # plain time-domain cross-correlation (independent of the MCSP code)
        xa, xb = x[a].astype(np.float64), x[b].astype(np.float64)
        cc = np.correlate(xa, xb, mode="full")
        lag = int(np.argmax(cc)) - (len(xb) - 1)  # xa(t) ~ xb(t - lag)
        eq6 = tdoa_eq6_samples(np.asarray(src) - [arr.x_m, arr.y_m], mics[[a], :2] - [arr.x_m, arr.y_m],
                               mics[[b], :2] - [arr.x_m, arr.y_m], 343.0, FS)[0]
        assert abs(lag - eq6) <= 1


def test_anechoic_level_is_one_over_distance():
    arr = ArrayConfig(x_m=1.0, y_m=1.0)
    mics = _mics(arr)
    sig = (np.random.default_rng(0).standard_normal(16000) * spl_to_pa(70)).astype(np.float32)
    x = _render(mics, sig, (3.0, 1.0), 1.2)
    d = np.linalg.norm(mics[0] - [3.0, 1.0, 1.2])
    rms = np.sqrt(np.mean(x[0, 2000:15000].astype(np.float64) ** 2))
    assert rms == pytest.approx(spl_to_pa(70) / d, rel=0.05)


@pytest.mark.parametrize("rt60", [0.25, 0.5])
def test_rt60_measured_on_rendered_rir(rt60, tmp_path, monkeypatch):
    import pyroomacoustics as pra

    monkeypatch.setenv("DPS_CACHE_DIR", str(tmp_path))
    arr = ArrayConfig(n_mics=8, x_m=2.0, y_m=1.5, diameter_m=0.3)
    mics = _mics(arr)
    room = RoomAcoustics((5.0, 4.0, 2.7), rt60, mics, FS, max_order_cap=12)
    src = np.array([3.8, 2.9, 1.6])
    h = room.reflections_at(src[:2], src[2], exact=True)[0].astype(np.float64)
    d = np.linalg.norm(mics[0] - src)
    h[int(round(d / 343.0 * FS))] += 1.0 / d  # add the direct path
    meas = pra.experimental.measure_rt60(h, FS, decay_db=30)
    assert meas == pytest.approx(rt60, rel=0.12)
    # inverse Sabine alone overshoots: the corrected absorption is larger
    alpha_sabine, _ = pra.inverse_sabine(rt60, [5.0, 4.0, 2.7])
    assert room.absorption > alpha_sabine


def test_grid_cache_round_trip_and_interpolation(tmp_path, monkeypatch):
    monkeypatch.setenv("DPS_CACHE_DIR", str(tmp_path))
    arr = ArrayConfig(n_mics=4, x_m=1.5, y_m=1.5, diameter_m=0.3)
    mics = _mics(arr)
    room = RoomAcoustics((3.0, 3.0, 2.5), 0.2, mics, FS, grid_spacing_m=1.0, max_order_cap=6, quiet=True)
    xs, ys, H = room.grid(1.6)  # grids exist at 0.1 + 0.5 k m
    files = list((tmp_path / "rir").glob("*.npy"))
    assert len(files) == 1
    room2 = RoomAcoustics((3.0, 3.0, 2.5), 0.2, mics, FS, grid_spacing_m=1.0, max_order_cap=6, quiet=True)
    h_grid = room2.reflections_at(np.array([xs[1], ys[0]]), 1.55)  # nearest grid height: 1.6
    h_exact = room2.reflections_at(np.array([xs[1], ys[0]]), 1.6, exact=True, vertical=False)
    assert np.allclose(h_grid, h_exact, atol=2e-3 * np.abs(h_exact).max())  # float16 storage
    other = RoomAcoustics((3.0, 3.0, 2.5), 0.3, mics, FS, grid_spacing_m=1.0, max_order_cap=6, quiet=True)
    assert other.grid_key(1.6) != room.grid_key(1.6)


def test_same_seed_same_signals_diffuse_noise_level():
    arr = ArrayConfig(n_mics=8)
    mics = _mics(arr)
    sig = np.random.default_rng(1).standard_normal(4000).astype(np.float32)
    a = _render(mics, sig, (2.0, 1.0), 1.5, noise_db=40.0, seed=7, n_blocks=6)
    b = _render(mics, sig, (2.0, 1.0), 1.5, noise_db=40.0, seed=7, n_blocks=6)
    c = _render(mics, sig, (2.0, 1.0), 1.5, noise_db=40.0, seed=8, n_blocks=6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    n = DiffuseNoise(mics, FS, spl_to_pa(50.0), seed=2)
    x = np.concatenate([n.block(1024) for _ in range(40)], axis=1).astype(np.float64)
    assert np.sqrt(np.mean(x**2)) == pytest.approx(spl_to_pa(50.0), rel=0.1)
    # diffuse field: neighbours (11.5 cm) are more coherent than opposite microphones (30 cm), sin(kd)/kd.
    # Band 156-470 Hz: theory about 0.94 vs 0.65 there (measured 0.94 vs 0.64-0.68 on seeds 2-7). In the
    # 47-312 Hz band this test used before, theory itself gives a difference of 0.10, the margin it asked
    # for: a fresh install failed it with 0.982 vs 0.884.
    X = np.fft.rfft(x.reshape(8, -1, 1024), axis=-1)[..., 10:30]
    def coh(i, j):
        return np.abs((X[i] * np.conj(X[j])).mean()) / np.sqrt((np.abs(X[i]) ** 2).mean() * (np.abs(X[j]) ** 2).mean())
    assert coh(0, 1) > 0.85 and coh(0, 4) < 0.8 and coh(0, 1) > coh(0, 4) + 0.2, (coh(0, 1), coh(0, 4))


def _room_small(tmp_path, monkeypatch):
    monkeypatch.setenv("DPS_CACHE_DIR", str(tmp_path))
    arr = ArrayConfig(n_mics=4, x_m=1.5, y_m=1.5, diameter_m=0.3)
    mics = _mics(arr)
    return mics, RoomAcoustics((3.0, 3.0, 2.5), 0.2, mics, FS, grid_spacing_m=1.0, max_order_cap=6, quiet=True)


def test_vertical_images_are_pra_images(tmp_path, monkeypatch):
    """The floor / ceiling images rendered apart are exactly pra's: their heights and gains match the
    image sources pyroomacoustics computes in the same room with absorbing walls."""
    import pyroomacoustics as pra

    _, room = _room_small(tmp_path, monkeypatch)
    z = 1.55
    mine = sorted((round(zi, 9), round(g, 9)) for zi, g in room.vertical_images(z))
    walls = ("east", "west", "north", "south")
    pr = pra.ShoeBox(room.dims_m, fs=FS, max_order=2,
                     materials={k: pra.Material(1.0 if k in walls else room.absorption) for k in (*walls, "floor", "ceiling")})
    pr.add_source([1.0, 2.0, z])
    pr.add_microphone_array(np.array([[1.5], [1.5], [1.2]]))
    pr.image_source_model()
    src = pr.sources[0]
    theirs = sorted((round(float(p[2]), 9), round(float(d), 9)) for p, d, o in
                    zip(src.images.T, src.damping[0], src.orders) if d > 0 and o > 0)
    assert len(mine) == 4 and np.allclose(mine, theirs, atol=1e-6)


def test_grid_plus_exact_vertical_images_equals_exact_rendering_at_a_node(tmp_path, monkeypatch):
    """A moving-source rendering (grid reflections without the vertical images + those images rendered
    exactly) equals the exact full-RIR rendering at a grid node, within the float16 grid storage and the
    two fractional-delay filters (pra's windowed sinc vs our FFT shift) on a signal band-limited to 5 kHz."""
    from scipy.signal import butter, sosfiltfilt

    mics, room = _room_small(tmp_path, monkeypatch)
    xs, ys, _ = room.grid(1.6)
    at = np.array([xs[1], ys[2]])
    sig = sosfiltfilt(butter(8, 5000, fs=FS, output="sos"), np.random.default_rng(4).standard_normal(6000))
    out = []
    for exact in (True, False):
        em = Emission("s", "speech", 0.05, sig.astype(np.float32), lambda t: at, 1.6, static=True)
        r = BlockRenderer(mics, FS, [em], room, exact_static=exact)
        out.append(np.concatenate([r.render(1024) for _ in range(12)], axis=1).astype(np.float64))
    ref, grid = out
    err = np.sqrt(np.mean((grid - ref) ** 2)) / np.sqrt(np.mean(ref**2))
    assert err < 0.01, err
    # and without the separate images the grid alone misses them (so the test can fail)
    em = Emission("s", "speech", 0.05, sig.astype(np.float32), lambda t: at, 1.6, static=True)
    r = BlockRenderer(mics, FS, [em], room, exact_static=False)
    r.room = None
    direct = np.concatenate([r.render(1024) for _ in range(12)], axis=1).astype(np.float64)
    h = room.reflections_at(at, 1.6)
    n = direct.shape[1]
    only_grid = direct + np.stack([np.pad(np.convolve(np.r_[np.zeros(int(0.05 * FS)), sig], h[m]), (0, n))[:n]
                                   for m in range(len(mics))])
    assert np.sqrt(np.mean((only_grid - ref) ** 2)) / np.sqrt(np.mean(ref**2)) > 10 * err


def test_moving_emitter_floor_echo_at_its_own_position(tmp_path, monkeypatch):
    """Between grid nodes a moving emitter's floor echo arrives at the delay of its own image source
    (not a blend of the nodes'): a click's echo peak in (rendering - direct path) at mic 0."""
    mics, room = _room_small(tmp_path, monkeypatch)
    xs, ys, _ = room.grid(0.1)
    at = np.array([xs[0] + 0.5, ys[1] + 0.5])     # mid-cell
    click = np.zeros(400)
    click[10] = 1.0
    em = Emission("s", "footstep", 0.0, click.astype(np.float32), lambda t: at, 0.1)   # static=False
    r = BlockRenderer(mics, FS, [em], room)
    y = np.concatenate([r.render(256) for _ in range(8)], axis=1).astype(np.float64)
    r0 = BlockRenderer(mics, FS, [Emission("s", "footstep", 0.0, click.astype(np.float32), lambda t: at, 0.1)], None)
    y0 = np.concatenate([r0.render(256) for _ in range(8)], axis=1).astype(np.float64)
    z_img, g = [v for v in room.vertical_images(0.1) if abs(v[0] + 0.1) < 1e-9][0]   # the floor image
    d_img = np.linalg.norm(mics[0] - [*at, z_img])
    k = 10 + d_img / 343.0 * FS
    seg = (y - y0)[0]
    w = np.arange(int(k) - 3, int(k) + 5)
    assert abs(w[np.argmax(np.abs(seg[w]))] - k) <= 1.0
    assert np.max(np.abs(seg[w])) == pytest.approx(g / d_img, rel=0.35)   # a fractional-delay sinc peak


def test_simulated_acoustic_agents_get_the_rooms_echo_settings():
    """`dps sim` writes each acoustic agent's localizer from the scenario's room (ceiling = wall height,
    the simulator's emitter heights); the file validates as the agent's config; anechoic: no echo cue."""
    from agents.acoustic.main import AcousticAgentConfig
    from agents.sim.acoustics import FOOTSTEP_HEIGHT_M, SPEECH_HEIGHT_M, installer_localizer
    from agents.sim.runner import agent_config
    from agents.sim.scenario import load_scenario
    from agents.sim.source import SimSourceConfig

    sc = load_scenario("two_arrays")
    src = SimSourceConfig(scenario="two_arrays", seed=0, t0_unix=0.0, sensor="array1")
    cfg = AcousticAgentConfig.model_validate(agent_config("acoustic", "array1", "array1", "lab", {}, src))
    loc = cfg.localizer
    assert loc.range_cue == "echo" and loc.ceiling_height_m == sc.room.wall_height_m
    assert (loc.source_height_m, loc.impulsive_height_m) == (SPEECH_HEIGHT_M, FOOTSTEP_HEIGHT_M)
    assert loc.impulsive_max_frames > 0
    assert installer_localizer(sc.model_copy(update={"room": sc.room.model_copy(update={"rt60_s": 0.0})})) == {}
    assert "localizer" not in agent_config("vision", "cam1", "cam1", "lab", {}, src)
