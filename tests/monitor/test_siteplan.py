"""Site plan parsing: every accepted shape gives the geometry it describes; junk gives warnings, not errors."""

import math

import numpy as np
import pytest

from fusion_server.monitor.siteplan import SCENARIO_GLOB, load_site_plan, parse_site_plan
from tests.conftest import ROOT


def test_every_sim_scenario_parses_without_warnings():
    files = sorted(ROOT.glob(SCENARIO_GLOB))
    assert files
    for f in files:
        plan = load_site_plan(f)
        assert plan["warnings"] == [], (f.name, plan["warnings"])
        assert len(plan["walls"]) >= 3 and plan["sensors"], f.name
        x0, y0, x1, y1 = plan["bounds"]
        for s in plan["sensors"]:
            assert x0 <= s["x_m"] <= x1 and y0 <= s["y_m"] <= y1, (f.name, s)


def test_rotated_box_corners():
    plan = parse_site_plan({"boxes": [{"center_m": [2.0, 1.0], "size_m": [2.0, 1.0, 1.0], "yaw_rad": math.pi / 2}]})
    poly = np.array(plan["boxes"][0])
    # a 2 x 1 box turned by 90 deg spans 1 m in x and 2 m in y around its centre
    np.testing.assert_allclose(poly.mean(axis=0), [2.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(np.ptp(poly, axis=0), [1.0, 2.0], atol=1e-12)


@pytest.mark.parametrize("walls, n", [
    ([[0, 0, 4, 0]], 1),
    ([[[0, 0], [4, 0], [4, 3]]], 2),
    ([{"from": [0, 0], "to": [1, 1]}, {"points": [[0, 0], [0, 2], [1, 2]]}], 3),
])
def test_wall_shapes(walls, n):
    plan = parse_site_plan({"walls": walls})
    assert len(plan["walls"]) == n and plan["warnings"] == []


def test_site_yaml_shapes_and_degrees():
    plan = parse_site_plan({"site": {
        "room": {"width_m": 10, "height_m": 5},
        "obstacles": [{"min": [1, 1], "max": [2, 3]}],
        "sensors": {"camA": {"pose": [1, 2, 0.0], "fov_deg": 90, "range_m": 6}},
    }})
    assert plan["bounds"] == [0.0, 0.0, 10.0, 5.0]
    assert len(plan["walls"]) == 4  # outer walls from the room size
    assert plan["boxes"] == [[[1.0, 1.0], [2.0, 1.0], [2.0, 3.0], [1.0, 3.0]]]
    s = plan["sensors"][0]
    assert s["id"] == "camA" and s["fov_rad"] == pytest.approx(math.pi / 2) and s["range_m"] == 6


def test_junk_is_reported_not_raised(tmp_path):
    plan = parse_site_plan({"walls": ["x", 3], "boxes": [{"colour": "red"}], "sensors": [{"x_m": "a"}]})
    assert len(plan["warnings"]) == 3 and plan["walls"] == [] and plan["sensors"] == []
    assert "not a mapping" in parse_site_plan([1, 2])["warnings"][0]
    bad = tmp_path / "bad.yaml"
    bad.write_text("walls: [unclosed")
    assert load_site_plan(bad)["warnings"] and load_site_plan(tmp_path / "missing.yaml")["warnings"]


def test_example_config_loads():
    from common.config import load_config
    from fusion_server.monitor.server import MonitorConfig

    cfg = load_config(ROOT / "deploy" / "monitor.yaml", MonitorConfig)
    assert cfg.bind == "127.0.0.1" and cfg.operators == []  # named accounts, no shared token
    assert cfg.users_file == "monitor_users.json" and cfg.tls == "self_signed"
    assert load_site_plan(ROOT / cfg.site_plan)["warnings"] == []
