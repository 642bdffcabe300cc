"""Frame sources: video file, image directory, simulator, and clear errors."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from agents.sim.source import SimSourceConfig
from agents.vision.sources import SimFrameSource, SourceError, VideoFileSource, VideoSourceConfig


def test_video_file_frames_and_timestamps(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15, (64, 48))
    for i in range(10):
        w.write(np.full((48, 64, 3), 20 * i, np.uint8))
    w.release()
    src = VideoFileSource(VideoSourceConfig(path=str(path), t0_unix=100.0))
    items = []
    while (it := src.read()) is not None:
        items.append(it)
    assert len(items) == 10 and src.fps == 15.0
    assert [t for _, t in items] == pytest.approx([100.0 + i / 15 for i in range(10)])
    assert abs(float(items[5][0].mean()) - 100.0) < 3.0  # MJPG is lossy


def test_missing_or_empty_sources_are_clear_errors(tmp_path):
    with pytest.raises(SourceError, match="does not exist"):
        VideoFileSource(VideoSourceConfig(path=str(tmp_path / "nope.avi")))
    with pytest.raises(SourceError, match="no images"):
        VideoFileSource(VideoSourceConfig(path=str(tmp_path)))
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"not a video")
    with pytest.raises(SourceError, match="cannot open video"):
        VideoFileSource(VideoSourceConfig(path=str(bad)))
    with pytest.raises(SourceError, match="nocam"):
        SimFrameSource(SimSourceConfig(scenario="one_intruder", sensor="nocam"), realtime=False)


def test_sim_source_renders_the_scenario_clock():
    src = SimFrameSource(SimSourceConfig(scenario="one_intruder", sensor="cam1", t0_unix=1000.0),
                         realtime=False)
    (f0, t0), (f1, t1) = src.read(), src.read()
    assert f0.shape == (src.camera.height_px, src.camera.width_px, 3) and f0.dtype == np.uint8
    assert (t0, t1) == pytest.approx((1000.0, 1000.0 + 1 / src.fps))
    assert src.last_mask is not None and src.last_mask.shape == f0.shape[:2]
