"""Coverage range of the omnidirectional camera against the simulator's rendered person (independent truth)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from agents.sim.camera_render import render_frame
from agents.sim.world import World
from agents.vision.coverage import floor_range_m, person_blob_area_px
from agents.vision.detect import DetectConfig

ROOT = Path(__file__).resolve().parents[2]


def _person_at(tmp_path, d_m: float) -> World:
    """one_intruder's camera and person in an empty room just large enough (the floor texture's cost grows with
    the room's area), the person standing d_m east of the camera."""
    sc = yaml.safe_load((ROOT / "agents/sim/scenarios/one_intruder.yaml").read_text())
    x1 = 1.5 + d_m + 1.5
    sc["room"] = {"polygon_m": [[0, 0], [x1, 0], [x1, 6], [0, 6]], "wall_height_m": 2.8, "rt60_s": 0.45}
    sc["boxes"], sc["clutter"], sc["robot"] = [], [], None
    cam = dict(sc["sensors"]["cameras"][0])
    cam["model"] = dict(cam["model"], x_m=1.5, y_m=3.0)
    sc["sensors"] = {"arrays": [], "cameras": [cam]}
    p = dict(sc["intruders"][0], path_m=[[1.5 + d_m, 3.0]], start_s=0.0, stops=[])
    p.pop("voice", None)
    sc["intruders"] = [p]
    path = tmp_path / f"person_{d_m:.2f}.yaml"
    path.write_text(yaml.safe_dump(sc))
    return World(str(path))


def _rendered_area_px(world: World) -> int:
    _, mask = render_frame(world, "cam1", 1.0, noise=False)
    return int(np.count_nonzero(mask))


@pytest.mark.parametrize("d_m", [2.0, 6.0, 10.0, 14.0])
def test_person_blob_area_matches_the_rendered_person(tmp_path, d_m):
    world = _person_at(tmp_path, d_m)
    cam = world.scenario.camera("cam1").model
    model = float(person_blob_area_px(cam, [d_m])[0])
    rendered = _rendered_area_px(world)
    # measured: the model is 0-15 % above the renderer (legs and head are narrower than the torso cylinder)
    assert 0.75 <= rendered / model <= 1.15, (d_m, rendered, model)


def test_coverage_range_is_where_the_rendered_person_stops_making_a_kept_blob(tmp_path):
    d = DetectConfig()
    cam = World("one_intruder").scenario.camera("cam1").model
    r = floor_range_m(cam, d.blobs.min_area_px, d.max_range_m, margin_px=d.ring_margin_px)
    assert 5.0 < r < d.max_range_m
    assert _rendered_area_px(_person_at(tmp_path, r - 0.5)) >= d.blobs.min_area_px
    assert _rendered_area_px(_person_at(tmp_path, r + 1.0)) < d.blobs.min_area_px


def test_coverage_ends_at_the_rim_when_the_foot_leaves_the_image():
    # a camera with a large focal length: the foot pixel reaches the rim long before the blob gets small
    cam = World("one_intruder").scenario.camera("cam1").model.model_copy(update={"gamma_x": 900.0, "gamma_y": 900.0})
    r = floor_range_m(cam, 10, 30.0)
    foot = cam.project(np.array([[cam.x_m + r, cam.y_m, 0.0], [cam.x_m + r + 0.1, cam.y_m, 0.0]]))
    rho = np.hypot(foot[:, 0] - cam.cx, foot[:, 1] - cam.cy)
    assert rho[0] <= cam.rim_radius_px - 2.0 < rho[1]
