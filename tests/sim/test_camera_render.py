"""Rendered omnidirectional images: masks cover exactly the drawn bodies, geometry, determinism."""

import numpy as np
import pytest

from agents.sim import raycast
from agents.sim.camera_render import ROBOT_MASK_ID, CameraRenderer
from agents.sim.scenario import load_scenario
from agents.sim.world import World


def _empty_world(name, seed=0, keep_robot=False):
    """The same site without intruders (and without the robot, unless its camera is the one rendered)."""
    sc = load_scenario(name)
    upd = {"intruders": []} if keep_robot else {"intruders": [], "robot": None}
    return World(sc.model_copy(update=upd), seed)


@pytest.mark.parametrize("name,camera,times", [
    ("two_crossing", "cam1", [3.0, 5.5, 9.0]),
    ("occluded_boxes", "cam1", [4.0, 8.0, 12.0]),
    ("robot_pursuit", "cam1", [8.0, 15.0]),
    ("robot_pursuit", "robot_cam", [12.0, 25.0]),
])
def test_mask_equals_pixels_where_bodies_were_drawn(name, camera, times):
    w = World(name, 0)
    empty = _empty_world(name, keep_robot=camera == "robot_cam")
    r, r0 = CameraRenderer(w, camera), CameraRenderer(empty, camera)
    drawn_any = 0
    for t in times:
        pose = w.robot_pose_at(t)
        img, mask = r.render(t, robot_pose=pose, noise=False)
        bg, mask0 = r0.render(t, robot_pose=pose, noise=False)
        assert not mask0.any()
        drawn = (img != bg).any(axis=2)
        # every masked pixel was drawn over, and nothing else changed
        assert not (drawn & (mask == 0)).any()
        # a body pixel identical to the background in all three channels is possible only by coincidence
        assert ((mask > 0) & ~drawn).sum() <= 2
        drawn_any += int(drawn.sum())
    assert drawn_any > 200


def test_body_axis_projects_into_its_mask():
    w = World("two_crossing", 0)
    r = CameraRenderer(w, "cam1")
    for t in (3.0, 6.0, 10.0):
        _, mask = r.render(t)
        for p in w.people_at(t):
            # the foot centre and the head-top centre lie inside the body: their pixels see the body
            for z in (0.0, p.height_m):
                u, v = r.model.project(np.array([[p.x_m, p.y_m, z]]))[0]
                assert mask[int(round(v)), int(round(u))] == p.mask_id, (p.id, t, z)


def test_occlusion_by_boxes_hides_the_person():
    w = World("occluded_boxes", 0)
    r = CameraRenderer(w, "cam1")
    cam = r.model
    C = np.array([cam.x_m, cam.y_m, cam.height_m])
    hidden, seen = 0, 0
    for t in np.arange(2.0, 16.0, 0.5):
        _, mask = r.render(t, noise=False)
        p = w.people_at(t)[0]
        target = np.array([p.x_m, p.y_m, 0.6 * p.height_m])
        D = (target - C) / np.linalg.norm(target - C)
        # cast the ray to the torso centre past the person's own front surface
        t_body, _, _ = raycast.ray_body(C, D[None], p.x_m, p.y_m, raycast.body_bands(p.height_m, p.radius_m))
        t_box = min(raycast.ray_box(C, D[None], b.cx_m, b.cy_m, b.yaw_rad, b.size_m)[0][0] for b in w.boxes_at(t))
        u, v = cam.project(target[None])[0]
        m = mask[int(round(v)), int(round(u))]
        if t_box < t_body[0]:
            hidden += 1
            assert m == 0
        else:
            seen += 1
            assert m == p.mask_id
    assert hidden >= 3 and seen >= 3  # the scenario really hides him for a while


def test_same_seed_identical_frames_noise_differs_by_frame_and_seed():
    a, b = CameraRenderer(World("one_intruder", 3), "cam1"), CameraRenderer(World("one_intruder", 3), "cam1")
    c = CameraRenderer(World("one_intruder", 4), "cam1")
    ia, ma = a.render(5.0, frame_index=75)
    ib, mb = b.render(5.0, frame_index=75)
    assert np.array_equal(ia, ib) and np.array_equal(ma, mb)
    i2, _ = a.render(5.0, frame_index=76)
    ic, _ = c.render(5.0, frame_index=75)
    assert not np.array_equal(ia, i2) and not np.array_equal(ia, ic)
    # noise statistics: the difference of two noise draws has std sigma * sqrt(2) where nothing clips
    ring = (ia.astype(int).sum(axis=2) > 30) & (ia.max(axis=2) < 240)
    d = (ia.astype(float) - i2.astype(float))[ring]
    assert d.std() == pytest.approx(a.noise_sigma * np.sqrt(2), rel=0.1)


def test_robot_is_drawn_in_static_camera_and_unlit_person_is_dark():
    w = World("robot_pursuit", 0)
    _, mask = CameraRenderer(w, "cam1").render(1.0)
    assert (mask == ROBOT_MASK_ID).sum() > 50
    dark = World("darkness", 0)
    img, mask = CameraRenderer(dark, "cam1").render(6.0)
    assert (mask == 1).sum() > 100
    assert img[mask == 1].mean() < 10 and img[mask == 0].mean() < 15


