"""Neural-network localization: 8 MCSP delays -> (x, y) with a one-hidden-layer tanh MLP (002 4.1).

002: "a Multi-Layer Perceptron with one hidden layer ... hyperbolic tangent ... trained with
Levenberg-Marquardt and Rprop" on a grid of emitter positions plus "virtual" positions made by
shifting the recorded signals (002 Fig. 9-10).

The network works in the *arc frame*: the sensor frame rotated so that the first of the 16 selected
microphones sits at the angle of microphone 0. A uniform circular array looks the same from every
arc, so one network serves all directions and each training position teaches it once per array.

    u = delays * fs / d_scale                    (8,)  normalised delays
    h = tanh(W1 u + b1)                          (H,)
    y = W2 h + b2;  (x, y)_arc = y * out_scale_m (2,)

Training: ``rprop`` (iRprop-, full batch) or ``lm`` (Levenberg-Marquardt on the stacked
residuals). Both in numpy. The model file (.npz) carries the weights, the scalings, the
validation error statistics in (bearing, range) and the metadata (array, room, grid).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


def n_weights(n_in: int, n_hidden: int, n_out: int = 2) -> int:
    return n_hidden * n_in + n_hidden + n_out * n_hidden + n_out


def unpack(w: np.ndarray, n_in: int, n_hidden: int, n_out: int = 2):
    """Flat weights -> (W1 (H, n_in), b1 (H,), W2 (n_out, H), b2 (n_out,))."""
    i = 0
    W1 = w[i : i + n_hidden * n_in].reshape(n_hidden, n_in); i += n_hidden * n_in
    b1 = w[i : i + n_hidden]; i += n_hidden
    W2 = w[i : i + n_out * n_hidden].reshape(n_out, n_hidden); i += n_out * n_hidden
    b2 = w[i : i + n_out]
    return W1, b1, W2, b2


def forward(w: np.ndarray, U: np.ndarray, n_hidden: int) -> tuple[np.ndarray, np.ndarray]:
    """U: (N, n_in) inputs -> (Y (N, 2) outputs, Hh (N, H) hidden activations)."""
    W1, b1, W2, b2 = unpack(w, U.shape[1], n_hidden)
    Hh = np.tanh(U @ W1.T + b1)
    return Hh @ W2.T + b2, Hh


def jacobian(w: np.ndarray, U: np.ndarray, n_hidden: int) -> tuple[np.ndarray, np.ndarray]:
    """Outputs and d outputs / d w: (Y (N, 2), J (N*2, n_w)), rows ordered (sample, output)."""
    N, n_in = U.shape
    W1, b1, W2, b2 = unpack(w, n_in, n_hidden)
    Y, Hh = forward(w, U, n_hidden)
    dH = 1.0 - Hh**2  # (N, H)
    J = np.zeros((N, 2, n_weights(n_in, n_hidden)))
    for o in range(2):
        g = dH * W2[o]  # (N, H): d y_o / d a_h
        J[:, o, : n_hidden * n_in] = (g[:, :, None] * U[:, None, :]).reshape(N, -1)
        J[:, o, n_hidden * n_in : n_hidden * n_in + n_hidden] = g
        off = n_hidden * n_in + n_hidden
        J[:, o, off + o * n_hidden : off + (o + 1) * n_hidden] = Hh
        J[:, o, off + 2 * n_hidden + o] = 1.0
    return Y, J.reshape(N * 2, -1)


def init_weights(n_in: int, n_hidden: int, rng: np.random.Generator) -> np.ndarray:
    w = np.zeros(n_weights(n_in, n_hidden))
    W1, b1, W2, b2 = unpack(w, n_in, n_hidden)  # views
    W1[:] = rng.standard_normal(W1.shape) / np.sqrt(n_in)
    b1[:] = 0.1 * rng.standard_normal(b1.shape)
    W2[:] = rng.standard_normal(W2.shape) / np.sqrt(n_hidden)
    return w


def _mse(w, U, T, H) -> float:
    return float(np.mean((forward(w, U, H)[0] - T) ** 2))


def train_rprop(U, T, n_hidden=12, epochs=2000, seed=0, progress=None) -> np.ndarray:
    """iRprop- (Igel & Huesken) full-batch on the MSE. U (N, n_in), T (N, 2). Returns weights."""
    rng = np.random.default_rng(seed)
    w = init_weights(U.shape[1], n_hidden, rng)
    step = np.full(w.shape, 0.01)
    g_prev = np.zeros_like(w)
    for ep in range(epochs):
        Y, J = jacobian(w, U, n_hidden)
        e = (Y - T).reshape(-1)
        g = J.T @ e * (2.0 / e.size)
        s = g * g_prev
        step = np.where(s > 0, np.minimum(step * 1.2, 1.0), np.where(s < 0, np.maximum(step * 0.5, 1e-7), step))
        g = np.where(s < 0, 0.0, g)
        w = w - np.sign(g) * step
        g_prev = g
        if progress and (ep % 100 == 0 or ep == epochs - 1):
            progress(ep + 1, epochs, float(np.mean(e**2)))
    return w


def train_lm(U, T, n_hidden=12, iters=200, seed=0, progress=None) -> np.ndarray:
    """Levenberg-Marquardt on the stacked residuals: (J'J + mu I) dw = -J'e. Returns weights."""
    rng = np.random.default_rng(seed)
    w = init_weights(U.shape[1], n_hidden, rng)
    mu = 1e-2
    Y, J = jacobian(w, U, n_hidden)
    e = (Y - T).reshape(-1)
    cost = float(e @ e)
    for it in range(iters):
        A = J.T @ J
        g = J.T @ e
        for _ in range(10):
            dw = np.linalg.solve(A + mu * np.eye(A.shape[0]), -g)
            Yn = forward(w + dw, U, n_hidden)[0]
            en = (Yn - T).reshape(-1)
            cn = float(en @ en)
            if cn < cost:
                w, cost, mu = w + dw, cn, max(mu / 3.0, 1e-9)
                break
            mu *= 4.0
        else:
            break
        Y, J = jacobian(w, U, n_hidden)
        e = (Y - T).reshape(-1)
        if progress and (it % 10 == 0 or it == iters - 1):
            progress(it + 1, iters, cost / e.size)
    return w


@dataclass
class NNModel:
    """A trained delay -> position network and its metadata."""

    w: np.ndarray
    n_hidden: int
    delay_scale_samples: float
    out_scale_m: float
    pair_config: int
    fs_hz: float
    sigma_bearing_rad: float
    sigma_range_rel: float
    val_rmse_m: float
    meta: dict = field(default_factory=dict)

    def predict(self, delay_s: np.ndarray) -> np.ndarray:
        """delays (..., 8) seconds -> (x, y) (..., 2) metres in the arc frame."""
        U = np.atleast_2d(np.asarray(delay_s) * self.fs_hz / self.delay_scale_samples)
        y = forward(self.w, U, self.n_hidden)[0] * self.out_scale_m
        return y[0] if np.ndim(delay_s) == 1 else y

    @staticmethod
    def arc_rotation_rad(selected: np.ndarray, array) -> float:
        """Angle of the first selected mic = rotation from the arc frame to the sensor frame."""
        from agents.acoustic.array import mic_angles_rad

        return float(mic_angles_rad(array)[int(selected[0])] - mic_angles_rad(array)[0])

    def save(self, path: str | Path) -> None:
        scal = dict(n_hidden=self.n_hidden, delay_scale_samples=self.delay_scale_samples,
                    out_scale_m=self.out_scale_m, pair_config=self.pair_config, fs_hz=self.fs_hz,
                    sigma_bearing_rad=self.sigma_bearing_rad, sigma_range_rel=self.sigma_range_rel,
                    val_rmse_m=self.val_rmse_m)
        np.savez(path, w=self.w, scalars=json.dumps(scal), meta=json.dumps(self.meta))


def load_model(path: str | Path, array=None) -> NNModel:
    """Load a model file; when ``array`` is given, check it matches the training array."""
    try:
        with np.load(path) as z:
            scal = json.loads(str(z["scalars"]))
            meta = json.loads(str(z["meta"]))
            w = z["w"].copy()
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: not a DPS acoustic NN model ({exc})") from exc
    m = NNModel(w=w, meta=meta, **scal)
    if array is not None and "array" in meta:
        a = meta["array"]
        for k in ("n_mics", "diameter_m", "sample_rate_hz"):
            if a.get(k) != getattr(array, k):
                raise ValueError(f"{path}: model trained for {k}={a.get(k)}, array {array.array_id!r} "
                                 f"has {getattr(array, k)}")
    return m


def fit_model(features: np.ndarray, xy_arc: np.ndarray, fs_hz: float, pair_config: int,
              algo: str = "rprop", n_hidden: int = 12, val_fraction: float = 0.5, seed: int = 0,
              meta: dict | None = None, quiet: bool = False, epochs: int | None = None) -> NNModel:
    """Train on (features (N, 8) delays s, targets (N, 2) arc-frame m); half held out (002: half
    the grid for training, half for testing). Returns the model with validation statistics."""
    rng = np.random.default_rng(seed)
    N = len(features)
    idx = rng.permutation(N)
    n_val = int(round(val_fraction * N))
    val, tr = idx[:n_val], idx[n_val:]
    d_scale = float(np.max(np.abs(features)) * fs_hz) or 1.0
    out_scale = float(np.max(np.abs(xy_arc))) or 1.0
    U = features * fs_hz / d_scale
    T = xy_arc / out_scale

    def progress(i, n, mse):
        if not quiet:
            print(f"\r{algo}: {i}/{n} mse {mse * out_scale**2:.4f} m^2", end="\n" if i == n else "",
                  file=sys.stderr, flush=True)

    if algo == "rprop":
        w = train_rprop(U[tr], T[tr], n_hidden, epochs or 5000, seed, progress)
    elif algo == "lm":
        w = train_lm(U[tr], T[tr], n_hidden, epochs or 150, seed, progress)
    else:
        raise ValueError(f"algo: {algo!r} not one of rprop, lm")
    ev = val if n_val else tr
    pred = forward(w, U[ev], n_hidden)[0] * out_scale
    err = pred - xy_arc[ev]
    r_true = np.hypot(*xy_arc[ev].T)
    b_err = np.angle(np.exp(1j * (np.arctan2(pred[:, 1], pred[:, 0]) - np.arctan2(xy_arc[ev, 1], xy_arc[ev, 0]))))
    r_err = (np.hypot(*pred.T) - r_true) / r_true
    model = NNModel(w=w, n_hidden=n_hidden, delay_scale_samples=d_scale, out_scale_m=out_scale,
                    pair_config=pair_config, fs_hz=fs_hz, sigma_bearing_rad=float(np.sqrt(np.mean(b_err**2))),
                    sigma_range_rel=float(np.sqrt(np.mean(r_err**2))),
                    val_rmse_m=float(np.sqrt(np.mean((err**2).sum(1)))), meta=dict(meta or {}))
    model.meta.update(algo=algo, n_train=int(len(tr)), n_val=int(n_val),
                      val_mean_error_m=float(np.mean(np.hypot(*err.T))))
    return model
