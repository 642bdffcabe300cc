"""Colour recognition in the robot camera: CIELAB against OpenCV, and picking the right one of two people."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from agents.robot.recognition import (ColourBackground, closeup_jpeg, colour_set_distance, recognise, rgb_to_lab,
                                      robust_colour_distance)

SCENARIO = str(Path(__file__).parent / "data" / "two_people.yaml")


def test_rgb_to_lab_matches_opencv():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(500, 3))
    ours = rgb_to_lab(rgb)
    ref = cv2.cvtColor((rgb / 255.0).astype(np.float32).reshape(-1, 1, 3), cv2.COLOR_RGB2Lab).reshape(-1, 3)
    assert np.abs(ours - ref).max() < 0.3  # OpenCV interpolates its gamma tables; 0.3 is far below a JND (2.3)
    assert np.allclose(rgb_to_lab([255, 255, 255]), [100, 0, 0], atol=0.01)


def test_set_distance_is_order_free_and_metric_like():
    a = np.array([[40, 60, 140], [200, 40, 40], [225, 190, 160]])
    assert colour_set_distance(a, a[[2, 0, 1]]) == pytest.approx(0.0, abs=1e-9)
    b = a + np.array([0, 0, 10])
    # brute force over pairings as second implementation
    la, lb = rgb_to_lab(a), rgb_to_lab(b)
    import itertools
    ref = min(np.mean([np.linalg.norm(la[i] - lb[p[i]]) for i in range(3)]) for p in itertools.permutations(range(3)))
    assert colour_set_distance(a, b) == pytest.approx(ref, rel=1e-12)
    # robust distance tolerates a missing head colour
    seen = np.array([[200, 40, 40], [40, 60, 140], [150, 30, 30]])
    assert robust_colour_distance(seen, a, np.array([0.6, 0.3, 0.1])) < 15
    other = np.array([[70, 70, 70], [40, 150, 60], [215, 180, 150]])
    assert robust_colour_distance(seen, other, np.array([0.6, 0.3, 0.1])) > 40


@pytest.fixture(scope="module")
def world_frames():
    from agents.sim.camera_render import render_frame
    from agents.sim.world import RobotPose, World
    from agents.vision.omnicam import valid_pixel_mask
    world = World(SCENARIO, seed=0)
    cam = world.scenario.camera("robot_cam").model
    valid = valid_pixel_mask(cam)
    bg = ColourBackground()
    # learnt while the site is empty (people appear at t = 2 s), from three poses of a patrol
    for t, pose in [(0.0, RobotPose(6.0, 1.2, 1.57)), (0.5, RobotPose(5.0, 2.0, 1.0)), (1.0, RobotPose(6.5, 2.5, 2.0))]:
        bg.learn(render_frame(world, "robot_cam", t, pose)[0], valid)
    pose = RobotPose(6.0, 2.1, 1.57)  # 1.5 m in front of the pair
    frame, mask = render_frame(world, "robot_cam", 10.0, pose)
    return world, cam, valid, bg, frame, mask


def test_picks_the_right_one_of_two_people(world_frames):
    world, cam, valid, bg, frame, mask = world_frames
    people = {p.id: p for p in world.people_at(10.0)}
    assert np.hypot(people["p1"].x_m - people["p2"].x_m, people["p1"].y_m - people["p2"].y_m) < 1.0
    for p in people.values():
        rec = recognise(frame, bg, (cam.cx, cam.cy), np.array(p.colours_rgb), valid)
        assert len(rec.candidates) == 2
        assert rec.best is not None and rec.score > 0.2
        # truth: the winner's pixels are (mostly) this person's in the renderer's ground-truth mask
        x, y, w, h = rec.candidates[rec.best].bbox_px
        ids, counts = np.unique(mask[y:y + h, x:x + w][mask[y:y + h, x:x + w] > 0], return_counts=True)
        assert ids[np.argmax(counts)] == p.mask_id
        other = 1 - rec.best
        assert rec.distances_de[other] > rec.distances_de[rec.best] + 20


def test_unknown_colours_match_nobody(world_frames):
    world, cam, valid, bg, frame, mask = world_frames
    rec = recognise(frame, bg, (cam.cx, cam.cy), np.array([[250, 250, 0], [255, 0, 255], [0, 255, 255]]), valid)
    assert rec.best is None and rec.score == 0.0


def test_closeup_jpeg_contains_the_person(world_frames):
    world, cam, valid, bg, frame, mask = world_frames
    p1 = [p for p in world.people_at(10.0) if p.id == "p1"][0]
    rec = recognise(frame, bg, (cam.cx, cam.cy), np.array(p1.colours_rgb), valid)
    jpeg, w, h = closeup_jpeg(frame, rec.candidates[rec.best].bbox_px)
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[:2] == (h, w) and min(w, h) >= 96
    # the torso red is the most common saturated colour of the close-up
    lab = rgb_to_lab(img[..., ::-1].reshape(-1, 3))
    red = np.linalg.norm(lab - rgb_to_lab([200, 40, 40]), axis=1) < 20
    assert red.mean() > 0.1
    with pytest.raises(ValueError, match="bbox_px"):
        closeup_jpeg(frame, (1000, 1000, 5, 5))


def test_background_learnt_with_people_present_using_exclusion(world_frames):
    """The colour model can be learnt while people stand in view: their projected regions are excluded."""
    from agents.robot.recognition import people_exclusion_mask
    from agents.sim.camera_render import render_frame
    from agents.sim.world import RobotPose
    world, cam, valid, _, frame, mask = world_frames
    people = world.people_at(10.0)
    bg = ColourBackground()
    rng = np.random.default_rng(3)
    for t, pose in [(8.0, RobotPose(6.0, 1.2, 1.57)), (8.5, RobotPose(5.0, 2.0, 1.0)), (9.0, RobotPose(6.5, 2.5, 2.0))]:
        img, m = render_frame(world, "robot_cam", t, pose)
        # tracks 10 cm off the truth, as fused tracks are
        xy = [(p.x_m + rng.normal(0, 0.1), p.y_m + rng.normal(0, 0.1)) for p in people]
        excl = people_exclusion_mask(cam.with_pose(pose.x_m, pose.y_m, pose.heading_rad), xy)
        assert excl[m > 0].mean() > 0.99  # truth: the renderer's person pixels are inside the exclusion
        bg.learn(img, valid & ~excl)
    for p in people:
        rec = recognise(frame, bg, (cam.cx, cam.cy), np.array(p.colours_rgb), valid)
        x, y, w, h = rec.candidates[rec.best].bbox_px
        sub = mask[y:y + h, x:x + w]
        ids, counts = np.unique(sub[sub > 0], return_counts=True)
        assert ids[np.argmax(counts)] == p.mask_id


def test_upright_closeup_has_the_torso_above_the_legs(world_frames):
    """Truth: p1 wears a red torso over blue legs; the upright crop puts red rows above blue rows."""
    from agents.robot.recognition import upright_crop
    world, cam, valid, bg, frame, mask = world_frames
    p1 = [p for p in world.people_at(10.0) if p.id == "p1"][0]
    rec = recognise(frame, bg, (cam.cx, cam.cy), np.array(p1.colours_rgb), valid)
    crop = upright_crop(frame, rec.candidates[rec.best], (cam.cx, cam.cy))
    lab = rgb_to_lab(crop[..., ::-1].astype(float))
    red = np.linalg.norm(lab - rgb_to_lab([200, 40, 40]), axis=-1) < 25
    blue = np.linalg.norm(lab - rgb_to_lab([40, 60, 140]), axis=-1) < 25
    rows = np.arange(crop.shape[0])
    assert red.sum() > 100 and blue.sum() > 100
    assert (rows[:, None] * red).sum() / red.sum() < (rows[:, None] * blue).sum() / blue.sum()
    assert crop.shape[0] > crop.shape[1]  # a standing person is taller than wide
