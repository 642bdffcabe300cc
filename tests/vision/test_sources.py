"""Frame sources: video file, image directory, simulator, and clear errors."""
from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from agents.sim.source import SimSourceConfig
from agents.sim.vision_source import SimFrameSource
from agents.vision.sources import SourceError, VideoFileSource, VideoSourceConfig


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


# --- newest data first: a consumer slower than the source gets the newest frame, the rest are counted ---------

class FakeClock:
    """A wall clock the test moves by hand (the sources never sleep when a frame is already due)."""

    def __init__(self, t: float):
        self.t = t

    def __call__(self) -> float:
        return self.t


def _write_video(path, n, fps=15, size=(64, 48)):
    """Frame i (i < 51) is uniformly grey level 5 * i (recovered within MJPG's loss by the mean)."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    for i in range(n):
        w.write(np.full((size[1], size[0], 3), 5 * i, np.uint8))
    w.release()


def _index(frame) -> int:
    return int(round(float(frame.mean()) / 5.0))


def test_sim_source_behind_renders_the_frame_of_now_and_counts_the_skipped_ones():
    clock = FakeClock(1000.0 + 2.0)  # the consumer arrives 2 s after the scenario start
    cfg = SimSourceConfig(scenario="one_intruder", sensor="cam1", t0_unix=1000.0)
    src = SimFrameSource(cfg, realtime=True, now=clock)
    fps = src.fps
    _, t1 = src.read()
    assert t1 == pytest.approx(1000.0 + 30 / fps)  # frame 30 is due at 2.0 s: frames 0..29 skipped
    assert (src.dropped, src.delivered) == (30, 1)
    clock.t += 0.5  # slow consumer: half a second of processing
    f2, t2 = src.read()
    k2 = int(np.floor(2.5 * fps + 1e-9))
    assert t2 == pytest.approx(1000.0 + k2 / fps) and clock.t - 1 / fps < t2 <= clock.t
    assert src.dropped == 30 + (k2 - 31) and src.delivered == 2
    # the frame delivered is the scenario's frame of that instant (same noise seed), not a queued old one
    ref = SimFrameSource(cfg, realtime=False)
    ref.index = k2
    f_ref, t_ref = ref.read()
    assert t_ref == pytest.approx(t2) and np.array_equal(f2, f_ref)


def test_sim_source_with_await_start_waits_for_the_clock_start_or_the_stop():
    import threading

    stop = threading.Event()
    cfg = SimSourceConfig(scenario="one_intruder", sensor="cam1", await_start=True)
    src = SimFrameSource(cfg, realtime=True, stop_event=stop)
    assert not src.clock.started
    out = []
    th = threading.Thread(target=lambda: out.append(src.read()))
    th.start()
    t0 = time.time() - 1.0  # the simulator's ScenarioStart: the scenario began 1 s ago
    src.clock.start(t0)
    th.join(30)
    assert not th.is_alive() and out[0] is not None
    _, t = out[0]
    assert t0 + 1.0 - 1 / src.fps <= t <= time.time() and src.dropped >= 14  # newest first from the start
    src2 = SimFrameSource(cfg, realtime=True, stop_event=stop)
    stop.set()
    assert src2.read() is None  # stopped before the start: no frame, no hang


def test_video_file_realtime_skips_late_frames_without_decoding_and_counts_them(tmp_path):
    path = tmp_path / "clip.avi"
    _write_video(path, 40)
    clock = FakeClock(50.0)
    src = VideoFileSource(VideoSourceConfig(path=str(path), t0_unix=100.0, realtime=True), now=clock)
    got = []
    while (it := src.read()) is not None:
        frame, t = it
        k = int(round((t - 100.0) * 15))
        assert _index(frame) == k  # the decoded frame is the one its time stamp names
        assert k == int(np.floor((clock.t - 50.0) * 15 + 1e-9))  # the newest due frame
        got.append(k)
        clock.t += 0.21  # the consumer needs 0.21 s per frame: ~3 frames at 15 fps
    assert got[0] == 0 and len(got) >= 8 and got == sorted(set(got))
    # every frame of the file was either delivered or skipped (the last read skipped the tail, then hit the end)
    assert src.delivered == len(got) and src.dropped == 40 - len(got) and src.dropped >= 2 * (len(got) - 1)


def test_live_source_grabber_keeps_only_the_latest_frame_and_counts_the_overwritten(tmp_path):
    """A video file opened as the 'device': the grabber thread reads it as fast as it can; the consumer
    takes a frame only after three newer grabs (slower than the source by construction)."""
    from agents.vision.sources import LiveSource, LiveSourceConfig

    path = tmp_path / "cam.avi"
    n = 50
    _write_video(path, n)
    t_open = time.time()
    src = LiveSource(LiveSourceConfig(device=str(path), max_grab_failures=3))
    got, stamps = [], []
    try:
        while True:
            grabbed = src.grabbed
            deadline = time.monotonic() + 20.0
            while src.grabbed < grabbed + 3 and not src.ended and time.monotonic() < deadline:
                time.sleep(0.001)  # wait on the condition: three newer frames (or the end of the stream)
            it = src.read()
            if it is None:
                break
            frame, t = it
            got.append(_index(frame))
            stamps.append(t)
    finally:
        src.close()
    assert src.ended and src.grabbed == n
    assert got == sorted(set(got)) and got[-1] == n - 1  # increasing, and the last one is the newest
    assert src.delivered == len(got) and src.dropped == n - len(got) and src.dropped >= 2 * (len(got) - 1)
    assert stamps == sorted(stamps) and t_open <= stamps[0] and stamps[-1] <= time.time()
