"""Audio sources: file checks name the channel count / sample rate, device absence is a clear error."""

import numpy as np
import pytest
import soundfile as sf

from agents.acoustic.array import ArrayConfig
from agents.acoustic.interface import SourceError
from agents.acoustic.sources import DeviceAudioSource, FileAudioSource


def _wav(path, ch, fs, n=2048):
    sf.write(str(path), np.zeros((n, ch), np.float32), fs, subtype="FLOAT")
    return path


def test_wrong_channel_count_and_rate_named(tmp_path):
    arr = ArrayConfig(array_id="a1")
    with pytest.raises(SourceError) as e:
        FileAudioSource(_wav(tmp_path / "x.wav", 8, 16000), arr)
    assert "8 channels" in str(e.value) and "expects 32" in str(e.value)
    with pytest.raises(SourceError) as e:
        FileAudioSource(_wav(tmp_path / "y.wav", 32, 48000), arr)
    assert "48000" in str(e.value) and "16000" in str(e.value)
    with pytest.raises(SourceError) as e:
        FileAudioSource(_wav(tmp_path / "z.wav", 4, 8000), arr)
    assert "4 channels" in str(e.value) and "8000" in str(e.value) and "16000" in str(e.value)


def test_file_source_blocks_and_channel_map(tmp_path):
    arr = ArrayConfig(n_mics=4, channel_map=[3, 2, 1, 0], n_channels=4, sample_rate_hz=8000)
    x = np.tile(np.arange(4, dtype=np.float32), (3000, 1))  # channel c holds value c
    sf.write(str(tmp_path / "m.wav"), x, 8000, subtype="FLOAT")
    src = FileAudioSource(tmp_path / "m.wav", arr, block=1024, t0_unix=100.0)
    b, t = src.read_block()
    assert b.shape == (4, 1024) and t == 100.0
    assert list(b[:, 0]) == [3.0, 2.0, 1.0, 0.0]
    b, t = src.read_block()
    assert t == pytest.approx(100.0 + 1024 / 8000)
    src.read_block()
    assert src.read_block() == (None, None)


def test_device_source_clear_error():
    try:
        import sounddevice  # noqa: F401,F841
    except (ImportError, OSError):
        with pytest.raises(SourceError, match="sounddevice"):
            DeviceAudioSource(ArrayConfig())
    else:
        with pytest.raises(SourceError, match="audio device"):
            DeviceAudioSource(ArrayConfig(), device="no such device 123")
