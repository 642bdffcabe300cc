"""What the robot takes from the bus besides commands: fused tracks with absurd values are refused before the
planner or the pose filter see them, and a flood of track ids cannot fill the robot's memory (issue 20)."""

import numpy as np
import pytest

from agents.robot.behaviours import BehaviourConfig, Behaviours, TrackView
from agents.robot.commands import SiteBounds
from agents.robot.main import InputConfig, track_colours, track_problem
from agents.robot.planner import PathPlanner, SiteMap
from common.messages import Track

BOUNDS = SiteBounds(0.0, 0.0, 9.0, 6.0)


def _track(**kw):
    d = dict(id=3, t=1.0e9, x=np.array([4.0, 3.0, 0.5, 0.0]), P=np.diag([0.04, 0.04, 0.1, 0.1]),
             status="confirmed")
    d.update(kw)
    return Track(**d)


@pytest.mark.parametrize("kw,field", [
    ({"x": np.array([1e300, 3.0, 0, 0])}, "x"),
    ({"x": np.array([4.0, -1e308, 0, 0])}, "x"),
    ({"x": np.array([20.0, 3.0, 0, 0])}, "x"),  # 11 m outside: beyond the 5 m margin
    ({"x": np.array([4.0, 3.0, 1e300, 0])}, "x"),
    ({"x": np.array([4.0, 3.0, 15.0, 15.0])}, "x"),  # 21 m/s
    ({"x": np.array([4.0, np.nan, 0, 0])}, "x"),
    ({"x": np.zeros(3)}, "x"),
    ({"P": np.diag([1e300, 1e300, 1.0, 1.0])}, "P"),
    ({"P": np.diag([0.0, 0.04, 1.0, 1.0])}, "P"),
    ({"id": 2 ** 60}, "id"),
    ({"id": -1}, "id"),
    ({"t": float("inf")}, "t"),
    ({"entity": 5}, "entity"),
])
def test_absurd_tracks_refused_naming_the_field(kw, field):
    why = track_problem(_track(**kw), BOUNDS, InputConfig())
    assert why is not None and why.split(":", 1)[0] == field, why
    assert len(why) < 200


def test_a_sane_track_and_one_just_outside_the_site_pass():
    assert track_problem(_track(), BOUNDS, InputConfig()) is None
    assert track_problem(_track(x=np.array([-4.9, 10.9, 0, 0])), BOUNDS, InputConfig()) is None
    assert track_problem(_track(x=np.array([-4.9, 10.9, 0, 0])), BOUNDS, InputConfig(track_margin_m=1.0)) is not None


@pytest.mark.parametrize("attrs,ok", [
    ({"colours": [[40, 60, 140], [200, 40, 40], [225, 190, 160]]}, True),
    ({"colours": [[1e308, 0, 0]]}, False),
    ({"colours": [[1, 2]]}, False),
    ({"colours": [[1, 2, 3]] * 100}, False),
    ({"colours": "red"}, False),
    ({"colours": [[True, 2, 3]]}, False),
    ({}, False),
])
def test_colours_are_rgb_triples_or_ignored(attrs, ok):
    assert (track_colours(attrs, 8) is not None) == ok


def test_a_flood_of_track_ids_keeps_the_table_bounded_and_the_target():
    beh = Behaviours(PathPlanner(SiteMap(0, 0, 9, 6)), BehaviourConfig(max_tracks=64))
    beh.on_track(TrackView(1, 0.0, np.array([5.0, 5.0, 0, 0]), "confirmed", 0.0))
    beh.goto_track(1)
    for k in range(10_000):
        beh.on_track(TrackView(1000 + k, 1.0, np.array([2.0, 2.0, 0, 0]), "confirmed", 1.0 + k * 1e-3))
    assert len(beh.tracks) == 64 and 1 in beh.tracks
    assert max(beh.tracks) == 1000 + 9999  # the freshest are kept
