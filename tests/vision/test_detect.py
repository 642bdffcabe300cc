"""Detections of simulated people (agents.sim renderer) against the simulator's ground truth."""
from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from agents.sim.camera_render import render_frame
from agents.sim.scenario import Scenario
from agents.sim.world import World
from agents.vision.detect import DetectConfig, VisionDetector, floor_position
from agents.vision.omnicam import OmniCameraModel
from common.codec import from_json_line
from common.messages import Measurement

CAM = {"xi": 0.9, "gamma_x": 190, "gamma_y": 190, "cx": 319.5, "cy": 239.5, "width_px": 640,
       "height_px": 480, "rim_radius_px": 235, "inner_radius_px": 12, "x_m": 5.0, "y_m": 4.0,
       "height_m": 2.4, "yaw_rad": 0.3}
# people standing at known floor points at 1.5, 2.7 and 3.9 m from the camera
SPOTS = [(6.5, 4.0), (5.0, 6.7), (1.1, 4.0)]


def standing_world() -> World:
    colours = [[[40, 60, 140], [200, 40, 40], [230, 200, 40]],
               [[30, 30, 30], [40, 160, 60], [220, 180, 150]],
               [[120, 80, 40], [240, 240, 240], [60, 40, 30]]]
    sc = Scenario.model_validate({
        "name": "standing", "duration_s": 5.0,
        "room": {"polygon_m": [[0, 0], [10, 0], [10, 8], [0, 8]]},
        "intruders": [{"id": f"p{i}", "path_m": [list(s)], "start_s": 2.5, "colours_rgb": c, "footsteps": False}
                      for i, (s, c) in enumerate(zip(SPOTS, colours))],
        "sensors": {"cameras": [{"id": "cam", "fps": 15, "noise_sigma": 2.5, "model": CAM}]},
        "lighting": {"drift_amplitude": 0.0, "gradient_amplitude": 0.0},
    })
    return World(sc, seed=0)


@pytest.fixture(scope="module")
def frames():
    w = standing_world()
    return w, [render_frame(w, "cam", i / 15, frame_index=i)[0] for i in range(45)]


def test_people_at_known_points_are_reported_there_within_their_covariance(frames):
    w, imgs = frames
    det = VisionDetector(OmniCameraModel(**CAM))
    results = [det.process(f) for f in imgs]
    assert all(not r.detections for r in results[:37])  # nobody before they appear at 2.5 s
    for r in results[40:45]:
        assert len(r.detections) == len(SPOTS)
        for spot in SPOTS:
            d = min(r.detections, key=lambda d: np.hypot(*(d.z - spot)))
            e = d.z - np.array(spot)
            assert np.hypot(*e) < 0.15
            assert e @ np.linalg.solve(d.R, e) < 13.8  # chi2(2) 0.999
    # covariance grows with the distance from the camera (floor_jacobian)
    r = results[44]
    by_range = sorted(r.detections, key=lambda d: d.attrs["range_m"])
    traces = [np.trace(d.R) for d in by_range]
    assert traces == sorted(traces) and traces[-1] > 1.5 * traces[0]


def test_principal_colours_match_the_clothes(frames):
    w, imgs = frames
    det = VisionDetector(OmniCameraModel(**CAM))
    r = [det.process(f) for f in imgs][-1]
    d = min(r.detections, key=lambda d: np.hypot(*(d.z - SPOTS[0])))
    truth = np.array(w.scenario.intruders[0].colours_rgb, float)
    # each clothing colour (shaded by the renderer's lighting) is near one principal colour in hue
    got = np.array(d.attrs["colours"], float)
    for c in truth:
        cos = (got @ c) / (np.linalg.norm(got, axis=1) * np.linalg.norm(c))
        assert cos.max() > 0.97


def test_jacobian_covariance_matches_monte_carlo():
    cam = OmniCameraModel(**CAM)
    cfg = DetectConfig(sigma_floor_m=0.0, foot_offset_m=0.0, sigma_radial_px=1.5, sigma_tangential_px=0.7)
    foot = np.array([cam.cx + 120.0, cam.cy - 50.0])
    z, R = floor_position(cam, foot, cfg)
    rng = np.random.default_rng(0)
    e_r = (foot - [cam.cx, cam.cy]) / np.hypot(120, 50)
    Q = np.column_stack([e_r, [-e_r[1], e_r[0]]])
    px = foot + (rng.normal(0, 1, (20000, 2)) * [1.5, 0.7]) @ Q.T
    xy = cam.pixel_to_floor(px)
    np.testing.assert_allclose(np.cov(xy.T), R, rtol=0.08, atol=1e-6)
    np.testing.assert_allclose(xy.mean(axis=0), z, atol=0.01)


