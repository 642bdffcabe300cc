"""The acoustic agent's own audio sources (``source: {type: file | device}``), behind the ``AudioSource``
interface of agents/acoustic/interface.py (which also says how other source types are plugged in):

- ``FileAudioSource``: a multichannel WAV/FLAC (soundfile); channel count and sample rate must
  match the array config, else ``SourceError`` naming both;
- ``DeviceAudioSource``: a live PortAudio device through ``sounddevice`` (imported lazily; a clear
  ``SourceError`` when the package or the device is missing).

Both skip to the newest block when their consumer is more than ``max_lag_s`` behind (``realtime`` files,
devices; interface.py ``blocks_to_skip``).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.acoustic.array import ArrayConfig, apply_channel_map
from agents.acoustic.interface import SourceError, blocks_to_skip


class FileSourceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: Literal["file"] = "file"
    path: str = Field(min_length=1, description="multichannel WAV/FLAC file")
    t0_unix: float = Field(0.0, description="UNIX time of the first sample")
    realtime: bool = Field(False, description="pace reading at the sample rate")


class DeviceSourceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: Literal["device"] = "device"
    device: str | int | None = Field(None, description="PortAudio device name or index (None = default)")


class FileAudioSource:
    """Blocks from a multichannel audio file; checks channel count and sample rate against the array."""

    local_clock = False  # stamps: t0_unix + sample / rate

    def __init__(self, path: str | Path, array: ArrayConfig, block: int = 1024, t0_unix: float = 0.0,
                 realtime: bool = False, max_lag_s: float = 0.5):
        import soundfile as sf

        self.path = Path(path)
        self.array = array
        self.block = block
        try:
            self._f = sf.SoundFile(str(self.path))
        except Exception as exc:  # soundfile raises RuntimeError/LibsndfileError
            raise SourceError(f"{self.path}: cannot open audio file ({exc})") from exc
        ch, fs = self._f.channels, self._f.samplerate
        problems = []
        if ch != array.channels:
            problems.append(f"{ch} channels, array {array.array_id!r} expects {array.channels}")
        if fs != array.sample_rate_hz:
            problems.append(f"sample rate {fs} Hz, array {array.array_id!r} expects {array.sample_rate_hz} Hz")
        if problems:
            self._f.close()
            raise SourceError(f"{self.path}: " + "; ".join(problems))
        self.t0 = t0_unix
        self.realtime = realtime
        self.max_lag_s = max_lag_s
        self.dropped_blocks = 0
        self.last_wait_s = 0.0
        self._n = 0
        self._wall0: float | None = None  # realtime: wall clock of sample 0, set by the first read

    def read_block(self) -> tuple[np.ndarray | None, float | None]:
        fs = self.array.sample_rate_hz
        if self.realtime:
            if self._wall0 is None:
                self._wall0 = time.monotonic()
            # the "captured" samples are those the wall clock has reached: skip to the newest block
            lag = (time.monotonic() - self._wall0) * fs - (self._n + self.block)
            k = min(blocks_to_skip(lag, self.block, self.max_lag_s * fs),
                    max(0, (self._f.frames - self._n) // self.block - 1))
            if k > 0:
                self._f.seek(self._n + k * self.block)
                self._n += k * self.block
                self.dropped_blocks += k
        x = self._f.read(self.block, dtype="float32", always_2d=True)
        if x.shape[0] == 0:
            return None, None
        t = self.t0 + self._n / fs
        self._n += x.shape[0]
        self.last_wait_s = 0.0
        if self.realtime:
            wait = self._wall0 + self._n / fs - time.monotonic()
            if wait > 0:
                time.sleep(wait)
                self.last_wait_s = wait
        return apply_channel_map(x.T, self.array), t

    def close(self) -> None:
        self._f.close()


class DeviceAudioSource:
    """Live capture through PortAudio (``sounddevice``).

    PortAudio keeps captured audio in its own ring buffer; a consumer more than ``max_lag_s`` behind
    reads and discards the late whole blocks (``dropped_blocks``; an input overflow, audio PortAudio
    itself lost, counts one more) and gets the newest one."""

    local_clock = True

    def __init__(self, array: ArrayConfig, device=None, block: int = 1024, max_lag_s: float = 0.5):
        try:
            import sounddevice as sd  # noqa: F401  (optional dependency)
        except (ImportError, OSError) as exc:
            raise SourceError(
                "live audio needs the 'sounddevice' package and the PortAudio library "
                f"(pip install sounddevice; apt install libportaudio2): {exc}"
            ) from exc
        self.array = array
        self.block = block
        self.max_lag_s = max_lag_s
        self.dropped_blocks = 0
        self.last_wait_s = 0.0
        try:
            self._stream = sd.InputStream(device=device, channels=array.channels,
                                          samplerate=array.sample_rate_hz, blocksize=block, dtype="float32")
            self._stream.start()
        except Exception as exc:
            raise SourceError(f"audio device {device!r}: cannot open {array.channels} channels at "
                              f"{array.sample_rate_hz} Hz ({exc})") from exc

    def read_block(self) -> tuple[np.ndarray | None, float | None]:
        fs = self.array.sample_rate_hz
        k = blocks_to_skip(self._stream.read_available - self.block, self.block, self.max_lag_s * fs)
        if k > 0:
            self._stream.read(k * self.block)
            self.dropped_blocks += k
        t_read = time.monotonic()
        x, overflow = self._stream.read(self.block)
        self.last_wait_s = time.monotonic() - t_read
        if overflow:
            self.dropped_blocks += 1
        # the block's first sample: the block and what is already buffered after it lie before "now"
        t = time.time() - (self._stream.read_available + self.block) / fs
        return apply_channel_map(np.asarray(x).T, self.array), t

    def close(self) -> None:
        self._stream.stop()
        self._stream.close()
