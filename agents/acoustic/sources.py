"""Audio sources behind one interface: ``read_block() -> (block (n_mics, n) float32, t_capture)``.

- ``SimAudioSource``: renders the array's signals in-process from the deterministic world
  (agents/sim/acoustics.py), paced by the scenario clock (or as fast as possible);
- ``FileAudioSource``: a multichannel WAV/FLAC (soundfile); channel count and sample rate must
  match the array config, else ``SourceError`` naming both;
- ``DeviceAudioSource``: a live PortAudio device through ``sounddevice`` (imported lazily; a clear
  ``SourceError`` when the package or the device is missing).
``t_capture`` is the UNIX time (local clock) of the block's first sample; ``None`` at end of stream.
Blocks are microphone-ordered (the array's channel map applied).

Newest data first (issue 18): a real-time source (simulated and paced, file with ``realtime``, device)
whose consumer is more than ``max_lag_s`` behind skips the late whole blocks and delivers the newest
complete one (:func:`blocks_to_skip`); ``dropped_blocks`` counts what it skipped (the agent reports it
as the ``dropped_blocks`` counter). Nothing queues without bound. ``last_wait_s`` is the time the last
``read_block`` spent waiting for its audio (the rest of a loop iteration is work: agents/acoustic/realtime.py).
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


def blocks_to_skip(lag_samples: float, block: int, max_lag_samples: float) -> int:
    """Whole blocks to skip so that the next block delivered is the newest complete one.

    lag_samples: samples already captured beyond the end of the next block to deliver (>= 0 when the
    consumer is behind); nothing is skipped while that lag is at most ``max_lag_samples``. After
    skipping k blocks the delivered block ends less than one block before "now"."""
    if not lag_samples > max_lag_samples or block <= 0:
        return 0
    return int(lag_samples // block)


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


class SimAudioSource:
    """Blocks rendered from the simulated world for one array placement (same code as offline).

    ``progress(text)`` receives the start-up steps (voice synthesis, room impulse responses i/n; cached on
    disk for the next start, agents/sim/acoustics.py). With ``await_start`` in the config the scenario
    clock is not started yet: call :meth:`start` with the simulator's t0 before the first ``read_block``.
    Paced (``pace``): a block is returned once the scenario clock has reached its end; a consumer more
    than ``max_lag_s`` behind gets the newest complete block, the skipped ones are not rendered and are
    counted in ``dropped_blocks``.
    """

    def __init__(self, sim_cfg, block: int = 1024, pace: bool = True, quiet: bool = True,
                 max_lag_s: float = 0.5, progress=None):
        from agents.sim.acoustics import SceneRenderer
        from agents.sim.source import ScenarioClock
        from agents.sim.world import World

        self.cfg = sim_cfg
        self.clock = ScenarioClock(sim_cfg)
        self.world = World(sim_cfg.scenario, sim_cfg.seed)
        self.block = -(-block // 256) * 256
        self.renderer = SceneRenderer(self.world, sim_cfg.sensor, t_start_s=0.0, quiet=quiet, progress=progress)
        self.array = self.renderer.array
        self.pace = pace
        self.max_lag_s = max_lag_s
        self.dropped_blocks = 0
        self.last_wait_s = 0.0
        if self.clock.started:
            self._seek(self.clock.scenario_time(time.time()))

    @property
    def started(self) -> bool:
        return self.clock.started

    def start(self, t0_unix: float) -> None:
        """Start the scenario clock at UNIX ``t0_unix`` (from the simulator's ScenarioStart); a start in
        the past begins at the current scenario time (joining late is not dropping)."""
        self.clock.start(t0_unix)
        self._seek(self.clock.scenario_time(time.time()))

    def _seek(self, t_s: float) -> None:
        """Continue rendering at scenario time ``t_s`` (rounded down to whole blocks; never backwards)."""
        r = self.renderer.renderer
        target = int(max(0.0, t_s) * self.array.sample_rate_hz) // self.block * self.block
        if target > r.sample:
            r.sample = target
            r._tail = r._tail[:, :0]

    def read_block(self) -> tuple[np.ndarray | None, float | None]:
        if not self.clock.started:
            raise SourceError("simulated audio: the scenario has not started (call start(t0) first)")
        fs = self.array.sample_rate_hz
        r = self.renderer.renderer
        if self.pace:
            lag = self.clock.scenario_time(time.time()) * fs - (r.sample + self.block)
            k = blocks_to_skip(lag, self.block, self.max_lag_s * fs)
            if k > 0:  # overloaded consumer (or --fast on a busy machine): drop audio like a real capture
                r.sample += k * self.block
                r._tail = r._tail[:, :0]
                self.dropped_blocks += k
        t_s = self.renderer.t_s
        if t_s >= self.world.duration_s:
            return None, None
        x = self.renderer.read(self.block)
        t_end_unix = self.clock.unix_at(t_s + self.block / fs)
        self.last_wait_s = 0.0
        if self.pace:
            wait = t_end_unix - time.time()
            if wait > 0:
                time.sleep(wait)
                self.last_wait_s = wait
        return x, self.clock.unix_at(t_s)

    def close(self) -> None:
        pass


class DeviceAudioSource:
    """Live capture through PortAudio (``sounddevice``).

    PortAudio keeps captured audio in its own ring buffer; a consumer more than ``max_lag_s`` behind
    reads and discards the late whole blocks (``dropped_blocks``; an input overflow, audio PortAudio
    itself lost, counts one more) and gets the newest one."""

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
