"""Scenario files and the deterministic world: validity, paths that avoid boxes, walking speeds, seeds."""

import numpy as np
import pytest

from agents.sim.scenario import ScenarioError, list_scenarios, load_scenario
from agents.sim.source import ScenarioClock, SimSourceConfig
from agents.sim.world import SPEED_JITTER_REL, World

REQUIRED = {"one_intruder", "two_crossing", "occluded_boxes", "silent_intruder", "darkness", "boxes_moved",
            "robot_pursuit"}


def test_shipped_scenarios_exist_and_load():
    names = set(list_scenarios())
    assert REQUIRED <= names
    for n in names:
        sc = load_scenario(n)
        assert sc.name == n
        assert 20 <= sc.duration_s <= 60
        assert sc.intruders and sc.sensors.cameras and sc.sensors.arrays
        for a in sc.sensors.arrays:
            assert a.n_mics == 32 and a.diameter_m == pytest.approx(0.30)


def test_scenario_properties_match_their_purpose():
    assert all(not p.footsteps and p.voice is None for p in load_scenario("silent_intruder").intruders)
    dark = load_scenario("darkness")
    assert dark.lighting.dark and not dark.intruders[0].lit and dark.intruders[0].voice is not None
    assert len(load_scenario("two_crossing").intruders) == 2
    assert any(b.moves for b in load_scenario("boxes_moved").boxes)
    assert load_scenario("robot_pursuit").robot.script


def _dist_to_box(xy, b):
    c, s = np.cos(b.yaw_rad), np.sin(b.yaw_rad)
    d = xy - [b.cx_m, b.cy_m]
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
    q = np.abs(local) - np.array(b.size_m[:2]) / 2
    return np.hypot(np.maximum(q[:, 0], 0), np.maximum(q[:, 1], 0)) + np.minimum(np.maximum(q[:, 0], q[:, 1]), 0)


@pytest.mark.parametrize("name", sorted(REQUIRED))
def test_paths_avoid_boxes_and_walls(name):
    w = World(name, seed=0)
    sc = w.scenario
    poly = np.asarray(sc.room.polygon_m)
    lo, hi = poly.min(axis=0), poly.max(axis=0)  # the shipped rooms are rectangles
    for t in np.arange(0, sc.duration_s, 0.05):
        people = w.people_at(t)
        for b in w.boxes_at(t):
            for p in people:
                assert _dist_to_box(np.array([[p.x_m, p.y_m]]), b)[0] > p.radius_m + 0.05, (p.id, b.id, t)
        for p in people:
            assert lo[0] + p.radius_m < p.x_m < hi[0] - p.radius_m and lo[1] + p.radius_m < p.y_m < hi[1] - p.radius_m
        rp = w.robot_pose_at(t)
        if rp is not None:
            for b in w.boxes_at(t):
                assert _dist_to_box(np.array([[rp.x_m, rp.y_m]]), b)[0] > sc.robot.radius_m, (b.id, t)


def test_walk_follows_path_at_speed_with_stops():
    w = World("one_intruder", seed=4)
    p = w.scenario.intruders[0]
    v_expected = p.speed_mps * w.speed_factors[p.id]
    times, pos = w.timeline(p.id)
    path_len = sum(np.hypot(*np.subtract(b, a)) for a, b in zip(p.path_m, p.path_m[1:]))
    stop_total = sum(s.duration_s for s in p.stops)
    assert times[-1] - times[0] == pytest.approx(path_len / v_expected + stop_total, rel=1e-12)
    # finite-difference speed equals the reported velocity while walking, zero while stopped
    for t in np.linspace(p.start_s + 0.1, times[-1] - 0.1, 60):
        s0, s1 = w.people_at(t - 1e-4)[0], w.people_at(t + 1e-4)[0]
        fd = np.hypot(s1.x_m - s0.x_m, s1.y_m - s0.y_m) / 2e-4
        now = w.people_at(t)[0]
        assert np.hypot(now.vx_mps, now.vy_mps) == pytest.approx(fd, abs=1e-6) or not now.walking
        if now.walking and fd > 0:
            assert fd == pytest.approx(v_expected, rel=1e-6)
    assert abs(w.speed_factors[p.id] - 1) <= 3 * SPEED_JITTER_REL


