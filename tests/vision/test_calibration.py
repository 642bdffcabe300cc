"""Calibration from floor correspondences recovers the unified-model parameters and pose."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from agents.vision.calibration import PARAMS, CalibrationError, calibrate, load_points, save_points
from agents.vision.omnicam import OmniCameraModel, project

TRUE = OmniCameraModel(xi=0.85, gamma_x=200.0, gamma_y=196.0, cx=322.3, cy=236.1,
                       x_m=3.2, y_m=4.1, height_m=2.6, yaw_rad=0.7)


def correspondences(cam: OmniCameraModel, n: int = 60, seed: int = 0):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.3, 8.0, n)
    ang = rng.uniform(-np.pi, np.pi, n)
    site = np.column_stack([cam.x_m + rho * np.cos(ang), cam.y_m + rho * np.sin(ang)])
    px = project(cam, np.column_stack([site, np.zeros(n)]))
    return px, site


def test_exact_correspondences_recover_the_parameters():
    px, site = correspondences(TRUE)
    res = calibrate(px, site)  # from the default initial guess
    assert res.success and res.rms_px < 1e-6 and res.rms_m < 1e-6
    for p in PARAMS:
        assert getattr(res.camera, p) == pytest.approx(getattr(TRUE, p), abs=1e-6), p


def test_noisy_correspondences_within_reported_std():
    px, site = correspondences(TRUE, n=120, seed=1)
    rng = np.random.default_rng(2)
    res = calibrate(px + rng.normal(0, 0.5, px.shape), site)
    assert res.rms_px == pytest.approx(0.5 * np.sqrt(2) * np.sqrt((240 - 9) / 240), rel=0.2)
    for p in PARAMS:
        err = abs(getattr(res.camera, p) - getattr(TRUE, p))
        assert err < 4 * res.std[p] + 1e-9, (p, err, res.std[p])


def test_fixed_parameters_stay_put():
    px, site = correspondences(TRUE)
    init = TRUE.model_copy(update={"height_m": 2.6, "xi": 0.85})
    res = calibrate(px, site, init, fixed=("height_m", "xi"))
    assert res.camera.height_m == 2.6 and res.camera.xi == 0.85
    assert "xi" not in res.fitted and res.rms_px < 1e-6


def test_bad_points_file_names_the_entry(tmp_path):
    p = tmp_path / "pts.json"
    p.write_text(json.dumps([{"pixel": [1, 2], "site": [0, 0]}, {"pixel": [1], "site": [0, 0]}]))
    with pytest.raises(CalibrationError, match=r"points\[1\]"):
        load_points(p)
    with pytest.raises(CalibrationError, match="too few"):
        calibrate(np.zeros((3, 2)), np.zeros((3, 2)))


def test_cli_calibrate_writes_a_loadable_yaml(tmp_path):
    px, site = correspondences(TRUE)
    pts = tmp_path / "pts.json"
    save_points(pts, px, site)
    out = tmp_path / "calib.yaml"
    r = subprocess.run([sys.executable, "-c", "import sys; from common.cli import main; sys.exit(main())",
                        "vision", "calibrate", str(pts), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "RMS reprojection" in r.stdout
    cam = OmniCameraModel.load_yaml(out)
    assert cam.xi == pytest.approx(TRUE.xi, abs=1e-6)
    assert yaml.safe_load(out.read_text())["calibration"]["rms_px"] < 1e-6
