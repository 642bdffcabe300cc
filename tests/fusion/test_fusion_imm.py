"""IMM against filterpy's IMMEstimator (same R: filterpy cannot vary it) and on a walk-stop-walk target."""

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter

from fusion_server.imm import IMMFilter, transition_matrix
from fusion_server.motion import cv_F, cv_Q, ncp_F, ncp_Q


def test_imm_matches_filterpy_with_fixed_R():
    dt = 0.1
    H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    R = np.array([[0.04, 0.01], [0.01, 0.09]])
    x0 = np.array([1.0, 2.0, 0.5, -0.3])
    P0 = np.diag([0.1, 0.1, 1.0, 1.0])
    Pi = np.array([[0.97, 0.03], [0.05, 0.95]])
    filters = []
    for F, Q in ((cv_F(dt), cv_Q(dt, 0.5)), (ncp_F(dt), ncp_Q(dt))):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R = x0.copy(), P0.copy(), F, Q, H, R
        filters.append(kf)
    ref = IMMEstimator(filters, np.array([0.5, 0.5]), Pi)
    ours = IMMFilter(x0, P0, q_m2ps3=0.5)
    rng = np.random.default_rng(1)
    for k in range(50):
        z = np.array([1.0 + 0.05 * k, 2.0]) + rng.normal(0, 0.2, 2)
        ref.predict()
        ref.update(z)
        ours.predict(dt, Pi)
        ours.update(z, R, H=H)
        np.testing.assert_allclose(ours.mu, ref.mu, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ours.x, ref.x.ravel(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ours.P, ref.P, rtol=1e-9, atol=1e-12)


def test_transition_matrix_is_a_semigroup():
    a, b = transition_matrix([10.0, 5.0], 0.3), transition_matrix([10.0, 5.0], 0.7)
    np.testing.assert_allclose(a @ b, transition_matrix([10.0, 5.0], 1.0), atol=1e-12)
    np.testing.assert_allclose(a.sum(axis=1), 1.0, atol=1e-12)


def test_two_mode_closed_form_equals_the_matrix_exponential():
    """The two-state chain's closed form (imm.transition_matrix, r = 2) is expm(Lambda dt) of its generator."""
    from scipy.linalg import expm

    for tau in ([10.0, 5.0], [0.3, 40.0], [2.0, 2.0]):
        a, b = 1.0 / tau[0], 1.0 / tau[1]
        L = np.array([[-a, a], [b, -b]])
        for dt in (0.0, 1e-4, 0.01, 0.37, 3.0, 250.0):
            np.testing.assert_allclose(transition_matrix(tau, dt), expm(L * dt), rtol=1e-10, atol=1e-13)
    # r > 2 still the exponential of the uniform-exit generator
    L3 = np.array([[-0.25, 0.125, 0.125], [0.25, -0.5, 0.25], [0.5, 0.5, -1.0]])  # tau 4, 2, 1 s
    np.testing.assert_allclose(transition_matrix([4.0, 2.0, 1.0], 0.5), expm(L3 * 0.5), rtol=1e-12)


def test_imm_prefers_ncp_when_stopped_and_cv_when_walking():
    rng = np.random.default_rng(4)
    H = np.eye(4)[:2]
    R = np.eye(2) * 0.05**2
    f = IMMFilter(np.array([0.0, 0.0, 0.0, 0.0]), np.diag([0.01, 0.01, 1.0, 1.0]))
    mus = []
    for k in range(200):
        t = 0.1 * k
        x = 1.3 * min(t, 5.0) + 1.3 * max(0.0, t - 15.0)  # walk 5 s, stop 10 s, walk
        f.predict(0.1)
        f.update(np.array([x, 0.0]) + rng.normal(0, 0.05, 2), R, H=H)
        mus.append(f.mu.copy())
    mus = np.array(mus)
    assert mus[30:50, 0].mean() > 0.7  # walking: CV
    assert mus[100:150, 1].mean() > 0.7  # stopped: NCP
    assert mus[180:200, 0].mean() > 0.7


def _walk_stop_walk(duration_s=16.0, dt_s=0.01):
    t = np.arange(int(round(duration_s / dt_s)) + 1) * dt_s
    s = 1.3 * (np.minimum(t, 5.0) + np.maximum(0.0, t - 11.0))  # walk 5 s, stop 6 s, walk
    pos = np.stack([4.0 + s, 10.0 + 0.0 * s], axis=-1)[None]
    return t, pos


def test_tracker_with_imm_beats_cv_on_a_walker_who_stops_and_is_exact_out_of_order():
    from fusion_server.fuser import Fuser
    from fusion_server.scenario import SensorSpec, generate
    from fusion_server.score import score
    from fusion_server.tracker_config import TrackerConfig

    sensors = [SensorSpec("cam1", "position", 10.0, 0.3, (0, 0, 0), 1.0, 0.0),
               SensorSpec("mic1", "position", 4.0, 0.5, (0, 0, 0), 1.0, 0.0)]
    sc = generate(1, 16.0, sensors=sensors, seed=3, paths=_walk_stop_walk(), late_fraction=0.4)
    stopped = [g for g in sc.truth if 6.5 <= g.t - sc.truth[0].t <= 10.5]
    res = {}
    for motion in ("cv", "imm"):
        f = Fuser(TrackerConfig(motion=motion))
        out = []
        for m in sc.measurements:
            r = f.ingest(m)
            out += f.track_messages(r.changed)
        res[motion] = score(stopped, out)["rmse_m"]["p0"]
        if motion == "imm":
            fs = Fuser(TrackerConfig(motion="imm"))
            for m in sorted(sc.measurements, key=lambda m: (m.t, m.agent, m.seq)):
                fs.ingest(m)
            a, b = f.track_messages(), fs.track_messages()
            assert len(a) == len(b) == 1
            np.testing.assert_allclose(a[0].x, b[0].x, atol=1e-9)
            np.testing.assert_allclose(a[0].P, b[0].P, atol=1e-9)
    assert res["imm"] < 0.8 * res["cv"]