def test_same_seed_same_truth_other_seed_differs():
    a, b, c = World("two_crossing", 7), World("two_crossing", 7), World("two_crossing", 8)
    for t in np.linspace(0, 25, 40):
        assert a.truth_at(t, t0_unix=1000.0) == b.truth_at(t, t0_unix=1000.0)
    ta = [o.x_m for o in a.truth_at(6.0).objects if o.kind == "person"]
    tc = [o.x_m for o in c.truth_at(6.0).objects if o.kind == "person"]
    assert ta != tc


def test_truth_contents():
    w = World("boxes_moved", 0)
    g = w.truth_at(21.0, t0_unix=100.0)
    assert g.t == pytest.approx(121.0)
    kinds = sorted(o.kind for o in g.objects)
    assert kinds == ["box", "box", "person", "robot"]
    person = next(o for o in g.objects if o.kind == "person")
    assert person.attrs["colours"] == [[35, 35, 35], [40, 150, 60], [235, 235, 235]]
    crate = next(o for o in w.truth_at(7.9).objects if o.id == "crate_a")
    moved = next(o for o in w.truth_at(8.0).objects if o.id == "crate_a")
    assert (crate.x_m, moved.x_m) == (2.0, 4.6)
    assert w.people_at(19.9) == []  # the intruder enters at 20 s


def test_bad_scenario_names_field(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text((load_scenario("one_intruder").model_dump_json()).replace('"speed_mps":1.3', '"speed_mps":-1'))
    with pytest.raises(ScenarioError, match=r"intruders\.0\.speed_mps"):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("no_such_scenario")


def test_sim_source_config_and_clock():
    cfg = SimSourceConfig(type="sim", scenario="one_intruder", sensor="cam1", t0_unix=100.0, speed=2.0)
    clk = ScenarioClock(cfg)
    assert clk.scenario_time(105.0) == pytest.approx(10.0)
    assert clk.unix_at(10.0) == pytest.approx(105.0)
    with pytest.raises(Exception, match="extra"):
        SimSourceConfig(type="sim", scenario="x", sensor="y", bogus=1)


@pytest.mark.parametrize("name", sorted(REQUIRED))
@pytest.mark.parametrize("seed", [0, 1])
def test_bodies_never_overlap(name, seed):
    w = World(name, seed)
    rr = w.scenario.robot.radius_m if w.scenario.robot else 0.0
    closest = np.inf
    for t in np.arange(0, w.duration_s, 0.05):
        ps = w.people_at(t)
        rp = w.robot_pose_at(t)
        for i, a in enumerate(ps):
            for b in ps[i + 1:]:
                d = np.hypot(a.x_m - b.x_m, a.y_m - b.y_m)
                closest = min(closest, d)
                assert d > a.radius_m + b.radius_m + 0.1, (a.id, b.id, t)
            if rp is not None:
                assert np.hypot(a.x_m - rp.x_m, a.y_m - rp.y_m) > a.radius_m + rr + 0.1, (a.id, t)
    if name == "two_crossing":
        assert closest < 1.2  # they really do cross close to each other


def test_check_world_passes_shipped_and_flags_a_bad_scenario():
    from agents.sim.checks import check_world

    for name in sorted(REQUIRED):
        assert check_world(World(name, 0), dt_s=0.1) == []
    sc = load_scenario("one_intruder")
    bad = sc.model_copy(deep=True)
    bad.intruders[0].path_m = [(0.6, 3.0), (7.2, 5.2)]  # straight through the crate at (7.2, 5.2)
    problems = check_world(World(bad, 0), dt_s=0.1)
    assert any("box crate" in p for p in problems), problems
