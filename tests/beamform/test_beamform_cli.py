"""``dps acoustic beamform`` offline command: array YAML (ArrayConfig), multichannel WAV in, mono WAV out."""

import argparse

import numpy as np
import pytest
import soundfile as sf

from agents.acoustic import beamform_cli
from agents.acoustic.array import ArrayConfig, mic_positions_site, save_array_yaml
from tests.speaker import _scenes as S

FS = 16000


def run(argv):
    p = argparse.ArgumentParser(prog="dps acoustic")
    beamform_cli.add_commands(p.add_subparsers(dest="cmd", required=True))
    args = p.parse_args(argv)
    return args.func(args)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Rotated array with a permuted channel map; target silent in the first 0.6 s, interferer talking."""
    d = tmp_path_factory.mktemp("bf")
    M = 16
    perm = list(np.random.default_rng(0).permutation(M))
    cfg = ArrayConfig(n_mics=M, diameter_m=0.3, x_m=3.0, y_m=2.5, heading_rad=0.6, channel_map=perm,
                      sample_rate_hz=FS)
    save_array_yaml(cfg, d / "array.yaml")
    mic = mic_positions_site(cfg)
    tgt, itf = (4.3, 3.4), (1.7, 1.5)
    h_t, h_i = S.rirs(mic, [tgt, itf], None)
    n = int(1.8 * FS)
    s_t = np.concatenate([np.zeros(int(0.6 * FS)), S.utterance(S.VOICES[0], [0])])[:n]
    s_i = S.utterance(S.VOICES[1], [1, 2], 2.0)[:n]
    x_t, x_i = S.convolve(h_t, s_t, n), S.convolve(h_i, s_i, n)
    x_i *= np.sqrt(S.active_power(x_t[0]) / S.active_power(x_i[0]))
    rng = np.random.default_rng(1)
    noise = S.sensor_noise(x_t.shape, S.active_power(x_t[0]) * 1e-3, rng)
    chans = np.zeros((M, n))
    chans[perm] = x_t + x_i + noise             # channel perm[k] carries mic k
    sf.write(d / "rec.wav", chans.T.astype(np.float32), FS, subtype="FLOAT")
    return {"dir": d, "tgt": tgt, "x_t": x_t, "x_i": x_i, "n": n}


def sir_gain_db(y, rec):
    """SIR of the output against the clean images, by least-squares projection on each image at mic 0."""
    n0 = int(0.7 * FS)
    t, i = rec["x_t"][0][n0:], rec["x_i"][0][n0:]
    A = np.stack([t, i], axis=1)
    coef, *_ = np.linalg.lstsq(A, y[n0:], rcond=None)
    return 20 * np.log10(abs(coef[0]) / max(abs(coef[1]), 1e-12)) , coef


def test_mvdr_file_roundtrip_attenuates_interferer(recording):
    d = recording["dir"]
    out = d / "out.wav"
    rc = run(["beamform", str(d / "rec.wav"), "--array", str(d / "array.yaml"), "--at", *map(str, recording["tgt"]),
              "--out", str(out), "--noise-from", "0.0", "0.55"])
    assert rc == 0
    y, fs = sf.read(out)
    assert fs == FS and y.ndim == 1 and y.size == recording["n"]
    gain, coef = sir_gain_db(y, recording)
    assert abs(coef[0] - 1.0) < 0.05          # target passes with unit gain (anechoic, distortionless)
    assert gain > 25.0                         # interferer is 25 dB weaker relative to mic 0


def test_das_and_blind_mvdr(recording, tmp_path):
    d = recording["dir"]
    for method, extra, floor in [("das", [], 3.0), ("mvdr", [], 15.0)]:
        out = tmp_path / f"{method}.wav"
        assert run(["beamform", str(d / "rec.wav"), "--array", str(d / "array.yaml"), "--at",
                    *map(str, recording["tgt"]), "--out", str(out), "--method", method, *extra]) == 0
        gain, _ = sir_gain_db(sf.read(out)[0], recording)
        assert gain > floor, (method, gain)


def test_bad_inputs_give_clear_errors(recording, tmp_path, capsys):
    d = recording["dir"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("n_mics: 1\n")  # (any count from 2 is an array: 7 with a centre capsule is one)
    assert run(["beamform", str(d / "rec.wav"), "--array", str(bad), "--at", "1", "1", "--out", str(tmp_path / "o.wav")]) == 2
    assert "n_mics" in capsys.readouterr().err
    small = tmp_path / "small.yaml"
    save_array_yaml(ArrayConfig(n_mics=8, sample_rate_hz=FS), small)
    assert run(["beamform", str(d / "rec.wav"), "--array", str(small), "--at", "1", "1", "--out", str(tmp_path / "o.wav")]) == 2
    assert "16 channels" in capsys.readouterr().err
    assert run(["beamform", str(tmp_path / "missing.wav"), "--array", str(d / "array.yaml"), "--at", "1", "1",
                "--out", str(tmp_path / "o.wav")]) == 2
    assert "cannot read audio" in capsys.readouterr().err
    wrong_fs = tmp_path / "fs.yaml"
    save_array_yaml(ArrayConfig(n_mics=16, sample_rate_hz=48000), wrong_fs)
    assert run(["beamform", str(d / "rec.wav"), "--array", str(wrong_fs), "--at", "1", "1", "--out", str(tmp_path / "o.wav")]) == 2
    assert "sample_rate_hz" in capsys.readouterr().err
    assert run(["beamform", str(d / "rec.wav"), "--array", str(d / "array.yaml"), "--at", "3.15", "2.5",
                "--out", str(tmp_path / "o.wav")]) == 2
    assert "microphone" in capsys.readouterr().err
