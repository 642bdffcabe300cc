"""The simulated audio source of the acoustic agent: ``source: {type: sim, ...}`` in its config.

``PLUGIN`` (``agents.plugins.PLUGINS[("acoustic", "sim")]``) implements the plugin protocol of
:mod:`agents.acoustic.interface`:

- ``config_model``: :class:`agents.sim.source.SimSourceConfig` (scenario, seed, t0_unix, speed, sensor,
  await_start);
- ``start_gate(cfg, node)``: a :class:`agents.sim.source.StartSignal` subscribed to the simulator's
  ``ScenarioStart`` on ``node.keys.sim_start``: with ``await_start`` the agent reports ready ("waiting for the
  scenario to start") and starts the source's scenario clock at the simulator's t0;
- ``open(cfg, node, block_len=, max_lag_s=, progress=)``: a paced :class:`SimAudioSource` rendering the array's
  signals in-process (agents/sim/acoustics.py); a missing espeak-ng (``VoiceSynthesisError``) becomes a
  ``SourceError`` with the same text, so the agent fails with that reason.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from agents.acoustic.interface import AudioSource, SourceError, blocks_to_skip
from agents.plugins import PluginSourceConfig
from agents.sim.source import ScenarioClock, SimSourceConfig, StartSignal


class SimAudioSource:
    """Blocks rendered from the simulated world for one array placement (same code as offline): an
    ``agents.acoustic.interface.AudioSource``.

    ``progress(text)`` receives the start-up steps (voice synthesis, room impulse responses i/n; cached on
    disk for the next start, agents/sim/acoustics.py). With ``await_start`` in the config the scenario
    clock is not started yet: call :meth:`start` with the simulator's t0 before the first ``read_block``.
    Paced (``pace``): a block is returned once the scenario clock has reached its end; a consumer more
    than ``max_lag_s`` behind gets the newest complete block, the skipped ones are not rendered and are
    counted in ``dropped_blocks``.
    """

    local_clock = True  # stamps: the scenario clock's wall-clock times on this machine

    def __init__(self, sim_cfg: SimSourceConfig | PluginSourceConfig, block: int = 1024, pace: bool = True,
                 quiet: bool = True, max_lag_s: float = 0.5, progress=None):
        from agents.sim.acoustics import SceneRenderer  # the room acoustics: loaded while the agent says "starting"
        from agents.sim.world import World

        if not isinstance(sim_cfg, SimSourceConfig):  # the agent config's section (PluginSourceConfig) or a mapping
            sim_cfg = SimSourceConfig.model_validate(sim_cfg.fields() if hasattr(sim_cfg, "fields") else sim_cfg)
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
    def speed(self) -> float:
        """Scenario seconds per wall-clock second (the agent's real-time budget)."""
        return self.cfg.speed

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


class SimAudioPlugin:
    """The ``type: sim`` source of the acoustic agent (plugin protocol of agents/acoustic/interface.py)."""

    config_model = SimSourceConfig

    def start_gate(self, cfg: SimSourceConfig, node) -> StartSignal:
        """The scenario start, subscribed before the heavy start-up so that an early ScenarioStart is not missed."""
        from common.messages import ScenarioStart

        start = StartSignal(cfg)
        node.subscribe(node.keys.sim_start, start.on_start, ScenarioStart)
        return start

    def open(self, cfg: SimSourceConfig, node, *, block_len: int, max_lag_s: float,
             progress: Callable[[str], None] | None = None) -> AudioSource:
        """A paced, quiet :class:`SimAudioSource` (raises SourceError when the voices cannot be synthesised)."""
        from agents.sim.acoustics import VoiceSynthesisError

        try:
            return SimAudioSource(cfg, block=block_len, pace=True, quiet=True, max_lag_s=max_lag_s, progress=progress)
        except VoiceSynthesisError as exc:
            raise SourceError(str(exc)) from exc


PLUGIN = SimAudioPlugin()
