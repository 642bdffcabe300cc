"""Consistency of the published fixes against a truth file: bearing error, claimed sigma, NEES
(``dps acoustic check``, issue 21 item 2). A user runs it on their own recordings to see whether the
covariances the fusion server trusts are honest.

Truth file: JSON Lines, one sound event per line,
    {"t_s": 1.20, "t1_s": 2.05, "x_m": 3.1, "y_m": 0.4}      site frame (m), like the array's pose
    {"t_s": 1.20, "t1_s": 2.05, "bearing_deg": 37.0}        sensor frame (deg CCW from the heading)
``t_s`` / ``t1_s``: start and end of the sound (s, the WAV's time axis plus ``--t0``); ``t1_s`` may be
left out (the event then lasts until the next one's start). Other keys are ignored, so the simulator's
``<array_id>_events.jsonl`` (``dps sim render``) is a truth file as it is.

NEES (normalised estimation error squared, Bar-Shalom): e' R^-1 e, chi-square with the fix's degrees of
freedom when R is honest: mean NEES per dof ~ 1, 95 % of 1-dof fixes below 3.84. A 'bearing' fix: e is
the bearing error (1 dof); a 'position' fix: the position error in the site frame (2 dof). A fix that
states a front-back ambiguity (linear arrays) is scored against the nearer of its two hypotheses.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.acoustic.array import ArrayConfig, site_to_sensor


@dataclass
class TruthEvent:
    t0_s: float
    t1_s: float
    xy_m: np.ndarray | None  # site frame
    bearing_rad: float | None  # sensor frame


def load_truth(path: str | Path, array: ArrayConfig) -> list[TruthEvent]:
    """Read a truth file (module docstring). Bad lines raise ValueError naming the line and field."""
    rows = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{n}: not JSON ({exc})") from exc
        if not isinstance(d, dict) or not isinstance(d.get("t_s"), (int, float)):
            raise ValueError(f"{path}:{n}: t_s: a number is required")
        if "x_m" in d and "y_m" in d:
            xy, b = np.array([float(d["x_m"]), float(d["y_m"])]), None
        elif "bearing_deg" in d:
            xy, b = None, float(np.deg2rad(float(d["bearing_deg"])))
        else:
            raise ValueError(f"{path}:{n}: x_m/y_m or bearing_deg: one of them is required")
        t1 = d.get("t1_s")
        rows.append((float(d["t_s"]), None if t1 is None else float(t1), xy, b))
    rows.sort(key=lambda r: r[0])
    out = []
    for k, (t0, t1, xy, b) in enumerate(rows):
        if t1 is None:
            t1 = rows[k + 1][0] if k + 1 < len(rows) else np.inf
        out.append(TruthEvent(t0, t1, xy, b))
    return out


def match(t_s: float, truth: list[TruthEvent], slack_s: float = 0.1) -> TruthEvent | None:
    """The event sounding at t_s (within slack_s of its span); the latest started if several."""
    best = None
    for e in truth:
        if e.t0_s - slack_s <= t_s <= e.t1_s + slack_s:
            best = e
    return best


def _wrap(a: float) -> float:
    return float(np.angle(np.exp(1j * a)))


def score_fix(meas, truth: TruthEvent, array: ArrayConfig) -> dict:
    """Error, claimed sigma and NEES of one Measurement's detection against its truth event."""
    det = meas.detections[0]
    z, R = np.asarray(det.z, dtype=np.float64), np.atleast_2d(np.asarray(det.R, dtype=np.float64))
    if det.kind == "bearing":
        b = float(z[0])
    else:
        q = site_to_sensor(z, array)
        b = float(np.arctan2(q[1], q[0]))
    tb = truth.bearing_rad
    if tb is None:
        q = site_to_sensor(truth.xy_m, array)
        tb = float(np.arctan2(q[1], q[0]))
    err = _wrap(b - tb)
    mirror = det.attrs.get("mirror_bearing_rad") if det.attrs.get("front_back_ambiguous") else None
    if mirror is not None and abs(_wrap(float(mirror) - tb)) < abs(err):
        err = _wrap(float(mirror) - tb)
    sigma = float(det.attrs.get("bearing_std_rad", np.sqrt(R[0, 0]) if det.kind == "bearing" else np.nan))
    if det.kind == "bearing" or truth.xy_m is None:
        var = R[0, 0] if det.kind == "bearing" else sigma**2
        nees, dof = err**2 / var, 1
    else:
        e = z - truth.xy_m
        nees, dof = float(e @ np.linalg.solve(R, e)), 2
    return {"t_s": float(meas.t), "kind": det.kind, "bearing_deg": float(np.rad2deg(b)),
            "truth_deg": float(np.rad2deg(tb)), "err_deg": float(np.rad2deg(err)),
            "sigma_deg": float(np.rad2deg(sigma)), "nees": float(nees), "dof": dof}


def summary(rows: list[dict]) -> dict:
    """Median/mean |bearing error|, median claimed sigma, mean NEES per dof, share inside the 95 % gate."""
    if not rows:
        return {"fixes": 0}
    from scipy.stats import chi2

    err = np.abs([r["err_deg"] for r in rows])
    nees = np.array([r["nees"] for r in rows])
    dof = np.array([r["dof"] for r in rows])
    return {"fixes": len(rows), "median_err_deg": float(np.median(err)), "mean_err_deg": float(err.mean()),
            "median_sigma_deg": float(np.median([r["sigma_deg"] for r in rows])),
            "nees_per_dof": float(nees.sum() / dof.sum()),
            "inside_95": float(np.mean(nees <= chi2.ppf(0.95, dof)))}
