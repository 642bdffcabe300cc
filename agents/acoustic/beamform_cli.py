"""``dps acoustic beamform FILE.wav --array ARRAY.yaml --at X Y --out OUT.wav`` (002 sec. 4.2, Eq. 7).

Offline: reads a multichannel recording of the array, steers an MVDR (or delay-and-sum) beam at the
site-frame point (X, Y) and writes the mono output. The noise/interference covariance comes from a
time range where the target is silent (``--noise-from START END``), else from the frames where the
steered point contributes least (blind estimate, :func:`agents.acoustic.beamforming.mvdr.target_silent_frames`).
"""

from __future__ import annotations

import sys

# numpy/scipy/soundfile are imported inside the command so that 'dps --help' stays fast.


def _fail(msg: str) -> int:
    print(f"dps acoustic beamform: error: {msg}", file=sys.stderr)
    return 2


def cmd_beamform(args) -> int:
    import numpy as np
    import soundfile as sf

    from agents.acoustic.beamforming import mvdr
    from agents.acoustic.array import apply_channel_map, load_array_yaml, mic_positions_site

    try:
        cfg = load_array_yaml(args.array)
    except ValueError as e:
        return _fail(str(e))
    try:
        x, fs = sf.read(args.file, dtype="float64", always_2d=True)
    except Exception as e:  # noqa: BLE001
        return _fail(f"{args.file}: cannot read audio ({e})")
    if int(fs) != cfg.sample_rate_hz:
        return _fail(f"{args.file}: sample rate {fs} Hz differs from sample_rate_hz={cfg.sample_rate_hz} "
                     f"in {args.array}")
    try:
        signals = apply_channel_map(x.T, cfg)
    except ValueError as e:
        return _fail(f"{args.file}: {e}")
    if signals.shape[1] < args.n_fft:
        return _fail(f"{args.file}: only {signals.shape[1]} samples, need at least n_fft={args.n_fft}")
    mic_xy = mic_positions_site(cfg)
    src = np.array(args.at, dtype=float)
    if np.min(np.linalg.norm(mic_xy - src, axis=1)) < 0.05:
        return _fail(f"--at {args.at[0]} {args.at[1]}: closer than 5 cm to a microphone")
    noise_frames = None
    if args.noise_from is not None:
        t0, t1 = args.noise_from
        T = mvdr.stft(signals[:1], args.n_fft, args.hop).shape[2]
        centre_s = (np.arange(T) * args.hop - (args.n_fft - args.hop) + args.n_fft / 2) / fs
        noise_frames = (centre_s >= t0) & (centre_s <= t1)
        if noise_frames.sum() < 8:
            return _fail(f"--noise-from {t0} {t1}: only {int(noise_frames.sum())} STFT frames in that range")
    y = mvdr.beamform_to_point(signals, fs, mic_xy, src, method=args.method, noise_frames=noise_frames,
                               loading=args.loading, n_fft=args.n_fft, hop=args.hop,
                               c=cfg.sound_speed_mps)
    peak = float(np.max(np.abs(y))) if y.size else 0.0
    if args.normalize and peak > 0:
        y = y / peak * 0.9
    sf.write(args.out, y.astype(np.float32), int(fs), subtype=args.subtype)
    print(f"{args.method} beam at ({src[0]:.2f}, {src[1]:.2f}) m from {signals.shape[0]} mics, "
          f"{signals.shape[1] / fs:.2f} s -> {args.out} (peak {peak:.3f})")
    return 0


def add_commands(acoustic_subparsers) -> None:
    """Add ``beamform`` to the subparsers of ``dps acoustic``."""
    p = acoustic_subparsers.add_parser(
        "beamform", help="MVDR/delay-and-sum beam toward a point, multichannel WAV -> mono WAV",
        description="Steer the array toward the site-frame point (X, Y) with MVDR (paper 002 Eq. 7, "
                    "near-field steering vector, diagonal loading, overlap-add) or delay-and-sum.")
    p.add_argument("file", metavar="FILE.wav", help="multichannel recording (one channel per input)")
    p.add_argument("--array", required=True, metavar="ARRAY.yaml", help="array geometry and pose (ArrayConfig)")
    p.add_argument("--at", required=True, nargs=2, type=float, metavar=("X", "Y"), help="target position, site frame (m)")
    p.add_argument("--out", required=True, metavar="OUT.wav", help="mono output file")
    p.add_argument("--method", choices=["mvdr", "das"], default="mvdr", help="beamformer (default mvdr)")
    p.add_argument("--noise-from", nargs=2, type=float, metavar=("START_S", "END_S"), default=None,
                   help="time range where the target is silent, for the noise covariance (default: blind)")
    p.add_argument("--loading", type=float, default=0.1, help="diagonal loading relative to the mean noise power per bin")
    p.add_argument("--n-fft", type=int, default=2048, help="STFT size (samples; longer frames null reverberant interferers better)")
    p.add_argument("--hop", type=int, default=512, help="STFT hop (samples, divides n-fft)")
    p.add_argument("--normalize", action="store_true", help="scale the output to peak 0.9")
    p.add_argument("--subtype", default="FLOAT", help="soundfile subtype of OUT.wav (FLOAT, PCM_16, ...)")
    p.set_defaults(func=cmd_beamform)
