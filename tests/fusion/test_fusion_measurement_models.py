"""Measurement models against geometry, numeric Jacobians and Monte Carlo."""

import math
from collections import Counter

import numpy as np
import pytest

from common.messages import Detection
from fusion_server.measurement_models import MODELS, prepare_detections, wrap_angle


def test_wrap_angle_range():
    a = np.array([-3 * math.pi, -math.pi, 0.0, math.pi, 3 * math.pi + 0.1, 7.0])
    w = wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_bearing_prediction_and_jacobian():
    m = MODELS["bearing"]
    sensor = (1.0, 2.0, 0.7)
    X = np.array([[4.0, 6.0, 0.3, -0.2], [-2.0, 1.0, 0.0, 0.0]])
    zhat, H = m.predict(X, sensor)
    for k in range(2):
        expected = math.atan2(X[k, 1] - 2.0, X[k, 0] - 1.0) - 0.7
        assert zhat[k, 0] == pytest.approx(math.atan2(math.sin(expected), math.cos(expected)), abs=1e-12)
        J = np.zeros(4)
        for i in range(4):
            e = np.zeros(4)
            e[i] = 1e-6
            J[i] = wrap_angle(m.predict((X[k] + e)[None], sensor)[0][0, 0] - m.predict((X[k] - e)[None], sensor)[0][0, 0]) / 2e-6
        np.testing.assert_allclose(H[k, 0], J, atol=1e-8)
    # residual across the +-pi seam
    assert m.residual(np.array([math.pi - 0.01]), np.array([-math.pi + 0.01]))[0] == pytest.approx(-0.02)


def test_relpos_conversion_matches_monte_carlo():
    pose = (3.0, -1.0, 0.9)
    cov = np.diag([0.04, 0.09, 0.01])
    z = np.array([2.0, 1.5])
    R = np.array([[0.02, 0.005], [0.005, 0.03]])
    (g,) = prepare_detections([Detection("relpos", z, R)], pose, cov, Counter())
    assert g.kind == "position"
    c, s = math.cos(pose[2]), math.sin(pose[2])
    np.testing.assert_allclose(g.Z[0], [pose[0] + c * z[0] - s * z[1], pose[1] + s * z[0] + c * z[1]], atol=1e-12)
    rng = np.random.default_rng(0)
    n = 200_000
    poses = rng.multivariate_normal(pose, cov, n)
    zs = rng.multivariate_normal(z, R, n)
    cc, ss = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    pts = np.stack([poses[:, 0] + cc * zs[:, 0] - ss * zs[:, 1], poses[:, 1] + ss * zs[:, 0] + cc * zs[:, 1]], 1)
    np.testing.assert_allclose(g.R[0], np.cov(pts.T), rtol=0.05, atol=2e-3)  # first-order vs sampled


def test_validation_counts_each_bad_detection_once():
    eye = np.eye(2)
    dets = [
        Detection("position", np.array([1.0, 2.0]), eye),
        Detection("position", np.array([np.nan, 2.0]), eye),
        Detection("position", np.array([1.0, 2.0]), -eye),
        Detection("sonar", np.array([1.0]), np.eye(1)),
        Detection("bearing", np.array([0.1, 0.2]), eye),
        Detection("bearing", np.array([4.0]), np.array([[0.01]])),
    ]
    counts = Counter()
    groups = prepare_detections(dets, (0.0, 0.0, 0.0), None, counts)
    assert counts == Counter(non_finite=1, not_spd=1, unknown_kind=1, bad_shape=1)
    kinds = {g.kind: g for g in groups}
    assert len(kinds["position"]) == 1 and len(kinds["bearing"]) == 1
    assert kinds["bearing"].Z[0, 0] == pytest.approx(4.0 - 2 * math.pi)  # wrapped on the way in


@pytest.mark.parametrize("d", [1, 2])
def test_small_batch_validation_equals_array_validation(d):
    """The plain-float path for a few rows gives the reasons of the numpy path (used for many rows)."""
    from fusion_server.measurement_models import _bad_rows

    rng = np.random.default_rng(d)
    M = 80  # > 64: numpy path
    Z = rng.normal(size=(M, d)) * 10
    B = rng.normal(size=(M, d, d))
    R = B @ np.swapaxes(B, 1, 2) + 0.01 * np.eye(d)
    Z[3, 0], R[5, 0, 0], Z[7, -1] = np.nan, np.inf, 1e7  # non_finite, non_finite, bad_value
    R[9] = -R[9]  # not_spd
    R[11] *= 1e13  # bad_value (eigenvalue too large)
    if d == 2:
        R[13, 0, 1] += 1.0  # not symmetric
    full = _bad_rows(Z, R)
    assert set(full) == {"", "non_finite", "not_spd", "bad_value"}
    for lo in range(0, M, 16):  # <= 64 rows: plain-float path
        small = _bad_rows(Z[lo : lo + 16], R[lo : lo + 16])
        want = full[lo : lo + 16]
        assert (small is None and (want == "").all()) or list(small) == list(want)
