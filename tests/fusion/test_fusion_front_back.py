"""A linear array's bearings are front-back ambiguous (issue 21, item 1): the agent publishes the "front" one and
states the other (attrs front_back_ambiguous, mirror_bearing_rad); the fusion server associates each track with
the hypothesis nearer its predicted bearing."""

import math

import numpy as np

from common.messages import Detection, Measurement, Pose2D
from fusion_server.fuser import Fuser
from fusion_server.measurement_models import Group, mirror_hypotheses

ARRAY = (0.0, 0.0, 0.0)  # a linear array along the site x axis: it cannot tell y > 0 from y < 0
CAM = (5.0, -6.0, 0.0)
TRUTH = np.array([3.0, -2.0])  # behind the array (y < 0): the published "front" bearing points at its mirror
SIG_B = math.radians(2.0)
SIG_P = 0.35
AUDIBLE = {"coverage": {"kind": "audible"}}  # an array's silence about a target is not a miss


def _run(state_ambiguity: bool, seed: int = 3):
    rng = np.random.default_rng(seed)
    f = Fuser()
    t0 = 1000.0
    for k in range(80):
        t = t0 + 0.1 * k
        if k % 4 == 0:  # a coarse camera keeps the track alive at 2.5 Hz
            z = TRUTH + rng.normal(0.0, SIG_P, 2)
            f.ingest(Measurement(agent="cam1", seq=k, t=t, sensor=Pose2D(*CAM),
                                 detections=[Detection("position", z, np.eye(2) * SIG_P**2)]))
        true_b = math.atan2(TRUTH[1] - ARRAY[1], TRUTH[0] - ARRAY[0]) - ARRAY[2] + rng.normal(0.0, SIG_B)
        front = math.atan2(abs(math.sin(true_b)), math.cos(true_b))  # the mirror across the axis, y >= 0
        attrs = {"front_back_ambiguous": True, "mirror_bearing_rad": -front} if state_ambiguity else {}
        f.ingest(Measurement(agent="lin1", seq=k, t=t + 0.02, sensor=Pose2D(*ARRAY), attrs=AUDIBLE,
                                 detections=[Detection("bearing", np.array([front]), np.array([[SIG_B**2]]),
                                                       attrs)]))
    return f.track_messages()


def _bearing_errors_deg(state_ambiguity: bool) -> list[float]:
    """Per seed: the confirmed track's bearing from the array against the truth's, deg (the camera alone
    leaves its lateral error at its 0.35 m; the array's 2-degree bearings narrow it when they are used)."""
    truth_b = math.atan2(TRUTH[1] - ARRAY[1], TRUTH[0] - ARRAY[0])
    out = []
    for seed in range(10):
        tracks = _run(state_ambiguity, seed)
        confirmed = [t for t in tracks if t.status == "confirmed"]
        assert len(confirmed) == 1, (seed, confirmed)
        tr = confirmed[0]
        assert tr.x[1] < -1.0, (seed, tr.x)  # on the truth's side of the array axis, never pulled to the mirror
        assert ("lin1" in tr.sources) is state_ambiguity, (seed, tr.sources)
        out.append(abs(math.degrees(math.atan2(tr.x[1] - ARRAY[1], tr.x[0] - ARRAY[0]) - truth_b)))
    return out


def test_an_ambiguous_bearing_updates_the_track_with_its_mirror_hypothesis():
    """Measured (seeds 0-9): mean bearing error 0.78 deg with the mirror hypothesis, 3.4 deg without it."""
    with_mirror = _bearing_errors_deg(state_ambiguity=True)
    camera_only = _bearing_errors_deg(state_ambiguity=False)  # the front bearing, 67 deg off: outside every gate
    assert np.mean(with_mirror) < 1.5, with_mirror
    assert np.mean(with_mirror) < 0.5 * np.mean(camera_only), (with_mirror, camera_only)


def test_mirror_hypotheses_ignores_what_is_not_a_finite_number():
    Z = np.array([[0.5], [0.6], [0.7], [0.8], [0.9]])
    attrs = [{"front_back_ambiguous": True, "mirror_bearing_rad": -0.5},
             {"front_back_ambiguous": True, "mirror_bearing_rad": float("nan")},
             {"front_back_ambiguous": True, "mirror_bearing_rad": "x"},
             {"front_back_ambiguous": True, "mirror_bearing_rad": True},
             {"front_back_ambiguous": "yes", "mirror_bearing_rad": 4.0}]
    g = Group("bearing", Z, np.ones((5, 1, 1)), attrs)
    alt = mirror_hypotheses(g)
    np.testing.assert_allclose(alt[:, 0], [-0.5, 0.6, 0.7, 0.8, 0.9])
    assert mirror_hypotheses(Group("bearing", Z[1:], np.ones((4, 1, 1)), attrs[1:])) is None
    assert mirror_hypotheses(Group("position", np.zeros((1, 2)), np.ones((1, 2, 2)), attrs[:1])) is None
    big = Group("bearing", Z[:1], np.ones((1, 1, 1)), [{"front_back_ambiguous": True, "mirror_bearing_rad": 1e300}])
    assert np.isfinite(mirror_hypotheses(big)).all()  # wrapped, finite
