"""The acoustic agent's interface: its audio source protocol and the plugin protocol of the source types
it does not implement itself (the simulator's). The simulator imports this module and agents/acoustic/array.py
(the array geometry), never the agent's internals.

**Audio source** (:class:`AudioSource`): ``read_block() -> (block (n_mics, n) float32, t_capture)``.
``t_capture`` is the UNIX time (s) of the block's first sample; ``(None, None)`` at end of stream. Blocks
are microphone-ordered (the array's channel map applied). ``local_clock`` says whether the stamps are on
this machine's clock (the agent NTP-corrects them) or given by the source (a file's ``t0_unix``). The
agent's own sources (``type: file | device``) are in agents/acoustic/sources.py.

Newest data first (issue 18): a real-time source (simulated and paced, file with ``realtime``, device)
whose consumer is more than ``max_lag_s`` behind skips the late whole blocks and delivers the newest
complete one (:func:`blocks_to_skip`); ``dropped_blocks`` counts what it skipped (the agent reports it
as the ``dropped_blocks`` counter). Nothing queues without bound. ``last_wait_s`` is the time the last
``read_block`` spent waiting for its audio (the rest of a loop iteration is work: agents/acoustic/realtime.py).

**Plugins** (any other ``type``, e.g. ``source: {type: sim, ...}`` -> the simulator's ``PLUGIN`` in
agents/sim/audio_source.py, through :mod:`agents.plugins`): the agent's config keeps the section as a
``PluginSourceConfig``, and the agent calls ``agents.plugins.resolve("acoustic", source)`` once at start (a
``PluginError`` is published as state ``failed`` with its message, exit code 2). The plugin object (:class:`AudioSourcePlugin`) offers:

- ``config_model``: the pydantic model of the whole section (the simulator's: ``SimSourceConfig``);
- ``start_gate(cfg, node) -> StartGate | None``: called before the heavy start-up work, so that it can
  subscribe on ``node`` to what starts the source (the simulator's ``ScenarioStart`` on
  ``node.keys.sim_start``); None when the source needs no start signal;
- ``open(cfg, node, block_len=, max_lag_s=, progress=) -> AudioSource``: the heavy start-up work, with its
  steps in words through ``progress(text)`` (the agent's status reason while ``starting``); a failure it
  can explain is a ``SourceError`` (or ``ValueError``) whose message becomes the ``failed`` reason (e.g.
  "espeak-ng missing: simulated voices cannot be rendered (apt-get install espeak-ng)").

Start gating: when ``start_gate`` gave a gate and the opened source is not ``started``, the agent reports
``ready`` with ``gate.waiting_reason()`` (or "waiting for the scenario to start"), blocks in
``gate.wait(node.stop_event)`` (None: stopped first, the agent exits 0) and calls ``source.start(t0_unix)``
before its first ``read_block``. A source may expose ``speed`` (its seconds of audio per wall-clock
second, 1 when absent) for the agent's real-time budget.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol

import numpy as np
from pydantic import BaseModel

from agents.acoustic.array import ArrayConfig


class SourceError(RuntimeError):
    """A source that cannot be opened or read (message names the file/device and the reason)."""


class AudioSource(Protocol):
    """Blocks of the array's microphone signals, newest first when the consumer is late (module docstring)."""

    array: ArrayConfig
    local_clock: bool        # stamps on this machine's clock (NTP-corrected by the agent)
    dropped_blocks: int      # whole blocks skipped so far (consumer late)
    last_wait_s: float       # time the last read_block waited for its audio (s)

    def read_block(self) -> tuple[np.ndarray | None, float | None]: ...

    def close(self) -> None: ...


class StartGate(Protocol):
    """What starts a gated source (the simulator's scenario start): the agent waits on it once ready."""

    def waiting_reason(self) -> str:
        """The ``ready`` status reason while waiting ("" once the start is known)."""
        ...

    def wait(self, stop_event) -> float | None:
        """Block until the start is known: its UNIX time, or None when ``stop_event`` is set first."""
        ...


class AudioSourcePlugin(Protocol):
    """A source type served by another package (``agents.plugins.PLUGINS[("acoustic", type)]``)."""

    config_model: type[BaseModel]

    def start_gate(self, cfg: Any, node: Any) -> StartGate | None: ...

    def open(self, cfg: Any, node: Any, *, block_len: int, max_lag_s: float,
             progress: Callable[[str], None] | None = None) -> AudioSource: ...


def blocks_to_skip(lag_samples: float, block: int, max_lag_samples: float) -> int:
    """Whole blocks to skip so that the next block delivered is the newest complete one.

    lag_samples: samples already captured beyond the end of the next block to deliver (>= 0 when the
    consumer is behind); nothing is skipped while that lag is at most ``max_lag_samples``. After
    skipping k blocks the delivered block ends less than one block before "now"."""
    if not lag_samples > max_lag_samples or block <= 0:
        return 0
    return int(lag_samples // block)
