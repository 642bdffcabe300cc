"""Measurement models chosen by a detection's ``kind``: ``z ~ N(h(x), R)``.

A model gives, for N track states at once, the predicted measurement and its Jacobian, and the residual
with the right geometry (angles wrapped). ``relpos`` detections (sensor frame of a moving sensor, e.g. the
robot's camera) are *prepared* into ``position`` detections in the site frame with the sensor pose
uncertainty added to R, so the tracker core only sees models with a ``predict``. Adding a kind = adding
one entry to :data:`MODELS` (and to ``common.messages.DETECTION_DIMS``).

State x = [x_m, y_m, vx_mps, vy_mps]. Sensor pose = (x_m, y_m, heading_rad) in the site frame.
Validation (:func:`prepare_detections`) works on all detections of one kind of a scan at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

TWO_PI = 2.0 * math.pi
MAX_ABS_Z = 1e6  # |z| beyond this (m or rad) is absurd
MIN_R_EIG, MAX_R_EIG = 1e-12, 1e12  # plausible range of R eigenvalues (m^2 or rad^2)


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angle(s) to (-pi, pi]."""
    w = np.mod(a, TWO_PI)  # [0, 2pi)
    w = np.where(w > math.pi, w - TWO_PI, w)
    return float(w) if np.ndim(w) == 0 else w


class Rejected(ValueError):
    """A detection/measurement the tracker refuses; ``reason`` is a short counter key."""

    def __init__(self, reason: str, field: str, detail: str = ""):
        self.reason, self.field, self.detail = reason, field, detail
        super().__init__(f"{reason} in field '{field}'" + (f": {detail}" if detail else ""))


@dataclass(slots=True)
class Group:
    """Validated detections of one kind from one scan, stacked. Z (M, d), R (M, d, d)."""

    kind: str
    Z: np.ndarray
    R: np.ndarray
    attrs: list = field(default_factory=list)  # M dicts
    sensor: tuple = (0.0, 0.0, 0.0)  # (x_m, y_m, heading_rad)
    entity: str | None = None  # set for a known-entity detection (then M == 1)
    _rows: tuple | None = field(default=None, repr=False, compare=False)  # cache of rows()

    def __len__(self) -> int:
        return len(self.Z)

    def rows(self) -> tuple[np.ndarray, ...]:
        """2-d kinds: (z0, z1, R00, R01, R11), each (1, M), for gating on (N, M) arrays (cached: a scan is
        gated again in every re-run)."""
        if self._rows is None:
            Z, R = self.Z, self.R
            self._rows = tuple(np.ascontiguousarray(a)[None] for a in (Z[:, 0], Z[:, 1], R[:, 0, 0], R[:, 0, 1], R[:, 1, 1]))
        return self._rows


def mirror_hypotheses(g: Group) -> np.ndarray | None:
    """The other hypothesis of a linear array's bearings: a source and its mirror across the array axis give
    the same delays, so such a detection says ``attrs["front_back_ambiguous"]`` and gives the mirror as
    ``attrs["mirror_bearing_rad"]`` (sensor frame; agents/acoustic/localization/localize.py). Returns (M, 1):
    each detection's mirror, or the detection itself when it is not ambiguous (or its mirror is not a finite
    number); None when no detection of the group is ambiguous. Association takes, per track, the hypothesis
    nearer the track's predicted bearing (tracker._associate)."""
    if g.kind != "bearing" or not g.attrs:
        return None
    alt, any_alt = g.Z.copy(), False
    for j, a in enumerate(g.attrs):
        if a.get("front_back_ambiguous") is True:
            m = a.get("mirror_bearing_rad")
            if isinstance(m, (int, float)) and not isinstance(m, bool) and math.isfinite(m):
                alt[j, 0] = wrap_angle(np.array(float(m)))
                any_alt = True
    return alt if any_alt else None


