"""Scoring tracks against ground truth: GOSPA, RMSE per truth object, track switches, false/missed
track-seconds, average NEES.

GOSPA (Rahmathullah, Garcia-Fernandez, Svensson 2017) with alpha = 2, position only, per truth time::

    d = ( min_assign sum_{assigned} d(x, y)^p  +  c^p / 2 (#missed + #false) )^(1/p),   d(x, y) < c

reported as the mean over truth times. A track's position at a truth time ``T`` is its latest published
state with ``t <= T`` (ties: later in the file wins), predicted to ``T`` with its velocity, if not older than
``max_age_s`` and not deleted since; tentative tracks are not counted.

Track switches are counted as CLEAR-MOT mismatches (Bernardin & Stiefelhagen 2008): a truth-track
correspondence of the previous time is kept while their distance stays below ``c``; the rest is assigned
optimally; a truth object matched to a different track id than its last one is a switch. (The per-time
optimal GOSPA assignment alone would count a "switch" whenever two correct tracks pass within noise of
each other.) RMSE and NEES use the GOSPA assignment. NEES is position-only (2 dof) with ``P``
propagated by F over the age, plus the CV process noise ``q a^3 / 3`` per axis when ``q_m2ps3`` is given
(neglected otherwise).

NEES consistency (:func:`nees_interval_over_runs`): the samples along one run are correlated in time (a
track's error persists over many truth times), so the chi-square interval of the mean of all samples
treated as independent is far too narrow. The per-run averages of independent seeded runs are independent;
their spread gives the 95 % acceptance interval of the overall mean around the expected ``dof``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from scipy.optimize import linear_sum_assignment

from common.messages import GroundTruth, Track


def gospa(X: np.ndarray, Y: np.ndarray, c: float = 2.0, p: float = 2.0) -> dict:
    """GOSPA (alpha = 2) between truth points X (n, 2) and estimates Y (m, 2), metres.

    Returns dict: distance, localisation (sum d^p of assigned), missed, false (counts), pairs [(i, j)].
    """
    n, m = len(X), len(Y)
    pairs: list[tuple[int, int]] = []
    loc = 0.0
    if n and m:
        D = np.linalg.norm(X[:, None, :] - Y[None, :, :], axis=2)
        cost = np.minimum(D, c) ** p
        ri, ci = linear_sum_assignment(cost)
        for i, j in zip(ri.tolist(), ci.tolist()):
            if D[i, j] < c:
                pairs.append((i, j))
                loc += D[i, j] ** p
    missed, false = n - len(pairs), m - len(pairs)
    dist = (loc + c**p / 2.0 * (missed + false)) ** (1.0 / p)
    return {"distance": dist, "localisation": loc, "missed": missed, "false": false, "pairs": pairs}


def nees_interval_over_runs(run_means, dof: int = 2, level: float = 0.95) -> dict:
    """Consistency of the average NEES over independent runs (e.g. seeds).

    run_means: per-run average NEES (R,), R >= 2. Returns dict: mean (of the run averages), lo, hi (the
    ``level`` acceptance interval ``dof +- t_{R-1} s / sqrt(R)`` of the mean under "E[NEES] = dof", with s
    the between-run standard deviation: a one-sample t test), inside (bool), runs, se.
    """
    from scipy.stats import t as student_t

    v = np.asarray(run_means, dtype=float)
    v = v[np.isfinite(v)]
    R = len(v)
    if R < 2:
        return {"mean": float(v.mean()) if R else math.nan, "lo": math.nan, "hi": math.nan, "inside": False,
                "runs": R, "se": math.nan}
    se = float(v.std(ddof=1) / math.sqrt(R))
    h = float(student_t.ppf(0.5 + level / 2.0, R - 1)) * se
    m = float(v.mean())
    return {"mean": m, "lo": dof - h, "hi": dof + h, "inside": bool(dof - h <= m <= dof + h), "runs": R, "se": se}


def _mot_pairs(objs, live, X, Y, c, last_id) -> list[tuple[int, int]]:
    """CLEAR-MOT correspondences: keep last pairs still closer than c, assign the rest optimally."""
    pairs = []
    used_t, used_j = set(), set()
    col = {tr.id: j for j, tr in enumerate(live)}
    for i, o in enumerate(objs):
        j = col.get(last_id.get(o.id))
        if j is not None and j not in used_j and np.linalg.norm(X[i] - Y[j]) < c:
            pairs.append((i, j))
            used_t.add(i)
            used_j.add(j)
    ti = [i for i in range(len(objs)) if i not in used_t]
    tj = [j for j in range(len(live)) if j not in used_j]
    if ti and tj:
        D = np.linalg.norm(X[ti][:, None, :] - Y[tj][None, :, :], axis=2)
        ri, ci = linear_sum_assignment(np.minimum(D, c))
        pairs += [(ti[a], tj[b]) for a, b in zip(ri, ci) if D[a, b] < c]
    return pairs


def score(
    truth: Iterable[GroundTruth], tracks: Iterable[Track], c: float = 2.0, p: float = 2.0,
    max_age_s: float = 1.0, truth_kinds: tuple[str, ...] = ("person",), include_entities: bool = False,
    q_m2ps3: float = 0.0,
) -> dict:
    """Score published tracks against ground truth. Returns a JSON-friendly dict (see module doc).

    Only truth from sources that ever report an object of ``truth_kinds`` is a snapshot of those objects: in a
    live run the robot agent publishes truth of its own pose alone (source ``robot``), which must not read as
    "no intruder here" between the simulator's messages."""
    truth = truth_snapshots(truth, truth_kinds)
    msgs = sorted(enumerate(tracks), key=lambda it: (it[1].t, it[0]))
    latest: dict[int, Track] = {}
    k = 0
    gospas, locs, misses, falses = [], [], [], []
    sq_err: dict[str, list[float]] = {}
    last_id: dict[str, int] = {}
    switches = 0
    nees_vals: list[float] = []
    times = [g.t for g in truth]
    dt_truth = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    for g in truth:
        while k < len(msgs) and msgs[k][1].t <= g.t:
            tr = msgs[k][1]
            k += 1
            if tr.status == "deleted":
                latest.pop(tr.id, None)
            else:
                latest[tr.id] = tr
        objs = [o for o in g.objects if o.kind in truth_kinds]
        X = np.array([[o.x_m, o.y_m] for o in objs]).reshape(-1, 2)
        live = [
            tr for tr in latest.values()
            if tr.status in ("confirmed", "coasting") and g.t - tr.t <= max_age_s
            and (include_entities or tr.entity is None)
        ]
        ages = np.array([g.t - tr.t for tr in live])
        Y = np.array([tr.x[0:2] + a * tr.x[2:4] for tr, a in zip(live, ages)]).reshape(-1, 2)
        r = gospa(X, Y, c, p)
        gospas.append(r["distance"])
        locs.append(r["localisation"])
        misses.append(r["missed"])
        falses.append(r["false"])
        for i, j in _mot_pairs(objs, live, X, Y, c, last_id):
            oid, tid = objs[i].id, live[j].id
            if oid in last_id and last_id[oid] != tid:
                switches += 1
            last_id[oid] = tid
        for i, j in r["pairs"]:
            oid, tr = objs[i].id, live[j]
            e = X[i] - Y[j]
            sq_err.setdefault(oid, []).append(float(e @ e))
            a = ages[j]
            Pp = tr.P[0:2, 0:2] + a * (tr.P[0:2, 2:4] + tr.P[2:4, 0:2]) + a * a * tr.P[2:4, 2:4]
            if q_m2ps3:
                Pp = Pp + np.eye(2) * (q_m2ps3 * a**3 / 3.0)  # position block of Q(a), CV model
            try:
                nees_vals.append(float(e @ np.linalg.solve(Pp, e)))
            except np.linalg.LinAlgError:
                pass
    return {
        "c_m": c, "p": p, "alpha": 2, "n_times": len(truth),
        "gospa_mean_m": float(np.mean(gospas)) if gospas else math.nan,
        "gospa_localisation_mean_m2": float(np.mean(locs)) if locs else math.nan,
        "gospa_missed_mean": float(np.mean(misses)) if misses else math.nan,
        "gospa_false_mean": float(np.mean(falses)) if falses else math.nan,
        "rmse_m": {oid: math.sqrt(float(np.mean(v))) for oid, v in sorted(sq_err.items())},
        "track_switches": switches,
        "missed_track_s": float(np.sum(misses) * dt_truth),
        "false_track_s": float(np.sum(falses) * dt_truth),
        "nees_mean": float(np.mean(nees_vals)) if nees_vals else math.nan,
        "nees_dof": 2,
        "nees_count": len(nees_vals),
    }


