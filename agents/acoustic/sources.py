"""Audio sources behind one interface: ``read_block() -> (block (n_mics, n) float32, t_capture)``.

- ``SimAudioSource``: renders the array's signals in-process from the deterministic world
  (agents/sim/acoustics.py), paced by the scenario clock (or as fast as possible);
- ``FileAudioSource``: a multichannel WAV/FLAC (soundfile); channel count and sample rate must
  match the array config, else ``SourceError`` naming both;
- ``DeviceAudioSource``: a live PortAudio device through ``sounddevice`` (imported lazily; a clear
  ``SourceError`` when the package or the device is missing).
``t_capture`` is the UNIX time (local clock) of the block's first sample; ``None`` at end of stream.
Blocks are microphone-ordered (the array's channel map applied).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.acoustic.array import ArrayConfig, apply_channel_map


class SourceError(RuntimeError):
    """A source that cannot be opened or read (message names the file/device and the reason)."""


class AudioSource(Protocol):
    array: ArrayConfig

    def read_block(self) -> tuple[np.ndarray | None, float | None]: ...

    def close(self) -> None: ...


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

    def __init__(self, path: str | Path, array: ArrayConfig, block: int = 1024, t0_unix: float = 0.0,
                 realtime: bool = False):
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
        self._n = 0
        self._wall0 = time.monotonic()

    def read_block(self) -> tuple[np.ndarray | None, float | None]:
        x = self._f.read(self.block, dtype="float32", always_2d=True)
        if x.shape[0] == 0:
            return None, None
        t = self.t0 + self._n / self.array.sample_rate_hz
        self._n += x.shape[0]
        if self.realtime:
            lag = self._wall0 + self._n / self.array.sample_rate_hz - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        return apply_channel_map(x.T, self.array), t

    def close(self) -> None:
        self._f.close()


class SimAudioSource:
    """Blocks rendered from the simulated world for one array placement (same code as offline)."""

    def __init__(self, sim_cfg, block: int = 1024, pace: bool = True, quiet: bool = True,
                 max_lag_s: float = 2.0):
        from agents.sim.acoustics import SceneRenderer
        from agents.sim.source import ScenarioClock
        from agents.sim.world import World

        self.cfg = sim_cfg
        self.clock = ScenarioClock(sim_cfg)
        self.world = World(sim_cfg.scenario, sim_cfg.seed)
        t_start = max(0.0, self.clock.scenario_time(time.time()))
        self.renderer = SceneRenderer(self.world, sim_cfg.sensor, t_start_s=t_start, quiet=quiet)
        self.array = self.renderer.array
        self.block = -(-block // 256) * 256
        self.pace = pace
        self.max_lag_s = max_lag_s
        self.skipped_s = 0.0

    def read_block(self) -> tuple[np.ndarray | None, float | None]:
        if self.pace:
            # overloaded (e.g. --fast on a busy machine): drop audio like a real capture would
            behind = self.clock.scenario_time(time.time()) - self.renderer.t_s
            if behind > self.max_lag_s:
                r = self.renderer.renderer
                jump = int(behind * self.array.sample_rate_hz) // 256 * 256
                r.sample += jump
                r._tail = r._tail[:, :0]
                self.skipped_s += jump / self.array.sample_rate_hz
        t_s = self.renderer.t_s
        if t_s >= self.world.duration_s:
            return None, None
        x = self.renderer.read(self.block)
        t_end_unix = self.clock.unix_at(t_s + self.block / self.array.sample_rate_hz)
        if self.pace:
            wait = t_end_unix - time.time()
            if wait > 0:
                time.sleep(wait)
        return x, self.clock.unix_at(t_s)

    def close(self) -> None:
        pass


class DeviceAudioSource:
    """Live capture through PortAudio (``sounddevice``)."""

    def __init__(self, array: ArrayConfig, device=None, block: int = 1024):
        try:
            import sounddevice as sd  # noqa: F401  (optional dependency)
        except (ImportError, OSError) as exc:
            raise SourceError(
                "live audio needs the 'sounddevice' package and the PortAudio library "
                f"(pip install sounddevice; apt install libportaudio2): {exc}"
            ) from exc
        self.array = array
        self.block = block
        try:
            self._stream = sd.InputStream(device=device, channels=array.channels,
                                          samplerate=array.sample_rate_hz, blocksize=block, dtype="float32")
            self._stream.start()
        except Exception as exc:
            raise SourceError(f"audio device {device!r}: cannot open {array.channels} channels at "
                              f"{array.sample_rate_hz} Hz ({exc})") from exc

    def read_block(self) -> tuple[np.ndarray | None, float | None]:
        x, _overflow = self._stream.read(self.block)
        t = time.time() - self.block / self.array.sample_rate_hz
        return apply_channel_map(np.asarray(x).T, self.array), t

    def close(self) -> None:
        self._stream.stop()
        self._stream.close()