class PositionModel:
    """``position``: z = [x_m, y_m] in the site frame; linear, H = [I 0]."""

    kind = "position"
    dim = 2
    H1 = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    H_rows = slice(0, 2)  # H is these rows of the identity

    def predict(self, X: np.ndarray, sensor: tuple) -> tuple[np.ndarray, np.ndarray | None]:
        """X (N, 4) -> zhat (N, 2), H (N, 2, 4) - or None: H is the rows ``H_rows`` of the identity."""
        return X[:, 0:2], None

    @staticmethod
    def residual(z: np.ndarray, zhat: np.ndarray) -> np.ndarray:
        return z - zhat

    def initiate(self, z: np.ndarray, R: np.ndarray, speed_sigma_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """Single-measurement initiation: position from z, zero velocity with ``speed_sigma_mps`` std."""
        x = np.array([z[0], z[1], 0.0, 0.0])
        P = np.zeros((4, 4))
        P[0:2, 0:2] = R
        P[2, 2] = P[3, 3] = speed_sigma_mps**2
        return x, P

    def initiate_batch(self, Z: np.ndarray, R: np.ndarray, speed_sigma_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`initiate` of K detections: Z (K, 2), R (K, 2, 2) -> X (K, 4), P (K, 4, 4)."""
        K = len(Z)
        X = np.zeros((K, 4))
        X[:, 0:2] = Z
        P = np.zeros((K, 4, 4))
        P[:, 0:2, 0:2] = R
        P[:, 2, 2] = P[:, 3, 3] = speed_sigma_mps**2
        return X, P

    def prepare(self, Z, R, sensor, sensor_cov):
        return self.kind, Z, R


class BearingModel:
    """``bearing``: z = [angle_rad] in the SENSOR frame: ``atan2(y - sy, x - sx) - heading``, wrapped.

    EKF: H = [-dy/r^2, dx/r^2, 0, 0]; residual wrapped to (-pi, pi]. A sensor heading variance (from
    ``sensor_cov``) adds to R. Cannot initiate a track alone (the tracker pairs bearings).
    """

    kind = "bearing"
    dim = 1

    def predict(self, X: np.ndarray, sensor: tuple) -> tuple[np.ndarray, np.ndarray]:
        """X (N, 4) -> zhat (N, 1) rad, H (N, 1, 4)."""
        dx = X[:, 0] - sensor[0]
        dy = X[:, 1] - sensor[1]
        r2 = np.maximum(dx * dx + dy * dy, 1e-6)
        zhat = wrap_angle(np.arctan2(dy, dx) - sensor[2])
        H = np.zeros((X.shape[0], 1, 4))
        H[:, 0, 0] = -dy / r2
        H[:, 0, 1] = dx / r2
        return np.reshape(zhat, (-1, 1)), H

    @staticmethod
    def residual(z: np.ndarray, zhat: np.ndarray) -> np.ndarray:
        return wrap_angle(z - zhat)

    def prepare(self, Z, R, sensor, sensor_cov):
        if sensor_cov is not None:
            R = R + sensor_cov[2, 2]  # heading uncertainty adds directly to the angle
        return self.kind, wrap_angle(Z), R


class RelposModel:
    """``relpos``: z = [x_m, y_m] in the sensor frame. Converted to a site-frame ``position``::

        p = s + Rot(th) z,   R_site = Rot R Rot' + J Sigma_pose J',   J = [I, dRot/dth z]  (2 x 3)
    """

    kind = "relpos"
    dim = 2

    def prepare(self, Z, R, sensor, sensor_cov):
        c, s = math.cos(sensor[2]), math.sin(sensor[2])
        Rot = np.array([[c, -s], [s, c]])
        P_site = np.array([sensor[0], sensor[1]]) + Z @ Rot.T
        R_site = Rot @ R @ Rot.T
        if sensor_cov is not None:
            dRot = np.array([[-s, -c], [c, -s]])
            J = np.zeros((len(Z), 2, 3))
            J[:, :, 0:2] = np.eye(2)
            J[:, :, 2] = Z @ dRot.T
            R_site = R_site + J @ sensor_cov @ np.swapaxes(J, 1, 2)  # pose covariance through the Jacobian
        return "position", P_site, 0.5 * (R_site + np.swapaxes(R_site, 1, 2))


#: kind -> model. A model with ``predict`` is used by the tracker; ``prepare`` may map to another kind.
MODELS: dict[str, object] = {"position": PositionModel(), "bearing": BearingModel(), "relpos": RelposModel()}


def _bad_rows(Z: np.ndarray, R: np.ndarray) -> np.ndarray | None:
    """Reason per row ('' = good) for stacked Z (M, d), R (M, d, d): non_finite, not_spd, bad_value.
    Returns None when every row is good (the common case, checked without building the reasons)."""
    M, d = Z.shape
    if d <= 2 and M <= 64:
        return _bad_rows_small(Z, R)
    finite = np.isfinite(Z).all(axis=1) & np.isfinite(R.reshape(M, -1)).all(axis=1)
    all_finite = bool(finite.all())
    Rs = R if all_finite else np.where(finite[:, None, None], R, 1.0)
    if d == 1:
        lo = hi = Rs[:, 0, 0]
        sym = True
    elif d == 2:
        a, b, b2, c = Rs[:, 0, 0], Rs[:, 0, 1], Rs[:, 1, 0], Rs[:, 1, 1]
        sym = np.abs(b - b2) <= 1e-9 * np.maximum(np.maximum(np.abs(a), np.abs(c)), 1e-300)
        m, r = 0.5 * (a + c), np.sqrt(0.25 * (a - c) ** 2 + b * b)
        lo, hi = m - r, m + r
    else:
        sym = np.all(np.abs(Rs - np.swapaxes(Rs, 1, 2)) <= 1e-9 * np.abs(Rs).max(axis=(1, 2))[:, None, None], axis=(1, 2))
        w = np.linalg.eigvalsh(0.5 * (Rs + np.swapaxes(Rs, 1, 2)))
        lo, hi = w[:, 0], w[:, -1]
    spd = sym & (lo > 0.0)
    zmax = np.abs(Z if all_finite else np.where(finite[:, None], Z, 0.0)).max(axis=1)
    plausible = (lo >= MIN_R_EIG) & (hi <= MAX_R_EIG) & (zmax <= MAX_ABS_Z)
    if all_finite and bool((spd & plausible).all()):
        return None
    spd, plausible = np.broadcast_to(spd, (M,)), np.broadcast_to(plausible, (M,))
    reason = np.full(M, "", dtype=object)
    reason[finite & ~plausible] = "bad_value"
    reason[finite & ~spd] = "not_spd"
    reason[~finite] = "non_finite"
    return reason


def _R_reason(r: list) -> str:
    """The R part of :func:`_bad_rows` in plain floats: r (d*d,) row-major, d in (1, 2)."""
    if not math.isfinite(sum(r)) and not all(map(math.isfinite, r)):  # a finite sum => all finite
        return "non_finite"
    if max(map(abs, r)) > MAX_R_EIG:  # (before any arithmetic: squares of 1e200 overflow)
        return "bad_value"
    if len(r) == 1:
        lo = hi = r[0]
    else:
        a, b, b2, c = r
        if not abs(b - b2) <= 1e-9 * max(abs(a), abs(c), 1e-300):
            return "not_spd"
        m, h = 0.5 * (a + c), math.sqrt(0.25 * (a - c) ** 2 + b * b)
        lo, hi = m - h, m + h
    if not lo > 0.0:
        return "not_spd"
    if not (lo >= MIN_R_EIG and hi <= MAX_R_EIG):
        return "bad_value"
    return ""


def _bad_rows_small(Z: np.ndarray, R: np.ndarray) -> np.ndarray | None:
    """:func:`_bad_rows` for a few rows of dimension 1 or 2, in plain floats (no per-call numpy overhead);
    each distinct R is checked once (a sensor usually sends one R for all its detections)."""
    M = len(Z)
    zf = Z.ravel().tolist()
    if math.isfinite(sum(zf)) and max(map(abs, zf), default=0.0) <= MAX_ABS_Z:  # every z good (common case):
        if not any(map(_R_reason, set(map(tuple, R.reshape(M, -1).tolist())))):  # each distinct R once
            return None
    seen: dict[tuple, str] = {}
    reasons = []
    for z, r in zip(Z.tolist(), R.reshape(M, -1).tolist()):
        key = tuple(r)
        rr = seen.get(key)
        if rr is None:
            rr = seen[key] = _R_reason(r)
        if not math.isfinite(sum(z)) and not all(map(math.isfinite, z)):
            reasons.append("non_finite")
        elif rr:
            reasons.append(rr)
        elif max(map(abs, z)) > MAX_ABS_Z:
            reasons.append("bad_value")
        else:
            reasons.append("")
    if not any(reasons):
        return None
    return np.array(reasons, dtype=object)


def prepare_detections(dets: list, sensor: tuple, sensor_cov: np.ndarray | None, counts) -> list[Group]:
    """Validate the ``common.messages.Detection`` list of one Measurement and stack it into groups.

    Bad detections are dropped and counted in ``counts`` (a Counter) by reason: unknown_kind, wrong_type,
    bad_shape, non_finite, not_spd (R not symmetric positive definite), bad_value (|z| > MAX_ABS_Z or R
    eigenvalues outside [MIN_R_EIG, MAX_R_EIG]). Returns non-entity groups (one per kind) followed by one
    group per known-entity detection.
    """
    by_kind: dict[str, list] = {}
    ndarray = np.ndarray
    for det in dets:
        kind = getattr(det, "kind", None)
        model = MODELS.get(kind)
        if model is None:
            counts["unknown_kind"] += 1
            continue
        z, R = getattr(det, "z", None), getattr(det, "R", None)
        if not (isinstance(z, ndarray) and isinstance(R, ndarray)):
            try:
                z, R = np.asarray(z, dtype=float), np.asarray(R, dtype=float)
            except (TypeError, ValueError):
                counts["wrong_type"] += 1
                continue
        d = model.dim
        if z.shape != (d,) or R.shape != (d, d):
            counts["bad_shape"] += 1
            continue
        if z.dtype.kind not in "fiu" or R.dtype.kind not in "fiu":
            counts["wrong_type"] += 1
            continue
        ds = by_kind.get(kind)
        if ds is None:
            by_kind[kind] = [det]
        else:
            ds.append(det)
    groups: list[Group] = []
    entity_groups: list[Group] = []
    for kind, ds in by_kind.items():
        dim = MODELS[kind].dim
        Z = np.concatenate([d.z for d in ds], dtype=float).reshape(len(ds), dim)  # shapes checked above
        R = np.concatenate([d.R for d in ds], dtype=float).reshape(len(ds), dim, dim)
        reason = _bad_rows(Z, R)
        if reason is not None:
            good = reason == ""
            for r in reason[~good]:
                counts[r] += 1
            if not good.any():
                continue
            ds = [d for d, g in zip(ds, good) if g]
            Z, R = Z[good], R[good]
        kind2, Z, R = MODELS[kind].prepare(Z, R, sensor, sensor_cov)
        attrs = [d.attrs if isinstance(d.attrs, dict) else {} for d in ds]
        ent = [e if isinstance(e, str) and e else None for e in (getattr(d, "entity", None) for d in ds)]
        if not any(ent):
            groups.append(Group(kind2, Z, R, attrs, sensor))
            continue
        plain = [j for j, e in enumerate(ent) if e is None]
        if len(plain) == len(ds):
            groups.append(Group(kind2, Z, R, attrs, sensor))
        else:
            if plain:
                groups.append(Group(kind2, Z[plain], R[plain], [attrs[j] for j in plain], sensor))
            for j, e in enumerate(ent):
                if e is not None:
                    entity_groups.append(Group(kind2, Z[j : j + 1], R[j : j + 1], [attrs[j]], sensor, e))
    merged: dict[str, Group] = {}
    for g in groups:  # relpos and position both end up as "position": one association per kind
        if g.kind in merged:
            o = merged[g.kind]
            merged[g.kind] = Group(g.kind, np.concatenate([o.Z, g.Z]), np.concatenate([o.R, g.R]),
                                   o.attrs + g.attrs, sensor)
        else:
            merged[g.kind] = g
    return list(merged.values()) + entity_groups


def prepare_sensor(meas) -> tuple[tuple[float, float, float], np.ndarray | None]:
    """Validate the sensor pose (and 3x3 PSD covariance) of a Measurement. Raises :class:`Rejected`."""
    s = meas.sensor
    try:
        pose = (float(s.x_m), float(s.y_m), float(s.heading_rad))
    except (TypeError, ValueError, AttributeError):
        raise Rejected("wrong_type", "sensor", "pose not numeric") from None
    if not all(math.isfinite(v) for v in pose):
        raise Rejected("non_finite", "sensor")
    if max(abs(pose[0]), abs(pose[1])) > MAX_ABS_Z or abs(pose[2]) > 1e3:
        raise Rejected("bad_value", "sensor", f"pose beyond {MAX_ABS_Z:g} m (or heading beyond 1e3 rad)")
    cov = None
    if meas.sensor_cov is not None:
        try:
            cov = np.asarray(meas.sensor_cov, dtype=float)
        except (TypeError, ValueError):
            raise Rejected("wrong_type", "sensor_cov") from None
        if cov.shape != (3, 3):
            raise Rejected("bad_shape", "sensor_cov", f"shape {cov.shape} != (3, 3)")
        if not np.isfinite(cov).all():
            raise Rejected("non_finite", "sensor_cov")
        if np.abs(cov).max() > MAX_R_EIG:
            raise Rejected("bad_value", "sensor_cov", f"entries beyond {MAX_R_EIG:g}")
        if not np.allclose(cov, cov.T, rtol=1e-9, atol=1e-12) or np.linalg.eigvalsh(cov)[0] < -1e-12:
            raise Rejected("not_spd", "sensor_cov", "not symmetric positive semi-definite")
    return pose, cov