def format_table(res: dict) -> str:
    """Human-readable summary of :func:`score`."""
    lines = [
        f"GOSPA mean (c={res['c_m']:g} m, p={res['p']:g}, alpha=2): {res['gospa_mean_m']:.3f} m over {res['n_times']} times",
        f"  localisation {res['gospa_localisation_mean_m2']:.3f} m^2, missed {res['gospa_missed_mean']:.2f}, "
        f"false {res['gospa_false_mean']:.2f} (per time)",
        f"track switches: {res['track_switches']}",
        f"missed track-seconds: {res['missed_track_s']:.1f}   false track-seconds: {res['false_track_s']:.1f}",
        f"average NEES (position, 2 dof): {res['nees_mean']:.2f} over {res['nees_count']} samples",
        "RMSE per truth object (m):",
    ]
    lines += [f"  {oid:>10s}  {v:.3f}" for oid, v in res["rmse_m"].items()]
    return "\n".join(lines)


def score_files(truth_jsonl: str, tracks_jsonl: str, **kw) -> dict:
    """:func:`score` of a GroundTruth JSON Lines file against a Track JSON Lines file (other message types
    and bad lines in either file are skipped)."""
    from common.codec import read_jsonl

    truth = [m for m in read_jsonl(truth_jsonl, strict=False) if isinstance(m, GroundTruth)]
    tracks = [m for m in read_jsonl(tracks_jsonl, strict=False) if isinstance(m, Track)]
    return score(truth, tracks, **kw)


