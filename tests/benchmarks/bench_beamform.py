"""MVDR beamforming benchmark (002 sec. 4.2, Eq. 7): SIR improvement in a reverberant room.

A target talker and an interfering talker (espeak-ng voices) at different positions in a 6 x 5 x 3 m
ShoeBox room (pyroomacoustics image source method), a 32-mic circular array of 30 cm diameter at the
centre, white sensor noise 30 dB below the target. The target is silent during the first second (the
interferer already talks): MVDR estimates its noise covariance from those frames ("oracle silence"),
or blindly from the frames where the steered point contributes least ("blind").

SIR is measured on the evaluation part (after 1.2 s) by passing the target and interferer images
separately through the same weights (the beamformers are linear). Side by side, in the same run:
single microphone (mic 0), our delay-and-sum, pyroomacoustics' ``rake_delay_and_sum_weights``
(the peer implementation of the same baseline, through our STFT) and pyroomacoustics'
``rake_max_sinr_weights`` given the true interferer position (direct path only, an oracle).

    OMP_NUM_THREADS=1 python tests/benchmarks/bench_beamform.py [--quick]

Floor (issue 6): MVDR >= 10 dB SIR improvement over a single microphone.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np

from agents.acoustic.beamforming import mvdr as B
from tests.speaker import _scenes as S

FS = S.FS_HZ
SILENT_S = 1.0
EVAL_FROM_S = 1.2

PAIRS = [  # (target, interferer) site-frame positions (m); array centre (3.0, 2.5)
    ((4.5, 3.6), (1.5, 1.3)),
    ((1.8, 3.9), (4.6, 1.4)),
    ((3.0, 4.3), (4.6, 3.2)),     # 50 deg apart
    ((4.9, 2.5), (1.1, 2.4)),
    ((2.2, 1.2), (3.9, 1.1)),
]


def sir_db(y_t: np.ndarray, y_i: np.ndarray, n0: int) -> float:
    return 10 * np.log10(S.power(y_t[n0:]) / S.power(y_i[n0:]))


def pra_weights(mic_xy, tgt, itf, kind: str) -> np.ndarray:
    """pyroomacoustics frequency-domain weights ``(F, M)`` (their convention: output = w^H x)."""
    import pyroomacoustics as pra
    bf = pra.Beamformer(mic_xy.T, FS, N=512)
    if kind == "das":
        bf.rake_delay_and_sum_weights(pra.SoundSource(list(tgt)))
    else:
        bf.rake_max_sinr_weights(pra.SoundSource(list(tgt)), interferer=pra.SoundSource(list(itf)),
                                 R_n=1e-3 * np.eye(mic_xy.shape[0]))
    return bf.weights.T.copy()


def run_case(mic_xy, rt60_s, tgt, itf, voices, dur_s, rng):
    h_t, h_i = S.rirs(mic_xy, [tgt, itf], rt60_s)
    n = int(dur_s * FS)
    s_t = S.utterance(voices[0], [0, 1, 2], dur_s)[: n - int(SILENT_S * FS)]
    s_t = np.concatenate([np.zeros(int(SILENT_S * FS)), s_t])
    s_i = S.utterance(voices[1], [3, 4, 5], dur_s)[:n]
    x_t, x_i = S.convolve(h_t, s_t, n), S.convolve(h_i, s_i, n)
    x_i *= np.sqrt(S.active_power(x_t[0]) / S.active_power(x_i[0]))        # 0 dB talker-to-talker
    noise = S.sensor_noise(x_t.shape, S.active_power(x_t[0]) * 1e-3, rng)
    x = x_t + x_i + noise
    n0 = int(EVAL_FROM_S * FS)
    w, cfgs = {}, {}
    cpu_s = 0.0
    for n_fft in (512, 1024, 2048):  # default last so its columns come from the default frames
        hop = n_fft // 4
        d = B.steering_vector(mic_xy, tgt, B.stft_freqs_hz(FS, n_fft))
        t = time.process_time()
        Y = B.stft(x, n_fft, hop)
        T = Y.shape[2]
        centre_s = (np.arange(T) * hop - (n_fft - hop) + n_fft / 2) / FS
        w[f"mvdr{n_fft}"] = B.mvdr_weights(B.spatial_covariance(Y, centre_s < SILENT_S - 0.05), d)
        if n_fft == B.DEFAULT_N_FFT:
            cpu_s = time.process_time() - t
            w["mvdr_blind"] = B.mvdr_weights(B.spatial_covariance(Y, B.target_silent_frames(Y, d, FS)), d)
            w["das"] = B.das_weights(d)
        if n_fft == 512:
            w["pra_das"] = pra_weights(mic_xy, tgt, itf, "das")
            w["pra_maxsinr_oracle"] = pra_weights(mic_xy, tgt, itf, "maxsinr")
            for k in ("pra_das", "pra_maxsinr_oracle"):
                cfgs[k] = (512, 128)
        cfgs[f"mvdr{n_fft}"] = (n_fft, hop)
    for k in ("mvdr_blind", "das"):
        cfgs[k] = (B.DEFAULT_N_FFT, B.DEFAULT_HOP)
    sir_in = sir_db(x_t[0], x_i[0], n0)
    row = {"sir_in": sir_in}
    for k, wk in w.items():
        nf, hp = cfgs[k]
        y_t, y_i = B.beamform(x_t, FS, wk, nf, hp), B.beamform(x_i, FS, wk, nf, hp)
        row[k] = sir_db(y_t, y_i, n0) - sir_in
        if k == f"mvdr{B.DEFAULT_N_FFT}":
            row["mvdr_gain_db"] = 10 * np.log10(S.power(y_t[n0:]) / S.power(x_t[0][n0:]))
    row["cpu_rtf"] = cpu_s / dur_s
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one room, three position pairs, 3 s")
    args = ap.parse_args(argv)
    rt60s = [0.4] if args.quick else [0.3, 0.6]
    pairs = PAIRS[:3] if args.quick else PAIRS
    dur_s = 3.0 if args.quick else 5.0
    mic_xy = S.circular_array()
    rng = np.random.default_rng(6)
    voices = (S.VOICES[0], S.VOICES[1])
    best = f"mvdr{B.DEFAULT_N_FFT}"
    cols = ["sir_in", "das", "pra_das", "mvdr512", "mvdr1024", "mvdr2048", "mvdr_blind", "pra_maxsinr_oracle",
            "mvdr_gain_db", "cpu_rtf"]
    print("SIR improvement (dB) over mic 0; 32 mics, 30 cm circle; talker-to-talker 0 dB; sensor noise -30 dB")
    print("mvdr_gain_db: MVDR output target level vs mic 0 (0 = distortionless in the direct path)")
    print(f"mvdrN: oracle target silence, STFT of N samples (default {B.DEFAULT_N_FFT}); mvdr_blind, das at the default;"
          " pra_* use 512-sample frames")
    print(f"{'rt60':>5} {'target':>12} {'interferer':>12} " + " ".join(f"{c:>18}" for c in cols))
    rows = []
    for rt60 in rt60s:
        for tgt, itf in pairs:
            r = run_case(mic_xy, rt60, tgt, itf, voices, dur_s, rng)
            rows.append(r)
            print(f"{rt60:5.1f} {tgt!s:>12} {itf!s:>12} " + " ".join(f"{r[c]:18.2f}" for c in cols), flush=True)
    mean = {c: float(np.mean([r[c] for r in rows])) for c in cols}
    worst = min(r[best] for r in rows)
    print(f"{'mean':>31} " + " ".join(f"{mean[c]:18.2f}" for c in cols))
    print("cpu_rtf: CPU s per audio s of STFT + covariance + weights at the default frame size")
    print(f"MVDR (default frames, oracle silence) over single mic: mean {mean[best]:.1f} dB, worst {worst:.1f} dB; "
          f"over delay-and-sum: mean {mean[best] - mean['das']:.1f} dB; "
          f"blind noise frames: mean {mean['mvdr_blind']:.1f} dB")
    ok = worst >= 10.0
    print(f"floor >= 10 dB over a single microphone (every case): {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
