"""``dps acoustic check`` (issue 21 item 2): a short simulated recording, its truth in the simulator's
events format, the real CLI process; it prints per-fix error / sigma / NEES and the summary."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import soundfile as sf

from agents.acoustic.array import ArrayConfig, save_array_yaml

sys.path.insert(0, str(Path(__file__).parent))
from test_any_array import FS, _render  # noqa: E402

DPS = str(Path(sys.executable).with_name("dps"))


def _files(tmp_path):
    arr = ArrayConfig(array_id="r6", n_mics=7, diameter_m=0.0926, center_mic=True, sample_rate_hz=FS,
                      x_m=1.0, y_m=2.0, heading_rad=0.4)
    srcs = [(3.0, 3.5), (0.0, 4.0)]
    x = _render(arr, [(s, 0.1 + 0.6 * k) for k, s in enumerate(srcs)], seed=21, noise_db=35.0)
    sf.write(tmp_path / "r6.wav", x.T, FS, subtype="FLOAT")
    save_array_yaml(arr, tmp_path / "r6.yaml")
    with open(tmp_path / "truth.jsonl", "w") as f:  # the format of dps sim render's <array>_events.jsonl
        for k, s in enumerate(srcs):
            f.write(json.dumps({"t_s": 0.1 + 0.6 * k, "t1_s": 0.45 + 0.6 * k, "kind": "speech", "source": f"s{k}",
                                "x_m": s[0], "y_m": s[1], "z_m": 1.5}) + "\n")
    return tmp_path / "r6.wav", tmp_path / "r6.yaml", tmp_path / "truth.jsonl"


def test_check_prints_error_sigma_and_nees(tmp_path):
    wav, yml, truth = _files(tmp_path)
    r = subprocess.run([DPS, "acoustic", "check", str(wav), "--array", str(yml), "--truth", str(truth),
                        "--source-height", "1.5"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].split() == ["t_s", "kind", "bearing", "truth", "err_deg", "sigma", "NEES"]
    rows = [ln.split() for ln in lines[1:-1]]
    assert len(rows) >= 2
    for row in rows:
        err, sigma, nees = map(float, row[4:7])
        assert abs(err) < 2.0 and 0.0 < sigma < 10.0 and 0.0 <= nees < 1e4
    assert "NEES per dof" in lines[-1] and "bearing error median" in lines[-1]
    r = subprocess.run([DPS, "acoustic", "check", str(wav), "--array", str(yml), "--truth", str(truth),
                        "--source-height", "1.5", "--json"], capture_output=True, text=True, timeout=120)
    s = json.loads(r.stdout.strip().splitlines()[-1])["summary"]
    assert s["fixes"] == len(rows) and np.isfinite(s["nees_per_dof"]) and s["median_err_deg"] < 2.0


def test_check_bad_truth_names_line_and_field(tmp_path):
    wav, yml, truth = _files(tmp_path)
    truth.write_text('{"t_s": 0.1, "x_m": 1.0}\n')
    r = subprocess.run([DPS, "acoustic", "check", str(wav), "--array", str(yml), "--truth", str(truth)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "truth.jsonl:1" in r.stderr and "x_m/y_m or bearing_deg" in r.stderr


def test_locate_accepts_every_sample_array_with_its_channel_map(tmp_path):
    """dps acoustic locate on each deploy/arrays/ file as shipped: the WAV carries the array's input channels
    (channel_map: a ReSpeaker's processed and playback channels, the UMA-8's centre on channel 0)."""
    from agents.acoustic.array import load_array_yaml, site_to_sensor
    from test_any_array import ARRAYS

    for path in ARRAYS:
        arr = load_array_yaml(path)
        src = (arr.x_m + 1.2, arr.y_m + 1.6)  # in front of every array (y > 0 of the sensor frame)
        x = _render(arr, [(src, 0.1)], seed=31, noise_db=35.0)
        wav = np.zeros((arr.channels, x.shape[1]), np.float32)
        wav[arr.channel_map if arr.channel_map is not None else np.arange(arr.n_mics)] = x
        sf.write(tmp_path / f"{path.stem}.wav", wav.T, FS, subtype="FLOAT")
        r = subprocess.run([DPS, "acoustic", "locate", str(tmp_path / f"{path.stem}.wav"), "--array", str(path),
                            "--source-height", "1.5"], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (path.stem, r.stderr)
        ms = [json.loads(ln) for ln in r.stdout.splitlines()]
        assert ms, (path.stem, r.stderr)
        q = site_to_sensor(np.asarray(src), arr)
        tb = np.arctan2(q[1], q[0])
        for m in ms:
            d = m["detections"][0]
            if d["kind"] == "bearing":
                b = d["z"][0]
            else:
                qq = site_to_sensor(np.asarray(d["z"]), arr)
                b = np.arctan2(qq[1], qq[0])
            assert abs(np.rad2deg(np.angle(np.exp(1j * (b - tb))))) < 2.0, path.stem
