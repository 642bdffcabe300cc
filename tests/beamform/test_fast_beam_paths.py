"""The streaming beamformer's fast paths equal the plain computations (issue 18: the agent must fit the machine).

- the deferred rank-K noise update equals the per-block exponentially weighted mean;
- the factored steering vector equals the direct exponential;
- with no tolerance the output equals re-solving the MVDR weights from the reference covariance every block;
- the steering tolerance and the noise refresh period change the output only slightly, and save weight updates.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents.acoustic.beamforming.mvdr import (StreamingBeamformer, apply_weights, das_weights, mvdr_weights,
                                  steering_vector, stft_freqs_hz)

FS = 16000.0
N_FFT, HOP = 256, 64


def _mics(m=8, radius_m=0.15):
    a = 2 * np.pi * np.arange(m) / m
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a)])


def _blocks(seed, n_blocks=40, m=8, L=128):
    rng = np.random.default_rng(seed)
    mix = rng.standard_normal((m, m)) * 0.3 + np.eye(m)  # spatially coloured noise
    return [mix @ rng.standard_normal((m, L)) for _ in range(n_blocks)], rng.random(n_blocks) < 0.5


def _reference_Rn(blocks, silent, forget):
    """The per-block update of the original implementation: Rn <- a Rn + (1 - a) mean Y Y^H."""
    bf = StreamingBeamformer(_mics(), FS, N_FFT, HOP, forget=forget)
    Rn, n = np.zeros((N_FFT // 2 + 1, 8, 8), complex), 0.0
    out = []
    buf = np.zeros((8, N_FFT - HOP))
    for x, s in zip(blocks, silent):
        buf = np.concatenate([buf, x], axis=1)
        T = (buf.shape[1] - N_FFT) // HOP + 1
        idx = np.arange(T)[:, None] * HOP + np.arange(N_FFT)[None, :]
        Y = np.fft.rfft(buf[:, idx] * bf.wa, axis=-1).transpose(0, 2, 1)
        buf = buf[:, T * HOP:]
        if s:
            Yf = Y.transpose(1, 0, 2)
            R = Yf @ Yf.conj().transpose(0, 2, 1) / T
            a = forget ** T if n else 0.0
            Rn, n = a * Rn + (1 - a) * R, a * n + T
        out.append((Y, Rn.copy(), n))
    return out


@pytest.mark.parametrize("max_pending", [1, 3, 32])
def test_deferred_noise_update_equals_per_block_mean(max_pending):
    blocks, silent = _blocks(0)
    ref = _reference_Rn(blocks, silent, forget=0.99)
    bf = StreamingBeamformer(_mics(), FS, N_FFT, HOP, forget=0.99)
    bf.max_pending_frames = max_pending
    for k, (x, s) in enumerate(zip(blocks, silent)):
        bf.process(x, target_silent=bool(s))
        if k % 7 == 6 or k == len(blocks) - 1:  # reading Rn folds; in between the updates wait
            Rn_ref, n_ref = ref[k][1], ref[k][2]
            assert bf.n_noise_frames == pytest.approx(n_ref, rel=1e-12)
            np.testing.assert_allclose(bf.Rn, Rn_ref, rtol=0, atol=1e-11 * np.abs(Rn_ref).max())


def test_factored_steering_vector_equals_direct_exponential():
    mic = np.column_stack([_mics(32), np.full(32, 1.2)])
    f = stft_freqs_hz(FS, 2048)
    for src in ([2.0, 1.0, 1.6], [-4.0, 0.3, 0.0], [0.5, -0.7, 1.2]):
        r = np.linalg.norm(mic - np.asarray(src), axis=1)
        direct = (r[0] / r)[None] * np.exp(-2j * np.pi * f[:, None] * (r - r[0])[None] / 343.0)
        np.testing.assert_allclose(steering_vector(mic, src, f), direct, rtol=0, atol=1e-12)


def _plain_output(blocks, silent, path_xy):
    """Weights re-solved from the reference covariance at every block (no cached inverse, no tolerance)."""
    ref = _reference_Rn(blocks, silent, forget=0.995)
    bf = StreamingBeamformer(_mics(), FS, N_FFT, HOP)
    f = bf.freqs_hz
    zs = []
    for (Y, Rn, n), src in zip(ref, path_xy):
        d = steering_vector(_mics(), src, f)
        w = das_weights(d) if n == 0 else mvdr_weights(Rn, d, bf.loading)
        zs.append(apply_weights(Y, w))
    return np.concatenate(zs, axis=1)


def _fast_output(blocks, silent, path_xy, tol_m=0.0, refresh_s=0.0):
    bf = StreamingBeamformer(_mics(), FS, N_FFT, HOP)
    bf.steer_tol_m, bf.noise_refresh_s = tol_m, refresh_s
    zs = []
    orig = bf._accumulate_noise
    for x, s, src in zip(blocks, silent, path_xy):
        # the plain reference uses the Rn including this block's frames: accumulate first, then steer
        buf = np.concatenate([bf._in, x], axis=1)
        T = max(0, (buf.shape[1] - N_FFT) // HOP + 1)
        idx = np.arange(T)[:, None] * HOP + np.arange(N_FFT)[None, :]
        Y = np.fft.rfft(buf[:, idx] * bf.wa, axis=-1).transpose(0, 2, 1)
        if s:
            orig(Y)
        bf._in = buf[:, T * HOP:]
        bf._n_in += x.shape[1]
        bf.steer(src)
        zs.append(apply_weights(Y, bf.w))
    return np.concatenate(zs, axis=1), bf.n_weight_updates


def _walk(n, start=(2.0, 0.5), v_mps=(0.0, 0.01), dt_s=128 / FS):
    return [np.asarray(start) + np.asarray(v_mps) * k * dt_s for k in range(n)]


def test_no_tolerance_equals_plain_weights_every_block():
    blocks, silent = _blocks(1)
    path = _walk(len(blocks), v_mps=(0.0, 1.0))
    z_ref = _plain_output(blocks, silent, path)
    z, n_upd = _fast_output(blocks, silent, path)
    assert n_upd == len(blocks)
    np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-9 * np.abs(z_ref).max())


def test_steering_tolerance_changes_the_output_slightly_and_saves_updates():
    blocks, silent = _blocks(2, n_blocks=120)
    path = _walk(len(blocks), v_mps=(0.0, 0.5))  # 0.5 m/s across the array at 2 m: 4 mm per block
    z_ref = _plain_output(blocks, silent, path)
    z, n_upd = _fast_output(blocks, silent, path, tol_m=0.001)
    assert n_upd < 0.7 * len(blocks)
    err = np.linalg.norm(z - z_ref) / np.linalg.norm(z_ref)
    assert err < 0.03, err


def test_noise_refresh_period_keeps_the_output_noise_power():
    """Noise frames reaching the weights at most every 0.05 s (about 3 % of the estimate's memory, as 1 s
    is of the agent's 6.4 s): after the warm-up the residual noise power stays within 0.5 dB of weights
    updated at every block, with fewer weight updates."""
    blocks, silent = _blocks(3, n_blocks=300)
    path = _walk(len(blocks), v_mps=(0.0, 0.5))
    z_ref = _plain_output(blocks, silent, path)
    z, n_upd = _fast_output(blocks, silent, path, tol_m=0.001, refresh_s=0.05)
    assert n_upd < 0.6 * len(blocks)
    k = z.shape[1] // 3
    ratio_db = 10 * np.log10(np.sum(np.abs(z[:, k:]) ** 2) / np.sum(np.abs(z_ref[:, k:]) ** 2))
    assert abs(ratio_db) < 0.5, ratio_db


def test_cholesky_weights_equal_the_solve():
    from agents.acoustic.beamforming.mvdr import loaded_cholesky, mvdr_weights_chol

    rng = np.random.default_rng(4)
    F, M, K = 65, 8, 12
    Y = rng.standard_normal((F, M, K)) + 1j * rng.standard_normal((F, M, K))
    Rn = Y @ Y.conj().transpose(0, 2, 1) / K
    Rn[3] = 0.0                                     # a bin without noise power: delay-and-sum in both
    d = np.exp(1j * rng.uniform(0, 2 * np.pi, (F, M)))
    w_ref = mvdr_weights(Rn, d)
    w = mvdr_weights_chol(*loaded_cholesky(Rn), d)
    np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-12 * np.abs(w_ref).max())
    assert loaded_cholesky(np.full_like(Rn, np.nan)) is None


def test_noise_stride_is_the_mean_over_every_other_frame():
    blocks, silent = _blocks(5, n_blocks=30)
    silent[:] = True
    bf = StreamingBeamformer(_mics(), FS, N_FFT, HOP, forget=0.99)
    bf.noise_stride = 2
    frames = []
    buf = np.zeros((8, N_FFT - HOP))
    for x in blocks:
        bf.process(x, target_silent=True)
        buf = np.concatenate([buf, x], axis=1)
        T = (buf.shape[1] - N_FFT) // HOP + 1
        idx = np.arange(T)[:, None] * HOP + np.arange(N_FFT)[None, :]
        frames.extend(np.fft.rfft(buf[:, idx] * bf.wa, axis=-1).transpose(1, 0, 2))  # T x (M, F)
        buf = buf[:, T * HOP:]
    # per block the original rule on the kept frames (every 2nd of the stream), forget^2 per kept frame
    Rn, n, k = 0.0, 0.0, 0
    per_block = (128 // HOP)
    for b in range(len(blocks)):
        kept = [frames[i] for i in range(b * per_block, (b + 1) * per_block) if i % 2 == 0]
        R = np.mean([np.einsum("mf,nf->fmn", y, y.conj()) for y in kept], axis=0)
        a = 0.99 ** (2 * len(kept)) if n else 0.0
        Rn, n = a * Rn + (1 - a) * R, a * n + len(kept)
    np.testing.assert_allclose(bf.Rn, Rn, rtol=0, atol=1e-11 * np.abs(Rn).max())
    assert bf.n_noise_frames == pytest.approx(n, rel=1e-12)
