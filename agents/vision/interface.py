"""The interface of the static vision agent's frame sources, and what a source plugin must offer.

Frame source
------------
A :class:`FrameSource` delivers ``read() -> (bgr (H, W, 3) uint8, t_capture UNIX s) | None`` (None: the stream
ended, or it was stopped) and never queues: when its consumer is slower than its frame rate it returns the newest
frame and counts the skipped ones in ``dropped`` (``delivered`` counts the frames returned; ``rate_hz`` is the
source's frame rate, frames per wall second). Opening a source that cannot deliver frames raises
:class:`SourceError` with a message naming it. The agent's own types (video file, live camera) are in
``agents/vision/sources.py``.

Source plugin
-------------
Any other ``source: {type: X, ...}`` is served by the plugin ``agents.plugins.PLUGINS[("vision", X)]``
(the simulator's camera for ``type: sim``), an object offering (:class:`VisionSourcePlugin`):

- ``config_model``: the pydantic model of the whole ``source:`` section (``type`` included);
- ``camera_model(cfg) -> OmniCameraModel``: the camera the frames are taken with, used when the agent's config
  names no ``calibration`` file (raises :class:`SourceError` naming the source);
- ``open(cfg, node, *, robot_id) -> PreStartFrameSource``: the open source; it may subscribe to the bus on the
  agent's :class:`~common.node.Node` (``node.stop_event`` ends its waits, ``node.clock.now`` is its clock);
  ``robot_id`` is the agent's ``sim_robot_id`` (the robot whose pose a rendered camera should follow).

A plugin's source may know its first frames before its stream begins and may wait for an external start signal
(:class:`PreStartFrameSource`). The agent then, before its loop (states of ``agents/vision/main.py``):

1. if ``warmup_due()``: learns its background from ``warmup_frame(0 .. n-1)`` (state ``starting``, "learning the
   background, k of n frames"), cached under ``warmup_id()`` when that is not None (``warmup_cache.py``);
2. if ``awaits_start``: reports ``ready`` with ``waiting_reason()``, then blocks in ``wait_start(stop_event)``
   (False: stopped before the start, the agent exits 0); after it ``read`` delivers the stream's frames.
"""
from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from pydantic import BaseModel

from agents.vision.omnicam import OmniCameraModel

if TYPE_CHECKING:
    from common.node import Node


class SourceError(RuntimeError):
    """A source cannot be opened or read; the message names it and the reason."""


class FrameSource(Protocol):
    """A stream of camera frames, newest first (module docstring)."""

    dropped: int  # frames skipped because the consumer was behind
    delivered: int  # frames returned by read()

    def read(self) -> tuple[np.ndarray, float] | None:
        """The next frame (H, W, 3) BGR uint8 and its capture time (UNIX s), or None at the end."""
        ...

    def close(self) -> None: ...


class PreStartFrameSource(FrameSource, Protocol):
    """A plugin's source: a frame source whose first frames are known before its stream starts, and which may
    wait for an external start (a simulated scenario's start). Steps: module docstring."""

    rate_hz: float  # frames per wall second of the stream

    def warmup_due(self) -> bool:
        """True when the stream has not begun yet: the agent learns its background from ``warmup_frame``."""
        ...

    def warmup_frame(self, k: int) -> np.ndarray:
        """Frame ``k`` (0, 1, ...) of the stream (H, W, 3) BGR uint8, rendered before the start (own noise seed)."""
        ...

    def warmup_id(self) -> tuple[str, int, str] | None:
        """What fixes the warm-up frames, (scene JSON, seed, sensor id), for the cache key; None when they depend
        on live inputs (then they are not cached)."""
        ...

    @property
    def awaits_start(self) -> bool:
        """True when ``read`` delivers nothing before ``wait_start`` has returned True."""
        ...

    def waiting_reason(self) -> str:
        """The reason of the ``ready`` state while waiting for the start ("" when the start is already known)."""
        ...

    def wait_start(self, stop_event: threading.Event) -> bool:
        """Block until the start is known and start the stream's clock; False when ``stop_event`` came first."""
        ...


class VisionSourcePlugin(Protocol):
    """The object ``agents.plugins.resolve("vision", source)`` returns (module docstring)."""

    config_model: type[BaseModel]

    def camera_model(self, cfg: Any) -> OmniCameraModel:
        """The camera model of the source ``cfg`` (a validated ``config_model``); raises :class:`SourceError`."""
        ...

    def open(self, cfg: Any, node: "Node", *, robot_id: str) -> PreStartFrameSource:
        """The open source of ``cfg`` on the agent's node; raises :class:`SourceError`."""
        ...


def sleep_until_stopped(seconds: float, stop_event: threading.Event | None) -> bool:
    """Sleep ``seconds`` (interrupted by ``stop_event``); True when stopped. For sources that pace frames."""
    if seconds <= 0:
        return stop_event is not None and stop_event.is_set()
    if stop_event is None:
        time.sleep(seconds)
        return False
    return stop_event.wait(seconds)
