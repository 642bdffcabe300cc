"""MCSP TDOA (002 Eq. 4-5) against synthetic fractional delays applied in the frequency domain."""

import numpy as np
import pytest

from agents.acoustic.localization.mcsp import MCSPParams, choose_frames, mcsp_delays


def _delayed_pair(delay_samples: float, n: int, seed: int) -> np.ndarray:
    """Mic b = mic a delayed by -delay (so t_a - t_b = delay), exact phase shift, white-ish noise."""
    rng = np.random.default_rng(seed)
    N = 4 * n
    s = rng.standard_normal(N)
    S = np.fft.rfft(s)
    f = np.fft.rfftfreq(N)
    a = np.fft.irfft(S * np.exp(-2j * np.pi * f * delay_samples), N)  # a(t) = s(t - delay)
    b = s
    return np.stack([a, b])[:, N // 2 : N // 2 + n]


@pytest.mark.parametrize("rho", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("delay", [-4.63, -1.5, 0.0, 0.37, 2.81, 5.2])
def test_fractional_delay_within_tenth_sample(rho, delay):
    x = _delayed_pair(delay, 1024, seed=int(10 * abs(delay)) + 3)
    x = x + 0.01 * np.random.default_rng(1).standard_normal(x.shape)
    pairs = np.array([[0, 1]])
    d_s, peak = mcsp_delays(x, pairs, np.array([6.0]), 16000.0, MCSPParams(rho=rho, frame_len=1024))
    assert abs(d_s[0] * 16000.0 - delay) < 0.1
    assert 0.5 < peak[0] <= 1.0 + 1e-9


def test_delay_limited_to_physical_maximum():
    x = _delayed_pair(9.0, 1024, seed=5)  # true delay beyond the allowed 3 samples
    d_s, _ = mcsp_delays(x, np.array([[0, 1]]), np.array([3.0]), 16000.0,
                         MCSPParams(rho=1.0, margin_samples=0.5))
    assert abs(d_s[0] * 16000.0) <= 3.5 + 1e-9


def test_vectorised_over_pairs_and_frames_matches_loop():
    rng = np.random.default_rng(2)
    frames = rng.standard_normal((3, 4, 512))
    pairs = np.array([[0, 1], [2, 3], [1, 3]])
    lim = np.full(3, 5.0)
    d_all, p_all = mcsp_delays(frames, pairs, lim, 16000.0, MCSPParams(frame_len=512))
    for k in range(3):
        for p in range(3):
            d, pk = mcsp_delays(frames[k][pairs[p]], np.array([[0, 1]]), lim[:1], 16000.0, MCSPParams(frame_len=512))
            assert d_all[k, p] == pytest.approx(d[0], abs=1e-12)
            assert p_all[k, p] == pytest.approx(pk[0], abs=1e-12)


def test_frame_strategies():
    e = np.array([1.0, 5.0, 9.0, 3.0])
    act = np.array([False, True, True, True])
    assert [list(i) for i in choose_frames(e, act, "first")] == [[1]]
    assert [list(i) for i in choose_frames(e, act, "max_energy")] == [[2]]
    assert [list(i) for i in choose_frames(e, act, "average")] == [[1, 2, 3]]
    assert len(choose_frames(e, act, "every")) == 3
    assert choose_frames(e, np.zeros(4, bool), "first") == []
    with pytest.raises(ValueError, match="frame_strategy"):
        choose_frames(e, act, "median")


def test_irfft_gcc_equals_direct_evaluation_of_eq4():
    """The zero-padded inverse FFT used for the GCC equals Eq. 4 evaluated directly at each lag."""
    from agents.acoustic.localization.mcsp import gcc_at_lags, mcsp_gcc, mcsp_weight, spectra

    rng = np.random.default_rng(9)
    frames = rng.standard_normal((2, 4, 512))
    pairs = np.array([[0, 1], [2, 3], [0, 3]])
    params = MCSPParams(rho=0.7, frame_len=512, band_hz=(300.0, 6000.0))
    X, nfft = spectra(frames)
    cc, lags, _ = mcsp_gcc(X, nfft, pairs, np.full(3, 5.0), 16000.0, params, average=True)
    G = (X[:, pairs[:, 0]] * np.conj(X[:, pairs[:, 1]])).mean(0, keepdims=True)
    W = mcsp_weight(G, 0.7)
    lo, hi = int(np.floor(300.0 * nfft / 16000)), int(np.ceil(6000.0 * nfft / 16000))
    direct = gcc_at_lags(W, lags, nfft, slice(lo, hi + 1))
    norm = 2.0 * np.abs(W[..., lo : hi + 1]).sum(-1) / nfft
    assert np.allclose(cc, direct / norm[..., None], atol=1e-5)
