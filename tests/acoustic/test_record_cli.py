"""``dps acoustic record``: tracks' beamformed audio from the real bus into WAV files.

Real router, a recorder process and a publisher process (tests/acoustic/_audio_publisher.py) sending
AudioChunks of known tones; truth: the tones' samples, the dropped and duplicated chunk, the malformed
payload.
"""

import subprocess

import numpy as np
import soundfile as sf

from tests.conftest import spawn, stop

FS, N, K = 16000, 1600, 20


def _tone(freq_hz, n0, n1):
    n = np.arange(n0, n1)
    return np.round(12000 * np.sin(2 * np.pi * freq_hz * n / FS)).astype(np.int16)


def test_record_writes_each_track_on_its_timeline(router, tmp_path):
    out = tmp_path / "wav"
    rec = spawn(["-m", "common.cli", "acoustic", "record", "--connect", router.endpoint, "--site", "rec",
                 "--out", str(out), "--duration", "12"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        while len(lines) < 5 and not any("recording" in ln for ln in lines):  # (a plain bus first warns: no TLS)
            lines.append(rec.stderr.readline())
        assert "recording" in lines[-1], lines
        pub = spawn(["tests/acoustic/_audio_publisher.py", router.endpoint, "rec"], stdout=subprocess.PIPE, text=True)
        assert pub.wait(30) == 0
        stdout, _ = rec.communicate(timeout=30)
    finally:
        stop(rec)
    assert rec.returncode == 0
    y7, fs7 = sf.read(out / "arr1_track7.wav", dtype="int16")
    y8, fs8 = sf.read(out / "arr1_track8.wav", dtype="int16")
    assert fs7 == fs8 == FS
    # track 8: every chunk, bit-exact
    np.testing.assert_array_equal(y8, _tone(880.0, 0, K * N))
    # track 7: same length (the dropped chunk is 0.1 s of silence, the duplicate written once)
    assert y7.size == K * N
    np.testing.assert_array_equal(y7[5 * N:6 * N], 0)
    keep = np.r_[0:5 * N, 6 * N:K * N]
    np.testing.assert_array_equal(y7[keep], _tone(440.0, 0, K * N)[keep])
    # dominant frequencies are the tracks' own
    for y, f in ((y7, 440.0), (y8, 880.0)):
        spec = np.abs(np.fft.rfft(y.astype(float)))
        assert abs(np.argmax(spec) * FS / y.size - f) < 2.0
    assert "arr1_track7.wav: 19 chunks, 2.00 s at 16000 Hz (0.10 s of gaps filled)" in stdout
    assert "arr1_track8.wav: 20 chunks, 2.00 s" in stdout
    assert "'duplicate': 1" in stdout
    assert "rejected by the codec: {'" in stdout and "none" not in stdout.split("rejected by the codec:")[1].split(";")[0]