def one_line(res: dict) -> str:
    """One-line summary of :func:`score`."""
    rm = list(res["rmse_m"].values())
    return (
        f"GOSPA {res['gospa_mean_m']:.3f} m | RMSE {np.mean(rm) if rm else math.nan:.3f} m | "
        f"switches {res['track_switches']} | missed {res['missed_track_s']:.1f} s | "
        f"false {res['false_track_s']:.1f} s | NEES {res['nees_mean']:.2f}"
    )


def truth_snapshots(truth: Iterable[GroundTruth], truth_kinds: tuple[str, ...] = ("person",)) -> list[GroundTruth]:
    """The truth messages, in time order, of the sources that ever report an object of ``truth_kinds``."""
    truth = list(truth)
    sources = {g.source for g in truth if any(o.kind in truth_kinds for o in g.objects)}
    return sorted((g for g in truth if g.source in sources), key=lambda g: g.t)


def first_confirmations(truth: Iterable[GroundTruth], tracks: Iterable[Track], gate_m: float = 1.0,
                        truth_kinds: tuple[str, ...] = ("person",)) -> dict[str, dict]:
    """Per truth object: when it first appeared, when a confirmed intruder track within ``gate_m`` of it was
    first *seen* (``attrs["rx_t"]`` of a recorded track, else its ``t``), and the ids of the confirmed tracks
    that followed it (a confirmed or coasting track is attributed to the nearest object within ``gate_m`` of it
    at the track's time).

    Returns ``{object_id: {"appeared_t": s, "confirmed_t": s or None, "delay_s": s or inf, "track_ids": [...]}}``.
    """
    truth = truth_snapshots(truth, truth_kinds)
    ts = np.array([g.t for g in truth])
    out: dict[str, dict] = {}
    for g in truth:
        for o in g.objects:
            if o.kind in truth_kinds and o.id not in out:
                out[o.id] = {"appeared_t": g.t, "confirmed_t": None, "delay_s": math.inf, "track_ids": set()}
    if not len(ts):
        return out
    for tr in sorted(tracks, key=lambda t: t.attrs.get("rx_t", t.t)):
        if tr.entity is not None or tr.status not in ("confirmed", "coasting"):
            continue
        i = int(np.clip(np.searchsorted(ts, tr.t), 1, len(ts) - 1)) if len(ts) > 1 else 0
        g = truth[i - 1] if len(ts) > 1 and abs(ts[i - 1] - tr.t) < abs(ts[i] - tr.t) else truth[i]
        objs = [o for o in g.objects if o.kind in truth_kinds]
        if not objs:
            continue
        d = [math.hypot(o.x_m - tr.x[0], o.y_m - tr.x[1]) for o in objs]
        k = int(np.argmin(d))
        if d[k] > gate_m:
            continue
        rec = out[objs[k].id]
        rec["track_ids"].add(tr.id)
        if tr.status == "confirmed" and rec["confirmed_t"] is None:
            rec["confirmed_t"] = float(tr.attrs.get("rx_t", tr.t))
            rec["delay_s"] = rec["confirmed_t"] - rec["appeared_t"]
    for rec in out.values():
        rec["track_ids"] = sorted(rec["track_ids"])
    return out
