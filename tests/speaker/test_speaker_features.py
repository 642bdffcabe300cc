"""MFCC / delta / pitch features against closed-form truth and scipy."""

import numpy as np
import pytest
from scipy.fft import dct

from agents.acoustic.speaker import features as SF

FS = 16000


def test_mel_scale_roundtrip_and_reference_points():
    f = np.array([0.0, 700.0, 1000.0, 4000.0])
    np.testing.assert_allclose(SF.mel_to_hz(SF.hz_to_mel(f)), f, atol=1e-9)
    assert SF.hz_to_mel(1000.0) == pytest.approx(999.99, abs=0.1)     # HTK: 1000 Hz ~ 1000 mel


def test_mel_filterbank_triangles():
    fb = SF.mel_filterbank(26, 512, FS, 100.0, 7600.0)
    assert fb.shape == (26, 257)
    assert np.all(fb >= 0) and np.all(fb.max(axis=1) > 0.8) and np.all(fb <= 1.0 + 1e-12)
    peaks = np.argmax(fb, axis=1) * FS / 512
    assert np.all(np.diff(SF.hz_to_mel(peaks)) > 0)                   # ordered in frequency
    f = np.fft.rfftfreq(512, 1 / FS)
    inner = (f >= peaks[0]) & (f <= peaks[-1])
    np.testing.assert_allclose(fb[:, inner].sum(axis=0), 1.0, atol=1e-9)   # adjacent triangles sum to 1
    assert fb[:, f < 100].sum() == 0 and fb[:, f > 7600].sum() == 0


def test_mfcc_is_dct_of_log_mel_energies():
    cfg = SF.FeatureConfig(lifter=0, preemph=0.0, n_mels=26, n_mfcc=13)
    rng = np.random.default_rng(0)
    x = rng.standard_normal(FS // 2)
    C, e_db = SF.mfcc(x, cfg)
    frame = x[160 * 7:160 * 7 + 400] * np.hamming(400)
    P = np.abs(np.fft.rfft(frame, 512)) ** 2 / 512
    fb = SF.mel_filterbank(26, 512, FS, 100.0, 7600.0)
    ref = dct(np.log(fb @ P + 1e-12), type=2, norm="ortho")[:13]
    np.testing.assert_allclose(C[7], ref, atol=1e-9)
    assert e_db[7] == pytest.approx(10 * np.log10(np.sum(x[1120:1520] ** 2)), abs=1e-9)


def test_deltas_of_a_ramp_are_its_slope():
    C = np.outer(np.arange(50.0), [1.0, -2.0, 0.5])
    D = SF.deltas(C, 2)
    np.testing.assert_allclose(D[2:-2], np.broadcast_to([1.0, -2.0, 0.5], (46, 3)), atol=1e-12)


@pytest.mark.parametrize("f0", [85.0, 137.0, 220.0, 310.0])
def test_pitch_track_of_a_harmonic_signal(f0):
    t = np.arange(FS) / FS
    x = sum(np.sin(2 * np.pi * k * f0 * t + k) / k for k in range(1, 8))
    f, v = SF.pitch_track(x, SF.FeatureConfig())
    assert np.median(f) == pytest.approx(f0, rel=0.01)
    assert np.median(v) > 0.9


def test_pitch_track_of_noise_is_unvoiced():
    x = np.random.default_rng(1).standard_normal(FS)
    _, v = SF.pitch_track(x, SF.FeatureConfig())
    assert np.mean(v >= SF.FeatureConfig().voicing_min) < 0.1


def test_features_shape_and_silence_error():
    t = np.arange(FS) / FS
    x = np.sin(2 * np.pi * 120 * t) * (1 + 0.5 * np.sin(2 * np.pi * 3 * t)) + 0.01 * np.sin(2 * np.pi * 1000 * t)
    X = SF.features(x, FS)
    assert X.shape[1] == 3 * SF.FeatureConfig().n_mfcc + 2 == 62 and X.shape[0] > 50 and np.isfinite(X).all()
    X2 = SF.features(np.stack([x, x], axis=1), FS)          # stereo file: channels averaged
    np.testing.assert_allclose(X2, X, atol=1e-9)
    for bad in (np.zeros(FS), np.zeros(100)):
        with pytest.raises(ValueError, match="speech frames"):
            SF.features(bad, FS)


def test_snr_estimate_tracks_the_noise_level_of_an_utterance():
    """Bursts of a tone (syllables) with pauses: the estimate is the (speech + noise) / noise ratio of the
    frames, 10 log10(1 + SNR), within 1 dB at 20, 10 and 0 dB, and NaN for audio under two frames."""
    fs = 16000
    rng = np.random.default_rng(7)
    t = np.arange(3 * fs) / fs
    x = np.sin(2 * np.pi * 220 * t) * (np.sin(2 * np.pi * 2.0 * t) > 0)      # 0.25 s on, 0.25 s off
    p = np.mean(x[x != 0] ** 2)
    est = {snr: SF.snr_estimate_db(x + rng.normal(0.0, np.sqrt(p / 10 ** (snr / 10)), x.size), fs) for snr in (20, 10, 0)}
    for snr, e in est.items():
        assert abs(e - 10 * np.log10(1 + 10 ** (snr / 10))) < 1.0, est
    assert est[20] > est[10] > est[0]
    assert np.isnan(SF.snr_estimate_db(x[:400], fs))
    stereo = np.stack([x, x], axis=1) + rng.normal(0.0, 0.01, (x.size, 2))
    assert np.isfinite(SF.snr_estimate_db(stereo, fs))


def test_running_median_removes_isolated_spikes_and_keeps_a_ramp():
    ramp = np.linspace(0.0, 1.0, 40)
    np.testing.assert_allclose(SF.running_median(ramp, 11)[5:-5], ramp[5:-5], atol=1e-12)
    v = np.zeros(40)
    v[[7, 20, 21, 33]] = 1.0                        # octave jumps: single frames and a pair
    assert np.all(SF.running_median(v, 5) == 0.0)
    assert SF.running_median(v, 1).tolist() == v.tolist()
    short = np.array([0.0, 1.0, 0.0])              # shorter than the window: still its own length
    assert SF.running_median(short, 11).shape == (3,) and SF.running_median(np.zeros(0), 11).size == 0


def test_smoothed_log_f0_has_fewer_octave_errors_in_noise():
    """A 120 Hz harmonic voice at 3 dB SNR in white noise: the pitch column of the features (log2(F0/100)
    times pitch_scale) lands within 10 % of 120 Hz on 58 % of the kept frames without smoothing and on
    90 % with the running median of 11 frames (seeds 3-8 of this noise: 53-58 % and 71-92 %); the frame
    errors are isolated octave / noise jumps."""
    rng = np.random.default_rng(3)
    t = np.arange(3 * FS) / FS
    x = sum(np.sin(2 * np.pi * k * 120.0 * t + k) / k for k in range(1, 12)) * (1 + 0.4 * np.sin(2 * np.pi * 2.5 * t))
    x = x + rng.normal(0.0, np.sqrt(np.mean(x ** 2) / 10 ** 0.3), x.size)

    def good_fraction(width):
        cfg = SF.FeatureConfig(pitch_smooth_frames=width)
        f0 = 100.0 * 2.0 ** (SF.features(x, FS, cfg)[:, -2] / cfg.pitch_scale)
        return np.mean(np.abs(f0 / 120.0 - 1.0) < 0.1)

    raw, smooth = good_fraction(1), good_fraction(11)
    assert raw < 0.8 and smooth > raw + 0.15, (raw, smooth)
