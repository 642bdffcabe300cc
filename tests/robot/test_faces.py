"""Faces and mouths in the head camera's image (agents/robot/head/faces.py) on the simulated face camera
(agents/sim/face_camera.py) and on a real photograph, against the renderer's ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.robot.head.camera import HeadCameraModel
from agents.robot.head.faces import FaceDetector, mouth_region, track_faces
from agents.sim.binaural import BinauralScene, HeadPose, RoomSpec, Talker, speech_like_signal
from agents.sim.face_camera import FaceCameraRenderer, render_frames

FS = 16000
HEAD = HeadPose(3.0, 1.0, 1.2, heading_deg=90.0, pan_deg=0.0)


def _at(az_deg: float, dist_m: float, head: HeadPose = HEAD) -> tuple[float, float, float]:
    a = math.radians(head.azimuth_deg + az_deg)
    return (head.x_m + dist_m * math.cos(a), head.y_m + dist_m * math.sin(a), 1.6)


def _scene(seed: int = 3) -> BinauralScene:
    rng = np.random.default_rng(seed)
    return BinauralScene(RoomSpec(dims_m=(6.0, 6.0, 3.0)), HEAD, (
        Talker("talker", _at(12.0, 2.0), speech_like_signal(2.0, FS, rng)),
        Talker("mute", _at(-15.0, 2.6), speech_like_signal(2.0, FS, rng), speaking=False),
        Talker("still", _at(3.0, 3.2)),
        Talker("hidden", _at(-5.0, 1.8), speech_like_signal(2.0, FS, rng), visible=False),
        Talker("behind", _at(60.0, 2.0), speech_like_signal(2.0, FS, rng)),  # outside the 50 deg view
    ), FS)


@pytest.mark.parametrize("hfov_deg", [43.0, 60.0])
def test_faces_in_view_found_at_their_azimuth(hfov_deg):
    cam = HeadCameraModel(800, 600, hfov_deg)
    renderer = FaceCameraRenderer(_scene(), cam, seed=1)
    det = FaceDetector(cam)
    for i, t in enumerate((0.0, 0.45, 1.3)):
        img, truth = renderer.render(t, i)
        visible = {f.id: f for f in truth if not f.occluded and cam.in_view(f.azimuth_deg)}
        assert set(visible) == {"talker", "mute", "still"}
        faces = det.detect(img)
        assert len(faces) == 3, [f.azimuth_deg for f in faces]  # not the hidden one, no false faces
        for f in faces:
            nearest = min(visible.values(), key=lambda v: abs(v.azimuth_deg - f.azimuth_deg))
            assert abs(f.azimuth_deg - nearest.azimuth_deg) < 0.5, (f.azimuth_deg, nearest)
            assert abs(f.distance_m / nearest.distance_m - 1.0) < 0.25  # size gives a rough distance


def test_mouth_dark_pixels_follow_the_opening():
    cam = HeadCameraModel(800, 600, 50.0)
    times, frames, truths = render_frames(_scene(), 2.0, fps=25.0, camera=cam, seed=2)
    det = FaceDetector(cam)
    series = track_faces(times, det.detect_series(frames, detect_every=5))
    assert len(series) == 3
    truth_of = {}
    for s in series:
        az = s.mean_azimuth_deg()
        tid = min((f for f in truths[0] if not f.occluded), key=lambda f: abs(f.azimuth_deg - az)).id
        truth_of[tid] = s
        assert s.detected.all()  # seen in every frame
    for tid in ("talker", "mute"):  # the false lip movement moves the lips just like speech
        opening = np.array([next(f.opening for f in tr if f.id == tid) for tr in truths])
        r = np.corrcoef(opening, truth_of[tid].mouth_dark_px)[0, 1]
        assert r > 0.9, (tid, r)
        assert truth_of[tid].mouth_dark_px.max() > 5 * max(1.0, np.median(truth_of["still"].mouth_dark_px))
    assert truth_of["still"].mouth_dark_px.max() <= 0.05 * truth_of["talker"].mouth_dark_px.max()


def test_real_photograph():
    """A real photo without people (scikit-learn's china.jpg) has no face; the drawn face pasted into it is found."""
    from sklearn.datasets import load_sample_image

    photo = np.ascontiguousarray(load_sample_image("china.jpg")[:, :, ::-1])  # RGB -> BGR, 427 x 640
    det = FaceDetector(HeadCameraModel(photo.shape[1], photo.shape[0], 50.0))
    assert det.detect(photo) == []
    cam = HeadCameraModel(photo.shape[1], photo.shape[0], 50.0)
    sc = BinauralScene(RoomSpec(), HEAD, (Talker("a", _at(-8.0, 1.8)),), FS)
    img, truth = FaceCameraRenderer(sc, cam, seed=0, noise_sigma=0.0).render(0.0)
    x, y, w, h = truth[0].box  # the face with a margin of half its size (hair, neck, the wall behind)
    x0, y0, x1, y1 = max(0, x - w // 2), max(0, y - h // 2), x + w + w // 2, y + h + h // 2
    pasted = photo.copy()
    pasted[y0:y1, x0:x1] = img[y0:y1, x0:x1]
    faces = det.detect(pasted)
    assert len(faces) == 1 and abs(faces[0].azimuth_deg + 8.0) < 0.5


def test_geometry_and_bad_input():
    cam = HeadCameraModel(640, 480, 50.0)
    assert cam.azimuth_deg(cam.cx) == 0.0
    assert cam.azimuth_deg(0.0 - 0.5) == pytest.approx(25.0, abs=1e-9)  # the left edge of the image: +hfov/2
    u, v = cam.project(2.0, 2.0 * math.tan(math.radians(10.0)), 0.0)
    assert cam.azimuth_deg(u) == pytest.approx(10.0, abs=1e-9) and v == cam.cy
    assert mouth_region((100, 100, 100, 100)) == (125, 165, 50, 28)
    det = FaceDetector(cam)
    with pytest.raises(ValueError, match="image"):
        det.detect(np.zeros((10, 10), np.float32))
    with pytest.raises(ValueError, match="hfov_deg"):
        HeadCameraModel(640, 480, 200.0)
    with pytest.raises(ValueError, match="detect_every"):
        det.detect_series([], detect_every=0)


def test_a_face_at_the_lens_is_not_drawn_and_costs_nothing():
    """A walker passing through the head (2 cm in front of the lens) once took a 30 s frame: its face patch grows
    as 1/distance^2. Nearer than NEAR_CLIP_M (0.3 m) the renderer draws no face; at 0.5 m it still does."""
    import time

    from agents.sim.face_camera import NEAR_CLIP_M

    assert NEAR_CLIP_M == pytest.approx(0.3)
    for dist_m, drawn in ((0.02, False), (0.2, False), (0.5, True)):
        x, y, _ = _at(0.0, dist_m)
        mouth = (x, y, HEAD.z_m - 0.07)  # the face's centre at the camera's height
        sc = BinauralScene(RoomSpec(dims_m=(6.0, 6.0, 3.0)), HEAD, (Talker("near", mouth),), FS)
        r = FaceCameraRenderer(sc, HeadCameraModel(), seed=1)
        t0 = time.process_time()
        _, truths = r.render(0.5)
        cpu_s = time.process_time() - t0
        assert ("near" in {t.id for t in truths}) is drawn, dist_m
        assert cpu_s < 2.0, (dist_m, cpu_s)  # generous: a frame with one face takes ~10 ms; the 2 cm face took 30 s
