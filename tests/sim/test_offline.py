"""`dps sim render`: video, calibration, masks and truth on disk agree with the in-process renderer."""

import json

import cv2
import numpy as np
import pytest

from agents.sim.camera_render import CameraRenderer
from agents.sim.world import World
from agents.vision.omnicam import OmniCameraModel
from common.cli import main as dps
from common.codec import read_jsonl


def test_render_writes_consistent_files(tmp_path, capsys):
    out = tmp_path / "r"
    assert dps(["sim", "render", "--scenario", "two_crossing", "--out", str(out), "--duration", "1.0",
                "--seed", "2", "--no-audio", "-q"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    cam = meta["cameras"]["cam1"]
    assert cam["frames"] == 16 and cam["fps"] == 15
    world = World("two_crossing", 2)
    r = CameraRenderer(world, "cam1")
    assert OmniCameraModel.load_yaml(out / "cam1_calib.yaml") == r.model
    cap = cv2.VideoCapture(str(out / "cam1.avi"))
    n = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        want, mask = r.render(n / 15, frame_index=n)
        assert frame.shape == want.shape
        assert np.abs(frame.astype(int) - want.astype(int)).mean() < 4.0  # MJPG is lossy
        got_mask = cv2.imread(str(out / "cam1_masks" / f"{n:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(got_mask, mask)  # PNG is lossless
        n += 1
    assert n == 16
    truth = list(read_jsonl(out / "truth.jsonl"))
    assert len(truth) == 16
    assert truth[5].t == pytest.approx(5 / 15)
    assert truth[5] == world.truth_at(5 / 15)


def test_render_robot_camera_png(tmp_path):
    out = tmp_path / "r"
    assert dps(["sim", "render", "--scenario", "robot_pursuit", "--out", str(out), "--duration", "0.2",
                "--camera", "robot_cam", "--format", "png", "--no-audio", "-q"]) == 0
    frames = sorted((out / "robot_cam_frames").glob("*.png"))
    poses = [json.loads(line) for line in (out / "robot_cam_poses.jsonl").read_text().splitlines()]
    assert len(frames) == len(poses) == 4
    assert cv2.imread(str(frames[0])).shape == (480, 480, 3)


def test_render_unknown_scenario_fails_cleanly(tmp_path, capsys):
    assert dps(["sim", "render", "--scenario", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown scenario" in capsys.readouterr().out


def test_floor_points_are_visible_tile_corners_with_exact_pixels():
    from agents.sim.offline import floor_points

    world = World("occluded_boxes", 0)
    pts = floor_points(world, "cam1")["points"]
    r = CameraRenderer(world, "cam1")
    assert len(pts) > 100
    uv = np.array([p["pixel"] for p in pts])
    xy = np.array([p["site"] for p in pts])
    np.testing.assert_allclose(r.model.pixel_to_floor(uv), xy, atol=1e-9)
    # the grid points hidden by the tall pile (x 3.15..4.05 behind it from the camera) are left out
    assert not any(3.1 < x < 4.1 and 1.9 < y < 4.5 for x, y in xy)


def test_snapshot_and_check_commands(tmp_path, capsys):
    out = tmp_path / "snap.png"
    assert dps(["sim", "snapshot", "--scenario", "robot_pursuit", "--t", "12", "--out", str(out)]) == 0
    img = cv2.imread(str(out))
    assert img.shape[0] == 480 and img.shape[1] > 480 * 3
    assert dps(["sim", "snapshot", "--scenario", "robot_pursuit", "--t", "99", "--out", str(out)]) == 2
    assert dps(["sim", "check", "one_intruder"]) == 0
    assert "one_intruder: ok" in capsys.readouterr().out
