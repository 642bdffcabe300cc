"""Unified projection model: round trips, a traced hyperbolic mirror as independent truth, the Jacobian."""

import numpy as np
import pytest
from pydantic import ValidationError

from agents.vision.omnicam import (
    OmniCameraModel, floor_jacobian, pixel_to_floor, project, robot_camera_default, static_camera_default,
)


def test_known_floor_point_projects_to_predicted_pixel_and_back():
    cam = OmniCameraModel(xi=0.9, gamma_x=230, gamma_y=230, cx=319.5, cy=239.5, x_m=5.5, y_m=2.5,
                          height_m=2.4, yaw_rad=0.0)
    # 2 m east of the camera on the floor: theta = atan(2 / 2.4) from the nadir, along +u (image right)
    th = np.arctan2(2.0, 2.4)
    u_pred = 319.5 + 230 * np.sin(th) / (np.cos(th) + 0.9)
    px = project(cam, np.array([[7.5, 2.5, 0.0]]))
    assert px[0] == pytest.approx([u_pred, 239.5], abs=1e-9)
    # 1 m north: -v (image up)
    th = np.arctan2(1.0, 2.4)
    px = project(cam, np.array([[5.5, 3.5, 0.0]]))
    assert px[0] == pytest.approx([319.5, 239.5 - 230 * np.sin(th) / (np.cos(th) + 0.9)], abs=1e-9)
    back = pixel_to_floor(cam, px)
    assert back[0] == pytest.approx([5.5, 3.5], abs=1e-9)


@pytest.mark.parametrize("cam", [static_camera_default(), robot_camera_default().with_pose(2.0, 1.0, 0.7),
                                 OmniCameraModel(xi=0.3, gamma_x=180, gamma_y=200, yaw_rad=-2.0)])
def test_floor_round_trip(cam):
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(0, 8, 200), rng.uniform(0, 6, 200), np.zeros(200)]
    px = project(cam, pts)
    ok = np.isfinite(px).all(axis=1)
    assert ok.mean() > 0.9
    back = pixel_to_floor(cam, px[ok])
    np.testing.assert_allclose(back, pts[ok, :2], atol=1e-8)


def test_yaw_rotates_the_image_about_the_principal_point():
    cam0 = static_camera_default()
    cam1 = cam0.with_pose(cam0.x_m, cam0.y_m, np.pi / 2)
    p = np.array([[6.5, 3.0, 0.0]])  # 1 m east of the camera
    d0 = project(cam0, p)[0] - [cam0.cx, cam0.cy]
    d1 = project(cam1, p)[0] - [cam1.cx, cam1.cy]
    # yaw +90 deg: image +u now points north, so an east point lies along +v (y_c = (sin, -cos) = (1, 0))
    assert d1 == pytest.approx([0.0, np.hypot(*d0)], abs=1e-9)


def _mirror_pixel(X_cam, a, b, f):
    """Trace a hyperboloid mirror: inner focus F1 at the origin, pinhole at F2 = (0, 0, d); returns (u, v)
    relative to the principal point, in the model's camera axes, plus the reflection-law residual."""
    c = np.hypot(a, b)
    d = 2 * c
    F2 = np.array([0.0, 0.0, d])
    u = X_cam / np.linalg.norm(X_cam)
    rho = (d * d - 4 * a * a) / (2 * d * u[2] + 4 * a)  # |M - F2| - |M - F1| = 2a on the ray F1 -> X
    M = rho * u
    n = (M - F2) / np.linalg.norm(M - F2) - M / np.linalg.norm(M)
    n /= np.linalg.norm(n)
    i = -u  # light travels from X toward F1
    r = i - 2 * (i @ n) * n
    to_cam = (F2 - M) / np.linalg.norm(F2 - M)
    resid = np.linalg.norm(np.cross(r, to_cam))
    depth = d - M[2]
    return f * M[:2] / depth, resid


def test_unified_model_matches_a_traced_hyperbolic_mirror():
    a, b, f = 0.03, 0.04, 500.0
    c = np.hypot(a, b)
    d, p = 2 * c, b * b / (2 * a)  # latus rectum 4p = 2 b^2 / a
    xi = d / np.sqrt(d * d + 4 * p * p)
    gamma = f * 2 * p / np.sqrt(d * d + 4 * p * p)
    cam = OmniCameraModel(xi=xi, gamma_x=gamma, gamma_y=gamma, cx=0.0, cy=0.0, x_m=0.0, y_m=0.0,
                          height_m=2.0, rim_radius_px=1e4, inner_radius_px=0.0)
    rng = np.random.default_rng(3)
    for _ in range(50):
        X_site = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(0, 2.5)])
        Xc = np.array([X_site[0], -X_site[1], cam.height_m - X_site[2]])  # camera axes for yaw 0
        uv, resid = _mirror_pixel(Xc, a, b, f)
        assert resid < 1e-9  # the traced ray obeys the reflection law and reaches the pinhole
        assert project(cam, X_site[None])[0] == pytest.approx(uv, abs=1e-7)


@pytest.mark.parametrize("cam", [static_camera_default(), robot_camera_default().with_pose(1, 2, 2.5)])
def test_floor_jacobian_matches_finite_differences(cam):
    rng = np.random.default_rng(2)
    for _ in range(20):
        px = np.array([cam.cx, cam.cy]) + rng.uniform(-150, 150, 2)
        if not np.isfinite(pixel_to_floor(cam, px[None])).all():
            continue
        J = floor_jacobian(cam, px)
        e = 1e-4
        Jn = np.stack([(pixel_to_floor(cam, (px + dv)[None]) - pixel_to_floor(cam, (px - dv)[None]))[0] / (2 * e)
                       for dv in (np.array([e, 0]), np.array([0, e]))], axis=1)
        np.testing.assert_allclose(J, Jn, rtol=1e-5, atol=1e-9)


def test_above_horizon_pixels_have_no_floor_point():
    cam = static_camera_default()
    # a point on a wall above the camera height projects, but its pixel's ray never reaches the floor
    px = project(cam, np.array([[5.5 + 3.0, 2.5, 2.6]]))
    assert np.isfinite(px).all()
    assert np.isnan(pixel_to_floor(cam, px)).all()


def test_yaml_round_trip_and_validation(tmp_path):
    cam = robot_camera_default()
    f = tmp_path / "calib.yaml"
    cam.save_yaml(f)
    assert OmniCameraModel.load_yaml(f) == cam
    with pytest.raises(ValidationError, match="xi"):
        OmniCameraModel(xi=1.5)
    with pytest.raises(ValidationError, match="inner_radius_px"):
        OmniCameraModel(inner_radius_px=300, rim_radius_px=200)
    with pytest.raises(ValidationError, match="extra"):
        OmniCameraModel(focal=3)


def test_floor_jacobian_vectorised_equals_single():
    cam = static_camera_default()
    px = np.array([[330.0, 250.0], [100.0, 300.0], [319.5, 239.5], [320.0, 10.0]])
    J = floor_jacobian(cam, px)
    assert J.shape == (4, 2, 2)
    for k in range(4):
        np.testing.assert_array_equal(J[k], floor_jacobian(cam, px[k]))
    assert np.isnan(floor_jacobian(cam, project(cam, np.array([[8.5, 2.5, 2.6]]))[0])).all()
