"""The localizer's fast paths against their plain reference implementations (same equations).

Speed work replaced some computations by equivalent faster ones (agents/acoustic/localization/mcsp.py,
geometric.py, range_cues.py). Each is checked here against the straightforward version on seeded
random data, with explicit tolerances (float32 arithmetic in the fast paths: ~1e-6 relative).
"""

import numpy as np
import pytest

from agents.acoustic.localization import geometric as geo
from agents.acoustic.localization import mcsp
from agents.acoustic.localization import range_cues as rc

FS = 16000.0
C = 343.0


def _ring(n=32, radius_m=0.15):
    a = 2 * np.pi * np.arange(n) / n
    return radius_m * np.c_[np.cos(a), np.sin(a)]


def _spectra(seed, k=5, m=32, n=1024):
    rng = np.random.default_rng(seed)
    return mcsp.spectra(rng.standard_normal((k, m, n)).astype(np.float32))


def _all_pairs_of(sel):
    i, j = np.triu_indices(len(sel), 1)
    return np.stack([sel[i], sel[j]], axis=1)


@pytest.mark.parametrize("pairs_kind", ["all120", "ring32"])
def test_averaged_cross_spectra_equal_mean_of_products(pairs_kind):
    X, _ = _spectra(1)
    pairs = _all_pairs_of(np.arange(5, 21)) if pairs_kind == "all120" else \
        np.stack([np.arange(32), (np.arange(32) + 8) % 32], axis=1)
    ref = (X[:, pairs[:, 0]].astype(np.complex128) * np.conj(X[:, pairs[:, 1]])).mean(axis=0)
    got = mcsp.averaged_cross_spectra(X, pairs)
    assert got.shape == ref.shape
    assert np.abs(got - ref).max() <= 1e-5 * np.abs(ref).max()


