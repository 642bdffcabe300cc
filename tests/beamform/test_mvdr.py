"""MVDR / delay-and-sum beamformer (002 Eq. 7) against geometry and pyroomacoustics anechoic rendering."""

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from agents.acoustic.beamforming import mvdr as B
from tests.speaker import _scenes as S

FS = 16000


def band_noise(n, rng, lo=150.0, hi=6000.0):
    sos = butter(6, [lo, hi], btype="band", fs=FS, output="sos")
    return sosfiltfilt(sos, rng.standard_normal(n))


@pytest.fixture(scope="module")
def anechoic():
    """32-mic 30 cm circular array, target 1.4 m away, interferer at another bearing (pra, order 0)."""
    rng = np.random.default_rng(1)
    mic = S.circular_array()
    tgt, itf = (4.2, 3.3), (1.6, 1.2)
    h_t, h_i = S.rirs(mic, [tgt, itf], None)
    n = FS
    s_t, s_i = band_noise(n, rng), band_noise(n, rng)
    x_t, x_i = S.convolve(h_t, s_t, n), S.convolve(h_i, s_i, n)
    noise = S.sensor_noise(x_t.shape, S.power(x_t[0]) * 1e-3, rng)
    return {"mic": mic, "tgt": tgt, "itf": itf, "x_t": x_t, "x_i": x_i, "noise": noise}


def gain_db(y, ref, trim=1600):
    return 10 * np.log10(S.power(y[trim:-trim]) / S.power(ref[trim:-trim]))


def test_stft_roundtrip_is_exact():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((3, 4099))
    for n_fft, hop in [(512, 128), (512, 256), (256, 64)]:
        Y = B.stft(x, n_fft, hop)
        for m in range(3):
            np.testing.assert_allclose(B.istft(Y[m], x.shape[1], n_fft, hop), x[m], atol=1e-12)


def test_stft_matches_numpy_fft_of_a_windowed_frame():
    rng = np.random.default_rng(2)
    x = rng.standard_normal(2048)
    Y = B.stft(x, 512, 128)
    wa, _ = B.stft_window(512, 128)
    t = 7   # frame 7 starts at 7*128 - (512-128) in signal coordinates
    start = 7 * 128 - 384
    np.testing.assert_allclose(Y[:, t], np.fft.rfft(x[start:start + 512] * wa), atol=1e-10)


def test_steering_vector_tends_to_plane_wave_far_away():
    mic = S.circular_array(8, 0.15, (0.0, 0.0))
    f = np.array([500.0, 1000.0, 3000.0])
    theta = 0.7
    far = 1e5 * np.array([np.cos(theta), np.sin(theta)])
    d = B.steering_vector(mic, far, f)
    # plane wave from direction theta: mic m leads mic 0 by (p_m - p_0) . u / c
    u = np.array([np.cos(theta), np.sin(theta)])
    tau = -((mic - mic[0]) @ u) / 343.0
    expected = np.exp(-2j * np.pi * f[:, None] * tau[None, :])
    np.testing.assert_allclose(d, expected, atol=1e-3)
    np.testing.assert_allclose(np.abs(d), 1.0, atol=1e-5)


def test_steering_vector_near_field_amplitude_and_delay():
    mic = np.array([[0.0, 0.0], [1.0, 0.0]])
    d = B.steering_vector(mic, np.array([0.0, 1.0]), np.array([343.0]))
    r1 = np.sqrt(2.0)
    assert abs(abs(d[0, 1]) - 1.0 / r1) < 1e-12
    assert abs(np.angle(d[0, 1] * np.exp(2j * np.pi * (r1 - 1.0)))) < 1e-12
    with pytest.raises(ValueError, match="coincides"):
        B.steering_vector(mic, np.array([1.0, 0.0]), np.array([100.0]))


def test_mvdr_weights_distortionless_minimum_variance_and_white_noise_equals_das():
    rng = np.random.default_rng(3)
    F, M = 5, 6
    d = np.exp(1j * rng.uniform(-np.pi, np.pi, (F, M)))
    A = rng.standard_normal((F, M, 3 * M)) + 1j * rng.standard_normal((F, M, 3 * M))
    Rn = A @ A.conj().transpose(0, 2, 1) / (3 * M)
    w = B.mvdr_weights(Rn, d, loading=0.0)
    np.testing.assert_allclose(np.einsum("fm,fm->f", w.conj(), d), 1.0, atol=1e-12)
    # any other distortionless weight (w + v with v^H d = 0) has at least as much output power
    for _ in range(20):
        v = rng.standard_normal((F, M)) + 1j * rng.standard_normal((F, M))
        v -= (np.einsum("fm,fm->f", d.conj(), v) / np.sum(np.abs(d) ** 2, 1))[:, None] * d
        p0 = np.real(np.einsum("fm,fmn,fn->f", w.conj(), Rn, w))
        p1 = np.real(np.einsum("fm,fmn,fn->f", (w + 0.1 * v).conj(), Rn, w + 0.1 * v))
        assert np.all(p1 >= p0 - 1e-12)
    Rw = np.broadcast_to(np.eye(M), (F, M, M)) * 2.0
    np.testing.assert_allclose(B.mvdr_weights(Rw, d, 0.0), B.das_weights(d), atol=1e-12)
    # all-zero covariance bins fall back to delay-and-sum instead of NaN
    np.testing.assert_allclose(B.mvdr_weights(np.zeros((F, M, M)), d), B.das_weights(d), atol=1e-12)


