"""The vision agent's own frame sources (``interface.py``): ``read() -> (bgr, t_capture) | None``.

- ``VideoFileSource``: a video file (anything ``cv2.VideoCapture`` reads) or a directory of
  images (sorted by name); ``t_capture = t0_unix + index / fps``.
- ``LiveSource``: a camera index or a stream URL (``cv2.VideoCapture``); ``t_capture`` is the
  clock's time at the grab.

Any other ``source: {type: ...}`` (the simulator's rendered camera) is a plugin (``agents/plugins.py``).
``read`` returns ``(bgr (H, W, 3) uint8, t_capture UNIX s)`` or None at the end of the stream.
Opening a source that cannot deliver frames raises ``SourceError`` with a message naming it.

Newest data first
-----------------
A real-time source never queues: when its consumer is slower than its frame rate, ``read`` returns
the newest frame and counts the frames it skipped in ``source.dropped`` (the agent reports them as
``dropped_frames``); ``source.delivered`` counts the frames returned.

- ``VideoFileSource`` with ``realtime``: frames that are already late are skipped with ``grab()`` (no
  decode) or, for an image directory, not read at all.
- ``LiveSource``: a grabber thread reads the device continuously and keeps only the latest frame and its
  grab time (NTP clock); a frame overwritten before ``read`` took it is counted as dropped. ``read``
  returns the newest frame not returned yet, waiting up to ``wait_s`` for one, and never queues.
"""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Callable, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.vision.interface import FrameSource, SourceError, sleep_until_stopped

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class VideoSourceConfig(BaseModel):
    """A recorded video file or a directory of frames."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["video"] = "video"
    path: str = Field(min_length=1, description="video file or directory of images")
    fps: float | None = Field(None, gt=0, le=1000, description="frame rate; None = from the file (else 15)")
    t0_unix: float = Field(0.0, description="capture time of frame 0, UNIX s")
    realtime: bool = Field(False, description="pace frames at fps (agent) instead of as fast as possible; "
                                              "frames that are already late are skipped and counted")


class LiveSourceConfig(BaseModel):
    """A live camera (index) or a network stream (URL: rtsp://, http://, ...)."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["live"] = "live"
    device: int | str = Field(description="camera index (0, 1, ...) or stream URL")
    width_px: int | None = Field(None, gt=0, le=8192, description="requested width, px")
    height_px: int | None = Field(None, gt=0, le=8192, description="requested height, px")
    wait_s: float = Field(1.0, gt=0, le=60, description="read() waits this long for a new frame, s")
    max_grab_failures: int = Field(
        50, ge=1, description="consecutive failed grabs (20 ms apart) after which the stream counts as ended")


SourceConfig = VideoSourceConfig | LiveSourceConfig  # the agent's own types; others are plugins


class VideoFileSource:
    """Frames of a video file or an image directory, stamped ``t0_unix + index / fps``.

    With ``realtime`` frame k is due ``k / fps`` after the first read; late frames are skipped (``dropped``).
    """

    def __init__(self, config: VideoSourceConfig, now: Callable[[], float] = time.time,
                 stop_event: threading.Event | None = None) -> None:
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
        self.rate_hz = self.fps
        self.index = 0
        self.dropped = 0
        self.delivered = 0
        self._now = now
        self._stop = stop_event
        self._start_wall: float | None = None

    def _skip_late(self) -> bool:
        """Skip the frames already due before now (grab without decode); False at the end of the file."""
        if self._start_wall is None:
            self._start_wall = self._now()
        due = math.floor((self._now() - self._start_wall) * self.fps + 1e-9)
        while self.index < due:
            if self._files is not None:
                if self.index >= len(self._files):
                    return False
            elif not self._cap.grab():
                return False
            self.index += 1
            self.dropped += 1
        return True

    def read(self) -> tuple[np.ndarray, float] | None:
        if self.config.realtime and not self._skip_late():
            return None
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
        if self.config.realtime and sleep_until_stopped(self._start_wall + self.index / self.fps - self._now(), self._stop):
            return None
        t = self.config.t0_unix + self.index / self.fps
        self.index += 1
        self.delivered += 1
        return frame, t

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()


class LiveSource:
    """A camera index or stream URL read by a grabber thread that keeps only the latest frame.

    Frames are stamped with ``now()`` (the NTP clock) at the grab. ``grabbed``: frames the thread read;
    ``dropped``: frames overwritten before ``read`` took them; ``delivered``: frames returned;
    ``failures``: failed grabs; ``ended``: the stream stopped delivering (``max_grab_failures`` in a row).
    ``rate_hz``: measured grab rate (frames per second over the last few seconds).
    """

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
        try:  # a driver queue of one frame where the backend supports it (V4L2, some RTSP backends)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        except cv2.error:
            pass
        self._cap = cap
        self._now = now
        self._cond = threading.Condition()
        self._latest: tuple[np.ndarray, float] | None = None
        self._seq = 0  # frames stored by the grabber
        self._taken = 0  # seq of the last frame read() returned
        self._grab_times: list[float] = []  # monotonic times of the last grabs (rate)
        self.grabbed = 0
        self.dropped = 0
        self.delivered = 0
        self.failures = 0
        self.ended = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab_loop, name="grabber", daemon=True)
        self._thread.start()

    @property
    def rate_hz(self) -> float:
        with self._cond:
            ts = list(self._grab_times)
        return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) >= 2 and ts[-1] > ts[0] else 0.0

    def _grab_loop(self) -> None:
        consecutive = 0
        while not self._stop.is_set():
            ok = self._cap.grab()
            t = self._now()
            frame = None
            if ok:
                ok, frame = self._cap.retrieve()
            if not ok or frame is None:
                self.failures += 1
                consecutive += 1
                if consecutive >= self.config.max_grab_failures:
                    break
                self._stop.wait(0.02)
                continue
            consecutive = 0
            mono = time.monotonic()
            with self._cond:
                if self._seq > self._taken:
                    self.dropped += 1  # the previous frame was never read: overwritten
                self._latest = (frame, t)
                self._seq += 1
                self.grabbed += 1
                self._grab_times.append(mono)
                while self._grab_times and mono - self._grab_times[0] > 3.0:
                    self._grab_times.pop(0)
                self._cond.notify_all()
        with self._cond:
            self.ended = True
            self._cond.notify_all()

    def read(self) -> tuple[np.ndarray, float] | None:
        """The newest frame not returned yet, waiting up to ``wait_s`` for one; None when none came (or the
        stream ended: see ``ended``)."""
        deadline = time.monotonic() + self.config.wait_s
        with self._cond:
            while self._seq == self._taken:
                left = deadline - time.monotonic()
                if self.ended or left <= 0:
                    return None
                self._cond.wait(left)
            self._taken = self._seq
            self.delivered += 1
            return self._latest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if not self._thread.is_alive():  # a grab blocked on a dead stream: never release under it (the process ends)
            self._cap.release()


def open_source(config: SourceConfig, now: Callable[[], float] = time.time,
                stop_event: threading.Event | None = None) -> FrameSource:
    """The source one of the agent's own configs describes (video / live); ``stop_event`` interrupts the waits
    of the video source. Plugin sources are opened by their plugin (``interface.py``)."""
    if isinstance(config, VideoSourceConfig):
        return VideoFileSource(config, now=now, stop_event=stop_event)
    if isinstance(config, LiveSourceConfig):
        return LiveSource(config, now=now)
    raise SourceError(f"source: unknown source config {type(config).__name__}")