@pytest.mark.parametrize("span", [0.0, 120.0])  # direct evaluation at the lags / zero-padded inverse FFT
@pytest.mark.parametrize("average", [True, False])
def test_gcc_paths_equal_eq4_at_each_lag(span, average):
    X, nfft = _spectra(2)
    mics = _ring()
    pairs = _all_pairs_of(np.arange(16))
    lim = mcsp.pair_max_delay_samples(mics, pairs, FS, C)
    params = mcsp.MCSPParams()
    cc, lags, _ = mcsp.mcsp_gcc(X, nfft, pairs, lim, FS, params, average=average, lag_span_samples=span)
    assert (len(lags) <= mcsp.DIRECT_MAX_LAGS) == (span == 0.0)  # both paths are exercised
    Xd = X.astype(np.complex128)
    G = Xd[:, pairs[:, 0]] * np.conj(Xd[:, pairs[:, 1]])
    G = G.mean(axis=0, keepdims=True) if average else G
    W = mcsp.mcsp_weight(G, params.rho)
    lo = max(1, int(np.floor(params.band_hz[0] * nfft / FS)))
    hi = min(nfft // 2, int(np.ceil(params.band_hz[1] * nfft / FS)))
    ref = mcsp.gcc_at_lags(W, lags, nfft, slice(lo, hi + 1))
    ref = ref / (2.0 * np.abs(W[..., lo : hi + 1]).sum(-1) / nfft)[..., None]
    assert cc.shape == ref.shape
    assert np.abs(cc - ref).max() <= 2e-5


@pytest.mark.parametrize("halfwidth", [0.5, 1.0, 1.5])
def test_windowed_peak_picking_equals_full_grid(halfwidth):
    rng = np.random.default_rng(3)
    lags = np.arange(-200, 201) / 4.0
    P = 120
    for _ in range(50):
        cc = rng.standard_normal((1, P, lags.size)).cumsum(-1)
        lim = rng.uniform(3.0, 12.0, P)
        centre = rng.uniform(-14.0, 14.0, P)
        got = mcsp.pick_delays(cc, lags, lim, FS, centre, halfwidth)
        valid = (np.abs(lags)[None] <= lim[:, None]) & (np.abs(lags[None] - centre[:, None]) <= halfwidth)
        none = ~valid.any(axis=1)
        valid[none] = np.abs(lags)[None] <= lim[none, None]
        lag, peak = mcsp.parabolic_peak(cc, lags, np.broadcast_to(valid, cc.shape))
        np.testing.assert_allclose(got[0], np.clip(lag, -lim, lim) / FS, atol=1e-12)
        np.testing.assert_allclose(got[1], peak, atol=1e-12)


def test_sparse_steering_operator_equals_interpolated_sum():
    rng = np.random.default_rng(4)
    lags = np.arange(-60, 61) / 4.0
    cc = rng.standard_normal((120, lags.size)).astype(np.float32)
    tau = rng.uniform(-16.0, 16.0, (300, 120))  # some beyond the grid: clipped alike
    A = mcsp.steering_matrix(tau, lags)
    np.testing.assert_allclose(A @ cc.reshape(-1), mcsp.steered_response(cc, lags, tau), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("theta, rho, dz", [(0.3, 0.5, 0.6), (-2.0, 0.05, 0.0), (1.0, 1.9, -1.2)])
def test_fused_delays_and_jacobian(theta, rho, dz):
    mics = _ring()
    pairs = _all_pairs_of(np.arange(16))
    ma, mb = mics[pairs[:, 0]], mics[pairs[:, 1]]
    tau, J = geo.tdoa_jacobian_polar(theta, rho, ma, mb, C, dz)
    np.testing.assert_allclose(tau, geo.tdoa_polar_s(theta, rho, ma, mb, C, dz), rtol=0, atol=1e-15)
    np.testing.assert_allclose(J, geo.jacobian_polar(theta, rho, ma, mb, C, dz), rtol=1e-9, atol=1e-15)
    e = 1e-6  # and the Jacobian is the derivative of the delays
    fd = np.stack([(geo.tdoa_polar_s(theta + e, rho, ma, mb, C, dz) - geo.tdoa_polar_s(theta - e, rho, ma, mb, C, dz)),
                   (geo.tdoa_polar_s(theta, rho + e, ma, mb, C, dz) - geo.tdoa_polar_s(theta, rho - e, ma, mb, C, dz))],
                  axis=1) / (2 * e)
    np.testing.assert_allclose(J, fd, rtol=1e-4, atol=1e-12)


def test_multi_height_echo_score_equals_one_height_at_a_time():
    rng = np.random.default_rng(5)
    mics = _ring()
    pairs = _all_pairs_of(np.arange(16))
    lags = np.arange(-1100, 1101) / 4.0
    cc = rng.standard_normal((len(pairs), lags.size))
    za, H = 1.2, 2.8
    keep = rc._image_mask(1.6, za, H)
    zs = np.array([1.56, 1.58, 1.60, 1.62, 1.64])
    r = np.arange(2.0, 2.1, 0.01)
    dzk = np.stack([rc._vertical_images(z, za, H)[keep] for z in zs])
    got = rc.echo_score_heights(cc, lags, pairs, mics, 0.7, r, zs - za, dzk, C, FS)
    for i, z in enumerate(zs):
        ref = rc.echo_score(cc, lags, pairs, mics, 0.7, r, z - za, dzk[i], C, FS)
        np.testing.assert_allclose(got[i], ref, rtol=1e-12, atol=1e-12)


def test_vectorised_height_scan_equals_per_height_interpolation():
    rng = np.random.default_rng(6)
    za, H, z0 = 1.2, 2.8, 1.6
    r = np.arange(0.5, 6.0, 0.04)
    keep = rc._image_mask(z0, za, H)
    S_k = rng.standard_normal((int(keep.sum()), r.size))
    zs = z0 + np.arange(-0.15, 0.151, 0.02)
    got = rc.height_scan(S_k, r, z0, za, H, zs, C, FS)
    T0 = rc.echo_delay_samples(r[None], z0 - za, rc._vertical_images(z0, za, H)[keep][:, None], C, FS)
    for iz, z in enumerate(zs):
        Tz = rc.echo_delay_samples(r[None], z - za, rc._vertical_images(z, za, H)[keep][:, None], C, FS)
        ref = np.mean([np.interp(Tz[k], T0[k][::-1], S_k[k][::-1], left=S_k[k].min(), right=S_k[k].min())
                       for k in range(S_k.shape[0])], axis=0)
        np.testing.assert_allclose(got[iz], ref, rtol=1e-12, atol=1e-12)


def test_diffuse_noise_batched_mix_equals_the_einsum_formula():
    """agents/sim/acoustics.py DiffuseNoise.block mixes with a batched product: same samples as the
    einsum of its definition (float32 rounding)."""
    from agents.sim.acoustics import DiffuseNoise

    mics = np.random.default_rng(3).uniform(-0.2, 0.2, (8, 3))
    fast, ref = DiffuseNoise(mics, 16000, 0.02, seed=5), DiffuseNoise(mics, 16000, 0.02, seed=5)
    assert fast.gain == pytest.approx(ref.gain, rel=1e-5)
    for _ in range(3):
        x = fast.block(1024)
        k, F = 1024 // ref.hop, ref.mix.shape[0]
        Z = ref.rng.standard_normal((k, F, ref.M)) + 1j * ref.rng.standard_normal((k, F, ref.M))
        S = np.einsum("fij,kfj->kif", ref.mix, Z.astype(np.complex64)) * (ref.shape * ref.gain)
        y = np.fft.irfft(S, n=ref.frame, axis=-1) * ref.frame * ref.win
        out = np.zeros((ref.M, 1024 + ref.frame - ref.hop))
        out[:, : ref._tail.shape[1]] += ref._tail
        for i in range(k):
            out[:, i * ref.hop: i * ref.hop + ref.frame] += y[i]
        ref._tail = out[:, 1024:].astype(np.float32)
        np.testing.assert_allclose(x, out[:, :1024], rtol=0, atol=1e-5 * np.abs(out).max())
