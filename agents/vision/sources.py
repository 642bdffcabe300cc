"""Frame sources of the static vision agent behind one interface: ``read() -> (bgr, t_capture) | None``.

- ``SimFrameSource``: frames rendered in-process by the simulator (``agents.sim.camera_render``)
  from the deterministic world of a scenario; ``t_capture`` is the scenario clock's UNIX time.
- ``VideoFileSource``: a video file (anything ``cv2.VideoCapture`` reads) or a directory of
  images (sorted by name); ``t_capture = t0_unix + index / fps``.
- ``LiveSource``: a camera index or a stream URL (``cv2.VideoCapture``); ``t_capture`` is the
  clock's time at the grab.

``read`` returns ``(bgr (H, W, 3) uint8, t_capture UNIX s)`` or None at the end of the stream.
Opening a source that cannot deliver frames raises ``SourceError`` with a message naming it.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Literal, Protocol

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.sim.source import ScenarioClock, SimSourceConfig

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class SourceError(RuntimeError):
    """A source cannot be opened or read; the message names it and the reason."""


class FrameSource(Protocol):
    def read(self) -> tuple[np.ndarray, float] | None: ...

    def close(self) -> None: ...


class VideoSourceConfig(BaseModel):
    """A recorded video file or a directory of frames."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["video"] = "video"
    path: str = Field(min_length=1, description="video file or directory of images")
    fps: float | None = Field(None, gt=0, le=1000, description="frame rate; None = from the file (else 15)")
    t0_unix: float = Field(0.0, description="capture time of frame 0, UNIX s")
    realtime: bool = Field(False, description="pace frames at fps (agent) instead of as fast as possible")


class LiveSourceConfig(BaseModel):
    """A live camera (index) or a network stream (URL: rtsp://, http://, ...)."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["live"] = "live"
    device: int | str = Field(description="camera index (0, 1, ...) or stream URL")
    width_px: int | None = Field(None, gt=0, le=8192, description="requested width, px")
    height_px: int | None = Field(None, gt=0, le=8192, description="requested height, px")


SourceConfig = SimSourceConfig | VideoSourceConfig | LiveSourceConfig


class SimFrameSource:
    """Simulated camera: renders frame k at scenario time k / fps until the scenario ends."""

    def __init__(
        self,
        config: SimSourceConfig,
        realtime: bool = True,
        now: Callable[[], float] = time.time,
        noise: bool = True,
        robot_pose: Callable[[], object] | None = None,
    ) -> None:
        """``robot_pose``: the live robot's true pose (``LiveRobotPose.pose``) in a run where the robot agent
        drives the simulated robot; None renders the robot at its scripted/home pose."""
        from agents.sim.camera_render import render_frame
        from agents.sim.world import World

        try:
            self.world = World(config.scenario, seed=config.seed)
            self.placement = self.world.scenario.camera(config.sensor)
        except (KeyError, ValueError, OSError) as exc:
            raise SourceError(f"source: simulator {config.scenario!r}/{config.sensor!r}: {exc}") from exc
        self._render = render_frame
        self.config = config
        self.camera = self.placement.model
        self.fps = float(getattr(self.placement, "fps", 15.0))
        self.clock = ScenarioClock(config, now_unix=now())
        self.realtime = realtime
        self.noise = noise
        self._now = now
        self._robot_pose = robot_pose
        self.index = 0
        self.last_mask: np.ndarray | None = None  # ground-truth person mask of the last frame

    def read(self) -> tuple[np.ndarray, float] | None:
        t_s = self.index / self.fps
        if t_s > self.world.duration_s:
            return None
        t_unix = self.clock.unix_at(t_s)
        if self.realtime:
            wait = t_unix - self._now()
            if wait > 0:
                time.sleep(wait)
        pose = self._robot_pose() if self._robot_pose is not None else None
        bgr, mask = self._render(self.world, self.config.sensor, t_s, robot_pose=pose, frame_index=self.index,
                                 noise=self.noise)
        self.last_mask = mask
        self.index += 1
        return bgr, t_unix

    def close(self) -> None:
        pass


class VideoFileSource:
    """Frames of a video file or an image directory, stamped ``t0_unix + index / fps``."""

    def __init__(self, config: VideoSourceConfig, now: Callable[[], float] = time.time) -> None:
        self.config = config
        p = Path(config.path)
        self._files: list[Path] | None = None
        self._cap = None
        if p.is_dir():
            self._files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTS)
            if not self._files:
                raise SourceError(f"source: directory {p} holds no images ({', '.join(IMAGE_EXTS)})")
            fps = config.fps or 15.0
        else:
            if not p.exists():
                raise SourceError(f"source: video file {p} does not exist")
            cap = cv2.VideoCapture(str(p))
            if not cap.isOpened():
                raise SourceError(f"source: cannot open video {p} (unknown format or codec)")
            self._cap = cap
            fps = config.fps or (cap.get(cv2.CAP_PROP_FPS) or 0.0) or 15.0
        self.fps = float(fps)
        self.index = 0
        self._now = now
        self._start_wall: float | None = None

    def read(self) -> tuple[np.ndarray, float] | None:
        if self._files is not None:
            if self.index >= len(self._files):
                return None
            frame = cv2.imread(str(self._files[self.index]), cv2.IMREAD_COLOR)
            if frame is None:
                raise SourceError(f"source: cannot read image {self._files[self.index]}")
        else:
            ok, frame = self._cap.read()
            if not ok or frame is None:
                return None
        if self.config.realtime:
            if self._start_wall is None:
                self._start_wall = self._now()
            wait = self._start_wall + self.index / self.fps - self._now()
            if wait > 0:
                time.sleep(wait)
        t = self.config.t0_unix + self.index / self.fps
        self.index += 1
        return frame, t

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()


class LiveSource:
    """A camera index or stream URL; frames stamped with ``now()`` (the NTP clock) at the grab."""

    def __init__(self, config: LiveSourceConfig, now: Callable[[], float] = time.time) -> None:
        self.config = config
        dev = config.device
        if isinstance(dev, str) and dev.isdigit():
            dev = int(dev)
        cap = cv2.VideoCapture(dev)
        if not cap.isOpened():
            cap.release()
            what = f"camera index {dev}" if isinstance(dev, int) else f"stream {dev!r}"
            raise SourceError(f"source: cannot open {what} (no such device, no permission or unreachable)")
        if config.width_px:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, config.width_px)
        if config.height_px:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, config.height_px)
        self._cap = cap
        self._now = now
        self.failures = 0

    def read(self) -> tuple[np.ndarray, float] | None:
        ok = self._cap.grab()
        t = self._now()
        if not ok:
            self.failures += 1
            return None
        ok, frame = self._cap.retrieve()
        if not ok or frame is None:
            self.failures += 1
            return None
        return frame, t

    def close(self) -> None:
        self._cap.release()


def open_source(config: SourceConfig, now: Callable[[], float] = time.time, realtime: bool = True,
                robot_pose: Callable[[], object] | None = None) -> FrameSource:
    """The source a config describes (sim / video / live); ``robot_pose`` only concerns the simulator."""
    if isinstance(config, SimSourceConfig):
        return SimFrameSource(config, realtime=realtime, now=now, robot_pose=robot_pose)
    if isinstance(config, VideoSourceConfig):
        return VideoFileSource(config, now=now)
    if isinstance(config, LiveSourceConfig):
        return LiveSource(config, now=now)
    raise SourceError(f"source: unknown source config {type(config).__name__}")
