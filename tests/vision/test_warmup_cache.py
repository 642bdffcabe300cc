"""The learned background survives the cache: a detector restored from it sees exactly what the original sees."""
from __future__ import annotations

import numpy as np

from agents.sim.source import SimSourceConfig
from agents.sim.vision_source import SimFrameSource
from agents.vision import warmup_cache
from agents.vision.detect import VisionDetector


def test_restored_background_gives_the_same_foreground_and_detections(tmp_path, monkeypatch):
    monkeypatch.setenv("DPS_CACHE_DIR", str(tmp_path))
    src = SimFrameSource(SimSourceConfig(scenario="one_intruder", sensor="cam1", t0_unix=0.0), realtime=False)
    a = VisionDetector(src.camera)
    n = a.background.config.warmup_frames
    for k in range(n):
        a.process(src.render(k / src.fps, frame_index=-1 - k))
    assert a.background.warmed_up
    key = warmup_cache.warmup_key(src.world.scenario.model_dump_json(), 0, "cam1", a.cam.model_dump_json(),
                                  a.config.model_dump_json(), n)
    warmup_cache.save(key, *a.background.state())
    assert (tmp_path / "vision" / f"{key}.npz").exists()
    b = VisionDetector(src.camera)
    b.background.load_state(*warmup_cache.load(key))
    assert b.background.warmed_up
    src.index = int(3.0 * src.fps)  # the intruder is in the room
    n_det = 0
    for _ in range(8):
        frame, _ = src.read()
        ra, rb = a.process(frame), b.process(frame)
        assert np.array_equal(ra.foreground, rb.foreground)
        assert [d.z.tolist() for d in ra.detections] == [d.z.tolist() for d in rb.detections]
        n_det += len(ra.detections)
    assert n_det >= 4  # the comparison covered frames with the intruder detected


def test_an_unreadable_cache_file_is_a_miss(tmp_path, monkeypatch):
    monkeypatch.setenv("DPS_CACHE_DIR", str(tmp_path))
    (tmp_path / "vision").mkdir()
    (tmp_path / "vision" / "abc.npz").write_bytes(b"not a zip")
    assert warmup_cache.load("abc") is None and warmup_cache.load("missing") is None