def test_moved_box_changes_background_and_stays():
    w = _empty_world("boxes_moved")
    r = CameraRenderer(w, "cam1")
    before, _ = r.render(7.0, noise=False)
    after1, _ = r.render(9.0, noise=False)
    after2, _ = r.render(9.0 + 1.0 / 15, noise=False)
    changed = (np.abs(before.astype(int) - after1.astype(int)).max(axis=2) > 30).sum()
    assert changed > 500
    # after the move only lighting drift and clutter change the image (small, slow)
    assert (np.abs(after1.astype(int) - after2.astype(int)).max(axis=2) > 30).sum() < changed / 10


def test_person_person_occlusion_matches_a_full_frame_cast():
    """The ROI + z-buffer mask equals a brute-force cast of every ring pixel against every body."""
    sc = load_scenario("two_crossing").model_copy(update={"robot": None})
    w = World(sc, 0)
    r = CameraRenderer(w, "cam1")
    cam = r.model
    C = np.array([cam.x_m, cam.y_m, cam.height_m])
    from agents.vision.omnicam import camera_rotation

    D = r.rays_cam @ camera_rotation(cam).T
    occluded = False
    for t in (3.75, 4.0, 6.0):
        _, mask = r.render(t, noise=False)
        depth = r._background(cam, w.boxes_at(t)).depth.astype(np.float64)
        best_t, best_id = depth.copy(), np.zeros(len(D), dtype=np.uint8)
        for p in w.people_at(t):
            tb, _, _ = raycast.ray_body(C, D, p.x_m, p.y_m, raycast.body_bands(p.height_m, p.radius_m))
            closer = tb < best_t
            best_t[closer], best_id[closer] = tb[closer], p.mask_id
        want = np.zeros(mask.size, dtype=np.uint8)
        want[r.ring_idx] = best_id
        assert np.array_equal(mask.ravel(), want), t
        # alone, the second intruder covers more pixels than with the first one in front of him
        alone = World(sc.model_copy(update={"intruders": [sc.intruders[1]]}), 0)
        n_alone = (CameraRenderer(alone, "cam1").render(t, noise=False)[1] > 0).sum()
        occluded |= bool((mask == 2).sum() < 0.8 * n_alone)
    assert occluded


def test_convex_room_shortcut_gives_the_same_background():
    w = World("robot_pursuit", 0)
    fast, full = CameraRenderer(w, "robot_cam"), CameraRenderer(w, "robot_cam")
    full._convex = False
    for t in (0.0, 9.0, 12.0):
        pose = w.robot_pose_at(t)
        a = fast._cast_static(fast.model_at(pose), w.boxes_at(t))
        b = full._cast_static(full.model_at(pose), w.boxes_at(t))
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.albedo, b.albedo)


def test_live_robot_pose_moves_the_robot_in_the_static_camera():
    from agents.sim.source import LiveRobotPose
    from common.messages import GroundTruth, TruthObject

    w = World("robot_pursuit", 0)
    r = CameraRenderer(w, "cam1")
    follower = LiveRobotPose("robot")
    assert follower.pose() is None
    follower.on_truth(GroundTruth(t=10.0, objects=[TruthObject("robot", "robot", 3.0, 1.5,
                                                               attrs={"heading_rad": 1.0})]))
    follower.on_truth(GroundTruth(t=9.0, objects=[TruthObject("robot", "robot", 7.0, 1.0)]))  # older: ignored
    pose = follower.pose()
    assert (pose.x_m, pose.y_m, pose.heading_rad) == (3.0, 1.5, 1.0)
    _, mask = r.render(1.0, robot_pose=pose)
    u, v = r.model.project(np.array([[3.0, 1.5, w.robot.height_m / 2]]))[0]
    assert mask[int(round(v)), int(round(u))] == ROBOT_MASK_ID
    home = w.robot.home
    u, v = r.model.project(np.array([[home.x_m, home.y_m, 0.2]]))[0]
    assert mask[int(round(v)), int(round(u))] == 0  # not at home any more


def test_frames_identical_across_processes():
    """Each simulated agent renders in its own process: a frame must not depend on the process."""
    import hashlib
    import subprocess
    import sys

    code = ("import hashlib; from agents.sim.world import World; from agents.sim.camera_render import render_frame;"
            "img, m = render_frame(World('two_crossing', 11), 'cam1', 4.2, frame_index=63);"
            "print(hashlib.sha256(img.tobytes() + m.tobytes()).hexdigest())")
    from tests.conftest import child_env, ROOT

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=child_env(), cwd=ROOT,
                         timeout=60, check=True).stdout.strip()
    img, m = CameraRenderer(World("two_crossing", 11), "cam1").render(4.2, frame_index=63)
    assert out == hashlib.sha256(img.tobytes() + m.tobytes()).hexdigest()


def test_convex_wall_cast_equals_the_general_one():
    rng = np.random.default_rng(5)
    poly = np.array([[0, 0], [8, 0], [9, 3], [8, 6], [0, 6]], dtype=float)
    assert raycast.is_convex(poly) and not raycast.is_convex(np.array([[0, 0], [4, 0], [2, 1], [4, 4], [0, 4]]))
    D = rng.standard_normal((5000, 3))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    for C in (np.array([4.0, 3.0, 1.5]), np.array([0.5, 5.5, 0.6]), np.array([8.5, 3.0, 2.0])):
        for poly_k in (poly, poly[::-1]):
            t1, k1 = raycast.ray_walls(C, D, poly_k, 2.8)
            t2, k2 = raycast.ray_walls_convex(C, D, poly_k, 2.8)
            np.testing.assert_allclose(t2, t1, rtol=1e-12, atol=1e-12)
            assert np.array_equal(k1[np.isfinite(t1)], k2[np.isfinite(t1)])