@pytest.mark.parametrize("method", ["das", "mvdr"])
def test_distortionless_toward_steered_source_anechoic(anechoic, method):
    a = anechoic
    x = a["x_t"] + a["x_i"] + a["noise"]
    d = B.steering_vector(a["mic"], a["tgt"], B.stft_freqs_hz(FS))
    if method == "das":
        w = B.das_weights(d)
    else:
        Rn = B.spatial_covariance(B.stft(a["x_i"] + a["noise"]))
        w = B.mvdr_weights(Rn, d, 1e-2)
    # linearity: the target component of the output is the beamformer applied to the target image
    y_t = B.beamform(a["x_t"], FS, w)
    assert abs(gain_db(y_t, a["x_t"][0])) < 0.1
    # and the waveform itself, not only its power, matches the reference microphone
    err = y_t - a["x_t"][0]
    assert 10 * np.log10(S.power(err[1600:-1600]) / S.power(a["x_t"][0][1600:-1600])) < -25
    y = B.beamform(x, FS, w)
    assert np.isfinite(y).all() and y.shape == (x.shape[1],)


def test_mvdr_attenuates_source_elsewhere(anechoic):
    a = anechoic
    d = B.steering_vector(a["mic"], a["tgt"], B.stft_freqs_hz(FS))
    Rn = B.spatial_covariance(B.stft(a["x_i"] + a["noise"]))
    y_i_mvdr = B.beamform(a["x_i"], FS, B.mvdr_weights(Rn, d, 1e-2))
    y_i_das = B.beamform(a["x_i"], FS, B.das_weights(d))
    att_mvdr = -gain_db(y_i_mvdr, a["x_i"][0])
    att_das = -gain_db(y_i_das, a["x_i"][0])
    assert att_das > 3.0
    assert att_mvdr > 25.0
    assert att_mvdr > att_das + 10.0


def test_blind_noise_frames_when_target_pauses(anechoic):
    """Target silent in the first half: the blind frame picker finds those frames and MVDR nulls."""
    a = anechoic
    x_t = a["x_t"].copy()
    x_t[:, : FS // 2] = 0.0
    x = x_t + a["x_i"] + a["noise"]
    y_t = B.beamform_to_point(x_t, FS, a["mic"], a["tgt"], "das")
    Y = B.stft(x)
    d = B.steering_vector(a["mic"], a["tgt"], B.stft_freqs_hz(FS))
    mask = B.target_silent_frames(Y, d, FS, quantile=0.3)
    frame_centre = np.arange(Y.shape[2]) * B.DEFAULT_HOP - (B.DEFAULT_N_FFT - B.DEFAULT_HOP) + B.DEFAULT_N_FFT / 2
    assert np.mean(frame_centre[mask] < FS // 2) > 0.95
    w = B.mvdr_weights(B.spatial_covariance(Y, mask), d)
    assert abs(gain_db(B.beamform(x_t, FS, w)[FS // 2:], y_t[FS // 2:])) < 0.1
    assert -gain_db(B.beamform(a["x_i"], FS, w), a["x_i"][0]) > 25.0


def test_streaming_equals_batch_and_accumulates_noise(anechoic):
    a = anechoic
    x = a["x_t"] + a["x_i"] + a["noise"]
    sb = B.StreamingBeamformer(a["mic"], FS)
    for i in range(0, 8000, 1000):                      # noise-only blocks
        sb.process(a["x_i"][:, i:i + 1000] + a["noise"][:, i:i + 1000], target_silent=True)
    sb.reset()
    sb.steer(a["tgt"], "mvdr")
    ref = B.beamform(x, FS, sb.w)
    rng = np.random.default_rng(4)
    out, i = [], 0
    while i < x.shape[1]:
        L = int(rng.integers(1, 1500))
        out.append(sb.process(x[:, i:i + L]))
        i += L
    out.append(sb.flush())
    y = np.concatenate(out)
    assert y.shape == ref.shape
    np.testing.assert_allclose(y, ref, atol=1e-12)
    assert -gain_db(B.beamform(a["x_i"], FS, sb.w), a["x_i"][0]) > 20.0


def test_bad_shapes_raise_clear_errors():
    mic = S.circular_array(4, 0.1)
    with pytest.raises(ValueError, match="weights"):
        B.beamform(np.zeros((4, 1000)), FS, np.zeros((10, 4)))
    with pytest.raises(ValueError, match="Rn"):
        B.mvdr_weights(np.zeros((3, 4, 4)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="method"):
        B.beamform_to_point(np.zeros((4, 1000)), FS, mic, (1.0, 1.0), method="music")
    with pytest.raises(ValueError, match="block"):
        B.StreamingBeamformer(mic, FS).process(np.zeros((3, 10)))


def test_cached_inverse_weights_equal_direct_solve():
    """mvdr_weights_inv (one inversion, many steerings) == mvdr_weights (a solve per steering)."""
    rng = np.random.default_rng(7)
    F, M, T = 33, 8, 50
    Y = rng.standard_normal((F, M, T)) + 1j * rng.standard_normal((F, M, T))
    Rn = Y @ Y.conj().transpose(0, 2, 1) / T
    Rn[0] = 0.0                                        # a bin without noise power -> delay-and-sum
    d = np.exp(1j * rng.uniform(-np.pi, np.pi, (F, M)))
    w_ref = B.mvdr_weights(Rn, d, 0.1)
    w = B.mvdr_weights_inv(*B.loaded_inverse(Rn, 0.1), d)
    np.testing.assert_allclose(w, w_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(w[0], B.das_weights(d[:1])[0], rtol=1e-12)
