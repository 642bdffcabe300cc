"""Localization network (002 4.1, Fig. 9-10): Rprop and Levenberg-Marquardt, Jacobian, model file."""

import numpy as np
import pytest

from agents.acoustic.array import ArrayConfig, circular_positions, mic_positions_site
from agents.acoustic.localization.geometric import tdoa_xy_s
from agents.acoustic.localization.mcsp import MCSPParams, mcsp_delays
from agents.acoustic.localization.nn import NNModel, fit_model, forward, init_weights, jacobian, load_model
from agents.acoustic.localization.selection import pair_indices
from agents.acoustic.localization.training import shift_to_virtual

FS = 16000.0


def _exact_dataset(n, seed):
    """Exact conf-5 delays of sources in front of the arc (mics 0..15), arc frame."""
    rng = np.random.default_rng(seed)
    mics = circular_positions(32, 0.15)
    pr = pair_indices(np.arange(16), 5)
    centre = np.deg2rad(7.5 * 11.25)
    r = rng.uniform(1.0, 3.0, n)
    b = centre + rng.uniform(-0.3, 0.3, n)
    P = r[:, None] * np.c_[np.cos(b), np.sin(b)]
    return tdoa_xy_s(P, mics[pr[:, 0]], mics[pr[:, 1]], 343.0), P


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    U = rng.standard_normal((5, 8))
    w = init_weights(8, 6, rng)
    _, J = jacobian(w, U, 6)
    h = 1e-6
    Jn = np.zeros_like(J)
    for i in range(w.size):
        dw = np.zeros_like(w)
        dw[i] = h
        Jn[:, i] = ((forward(w + dw, U, 6)[0] - forward(w - dw, U, 6)[0]) / (2 * h)).reshape(-1)
    assert np.allclose(J, Jn, atol=1e-7)


@pytest.mark.parametrize("algo,epochs", [("rprop", 4000), ("lm", 60)])
def test_training_learns_the_inverse_geometry(algo, epochs):
    F, P = _exact_dataset(400, seed=1)
    m = fit_model(F, P, FS, 5, algo=algo, n_hidden=10, quiet=True, epochs=epochs)
    # bearing is easy, range is learned from wavefront curvature; both far better than chance
    assert m.sigma_bearing_rad < np.deg2rad(1.0)
    assert m.meta["val_mean_error_m"] < 0.25
    Ft, Pt = _exact_dataset(50, seed=2)
    assert np.mean(np.hypot(*(m.predict(Ft) - Pt).T)) < 0.3


def test_model_file_round_trip_and_array_check(tmp_path):
    F, P = _exact_dataset(100, seed=3)
    arr = ArrayConfig()
    m = fit_model(F, P, FS, 5, algo="lm", n_hidden=4, quiet=True, epochs=5, meta={"array": arr.model_dump()})
    m.save(tmp_path / "m.npz")
    m2 = load_model(tmp_path / "m.npz", arr)
    assert np.allclose(m2.predict(F[:3]), m.predict(F[:3]))
    with pytest.raises(ValueError, match="n_mics"):
        load_model(tmp_path / "m.npz", ArrayConfig(n_mics=16))
    assert NNModel.arc_rotation_rad(np.array([4]), arr) == pytest.approx(4 * 2 * np.pi / 32)


def test_virtual_shift_equals_rendering_at_the_virtual_point():
    """002 Fig. 9 'virtual positions': shifted signals give the delays of the virtual point."""
    from agents.sim.acoustics import BlockRenderer, Emission

    arr = ArrayConfig(x_m=0.0, y_m=0.0)
    mics = np.c_[mic_positions_site(arr), np.full(32, 1.2)]
    sig = np.random.default_rng(4).standard_normal(6000).astype(np.float32)
    p, q = np.array([2.0, 1.0, 1.5]), np.array([2.2, 0.8, 1.5])

    def rec(at):
        r = BlockRenderer(mics, 16000, [Emission("s", "x", 0.0, sig, lambda t: at[:2], at[2], static=True)])
        return np.concatenate([r.render(1024) for _ in range(6)], axis=1)

    xp, xq = rec(p), rec(q)
    xv = shift_to_virtual(xp, mics, p, q, 16000, 343.0)
    pairs = pair_indices(np.arange(16), 5)
    lim = np.full(8, 6.0)
    dq, _ = mcsp_delays(xq[:, 1024:4096], pairs, lim, FS, MCSPParams(rho=1.0))
    dv, _ = mcsp_delays(xv[:, 1024:4096], pairs, lim, FS, MCSPParams(rho=1.0))
    assert np.max(np.abs(dq - dv)) * FS < 0.05