def test_cli_detect_prints_measurements_and_masks(frames, tmp_path):
    w, imgs = frames
    vid = tmp_path / "frames"
    vid.mkdir()
    for i, f in enumerate(imgs):
        cv2.imwrite(str(vid / f"{i:04d}.png"), f)
    calib = tmp_path / "calib.yaml"
    OmniCameraModel(**CAM).save_yaml(calib)
    masks = tmp_path / "masks"
    r = subprocess.run([sys.executable, "-c", "import sys; from common.cli import main; sys.exit(main())",
                        "vision", "detect", str(vid), "--calib", str(calib), "--masks", str(masks),
                        "--fps", "15", "--t0", "1000"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    msgs = [from_json_line(line, Measurement) for line in r.stdout.splitlines()]
    assert msgs and all(len(m.detections) == 3 for m in msgs[3:])
    assert msgs[-1].t == pytest.approx(1000 + 44 / 15)
    assert len(list(masks.glob("*.png"))) == len(imgs)


def test_cli_detect_bad_calibration_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("xi: 3.0\n")
    r = subprocess.run([sys.executable, "-c", "import sys; from common.cli import main; sys.exit(main())",
                        "vision", "detect", str(tmp_path), "--calib", str(bad)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "xi" in r.stderr


def test_walking_person_nees_is_honest():
    """One walker (simulator truth): errors are small and the published R is neither over- nor far
    under-confident: mean NEES of the 2-D position near 2 (chi2(2) mean), most inside the 95% gate."""
    w = World("one_intruder", seed=1)
    place = w.scenario.camera("cam1")
    det = VisionDetector(place.model)
    errs, nees = [], []
    for i in range(110):
        t = i / place.fps
        r = det.process(render_frame(w, "cam1", t, frame_index=i)[0])
        people = [p for p in w.people_at(t) if p.visible]
        for d in r.detections:
            for p in people:
                e = d.z - np.array([p.x_m, p.y_m])
                if np.hypot(*e) < 0.5:
                    errs.append(np.hypot(*e))
                    nees.append(e @ np.linalg.solve(d.R, e))
    assert len(errs) > 50
    assert np.mean(errs) < 0.10
    assert 0.3 < np.mean(nees) < 5.0
    assert np.mean(np.array(nees) < 5.991) > 0.85


def test_detections_on_the_robot_track_are_labelled():
    from agents.vision.detect import label_known_entities
    from common.messages import Detection

    R = np.eye(2) * 0.01
    dets = [Detection("position", np.array([2.0, 1.0]), R), Detection("position", np.array([2.25, 1.1]), R),
            Detection("position", np.array([4.0, 1.0]), R)]
    n = label_known_entities(dets, {"robot": (np.array([2.2, 1.0]), np.eye(2) * 0.01)}, radius_m=0.3)
    assert n == 2 and [d.entity for d in dets] == ["robot", "robot", None]
    # a person 0.7 m from the robot, on her own track: hers, not the robot's (the robot alone would take her)
    near = [Detection("position", np.array([1.6, 0.6]), np.eye(2) * 0.004) for _ in range(2)]
    robot = {"robot": (np.array([2.0, 1.13]), np.eye(2) * 0.001)}
    assert label_known_entities(near[:1], robot, radius_m=0.3) == 1 and near[0].entity == "robot"
    person = [(np.array([1.62, 0.61]), np.eye(2) * 0.003)]
    assert label_known_entities(near[1:], robot, radius_m=0.3, others=person) == 0 and near[1].entity is None


def test_person_under_the_camera_is_reported_inside_the_hidden_disc_with_an_honest_covariance():
    """A walker crossing the camera's nadir: while the camera's own reflection hides the feet, the foot pixel is
    only an edge pixel (range and bearing meaningless); the detection must then say so (``foot_hidden``) and
    cover the truth, and on either side keep the ordinary accuracy."""
    sc = Scenario.model_validate({
        "name": "under", "duration_s": 8.0,
        "room": {"polygon_m": [[0, 0], [10, 0], [10, 8], [0, 8]]},
        "intruders": [{"id": "p1", "path_m": [[3.0, 4.1], [7.0, 3.9]], "start_s": 2.5, "speed_mps": 0.8,
                       "colours_rgb": [[40, 60, 140], [200, 40, 40], [230, 200, 40]], "footsteps": False}],
        "sensors": {"cameras": [{"id": "cam", "fps": 15, "noise_sigma": 2.5, "model": CAM}]},
        "lighting": {"drift_amplitude": 0.0, "gradient_amplitude": 0.0},
    })
    w = World(sc, seed=0)
    det = VisionDetector(OmniCameraModel(**CAM))
    hidden_nees, seen_err, n_hidden_truth = [], [], 0
    for i in range(int(7.5 * 15)):
        t = i / 15
        r = det.process(render_frame(w, "cam", t, frame_index=i)[0])
        people = [p for p in w.people_at(t) if p.visible]
        if not people or not r.detections:
            continue
        p = np.array([people[0].x_m, people[0].y_m])
        d = min(r.detections, key=lambda d: np.hypot(*(d.z - p)))
        e = d.z - p
        rng = float(np.hypot(*(p - [CAM["x_m"], CAM["y_m"]])))
        if d.attrs.get("foot_hidden"):
            hidden_nees.append(float(e @ np.linalg.solve(d.R, e)))
        elif rng > 0.8:
            seen_err.append(float(np.hypot(*e)))
        n_hidden_truth += rng < 0.25
    assert n_hidden_truth >= 3  # the walk did pass under the camera
    assert len(hidden_nees) >= 3
    assert max(hidden_nees) < 13.8  # chi2(2) 0.999: the disc covers the truth
    assert len(seen_err) > 30 and np.median(seen_err) < 0.10
