"""Track maintenance after each scan: M-of-N confirmation, coasting, deletion (time, clutter quality,
covariance), track continuation (re-acquisition of a lost track's id) and the periodic duplicate-track merge.
Pure functions of the tracker state.

002 Sec. 5 (track management of the fused tracks).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from fusion_server.coverage import could_see
from fusion_server.track_state import LostTrack, Scan, TrackerState, TrackMeta
from fusion_server.tracker_config import TrackerConfig


def maintain(cfg: TrackerConfig, st: TrackerState, scan: Scan, updated: set, prior_id=None) -> None:
    """Confirmation, coasting and deletion.

    Tentative: M-of-N over the scans that carried detections and *could have seen the track*: a scan
    that updated it is a hit; one that did not is a miss only when its sensor's coverage
    (``scan.cover``, :mod:`fusion_server.coverage`) holds the track's predicted position (no coverage:
    the whole site; ``audible``: never a miss), otherwise the scan does not count for that track (each
    sensor is assumed to report all it sees in one Measurement; a sensor reporting one object per
    message would starve tentative tracks); deleted after N such scans without M hits, or
    ``tentative_delete_after_s`` without update. Established: coasting after
    ``coast_after_s`` without update, deleted after ``delete_after_s``, or when fewer than
    ``quality_min_updates`` (k) updates fell in the last ``quality_window_s`` although at least k scans that
    could have seen it (same coverage rule) did (tracks kept alive by clutter; a target seen only by a
    slow sensor, e.g. a camera at 2 frames/s, is not one of them).

    A tentative track confirmed in this scan may instead continue a recently lost one (:func:`reacquire`);
    otherwise ``prior_id(meta)`` (the tracker core's id registry) may give it the id an earlier arrival order
    gave the same target (:meth:`fusion_server.tracker.TrackerCore.prior_id`).
    """
    t = scan.t
    mask_c = (1 << cfg.confirm_n) - 1
    kq = cfg.quality_min_updates
    keep = []
    var = (st.P[:, 0, 0] + st.P[:, 1, 1]).tolist()  # var(x) + var(y) per row
    vmax = cfg.max_position_var_m2
    opportunity = bool(scan.groups)
    cover = scan.cover
    whole_site = cover is None
    xy = None  # predicted (or updated) positions, only when a sector has to be evaluated
    if kq > 0 and opportunity and whole_site:  # an opportunity for every track: kept once, not per track
        st.site_opps = (st.site_opps + (t,))[-kq:]
    confirm_m, confirm_n = cfg.confirm_m, cfg.confirm_n
    t_del, t_coast, t_tent, t_ent = cfg.delete_after_s, cfg.coast_after_s, cfg.tentative_delete_after_s, cfg.entity_delete_after_s
    wq = cfg.quality_window_s
    confirmed: list[int] = []  # rows confirmed in this scan
    w_re = cfg.reacquire_window_s
    if st.lost and t - st.lost[0].t_lost > w_re:
        st.lost = tuple(lt for lt in st.lost if t - lt.t_lost <= w_re)
    for row, m in enumerate(st.meta):
        status = m.status
        if m.entity is not None:
            dead = t - m.t_last > t_ent
        elif status == "tentative":
            if opportunity and m.t_start < t:
                hit = row in updated
                if not (hit or whole_site):  # a miss only from a sensor that could have seen it
                    if xy is None:
                        xy = st.X[:, 0:2].tolist()
                    counts = could_see(cover, *xy[row])
                else:
                    counts = True
                if counts:
                    m.hits = ((m.hits << 1) | hit) & mask_c
                    m.n_opp += 1
                    if kq > 0 and not whole_site:
                        m.opps = (m.opps + (t,))[-kq:]
            if m.hits.bit_count() >= confirm_m:
                m.status = "confirmed"
                st.changed.add(m.id)
                confirmed.append(row)  # event (or re-acquisition) once this scan's losses are known
            dead = (m.n_opp >= confirm_n and m.status == "tentative") or t - m.t_last > t_tent
        else:
            if kq > 0 and opportunity and not whole_site:
                if row in updated:
                    m.opps = (m.opps + (t,))[-kq:]
                else:
                    if xy is None:
                        xy = st.X[:, 0:2].tolist()
                    if could_see(cover, *xy[row]):
                        m.opps = (m.opps + (t,))[-kq:]
            age = t - m.t_last
            dead = age > t_del
            if not dead and kq > 0 and len(m.recent) >= kq and t - m.recent[0] > wq:
                # clutter-fed: the k-th last update is older than the window, the k-th last opportunity is not
                # (opportunities before its birth never matter here: it had k updates since, so they are older)
                opps = sorted(m.opps + st.site_opps) if m.opps else st.site_opps
                dead = len(opps) >= kq and t - opps[-kq] <= wq
            if not dead:
                new_status = "coasting" if age > t_coast else "confirmed"
                if new_status != status:
                    m.status = new_status
                    st.changed.add(m.id)
        if not dead and var[row] > vmax:
            dead = True
        if dead:
            st.deleted.append((m, st.X[row].copy(), st.P[row].copy(), t))
            if m.status != "tentative" or m.entity is not None:
                st.log.append(("track_lost", m.id, t, f"track {m.id} lost"))
                if m.entity is None and w_re > 0:
                    st.lost = (st.lost + (_lost_record(m, st.X[row], t),))[-_MAX_LOST:]
        else:
            keep.append(row)
    for row in confirmed:
        m = st.meta[row]
        if m.status == "confirmed" and row in keep:  # (not deleted in the same scan)
            stale = _stale_candidates(cfg, st, row, keep, t) if w_re > 0 else {}
            lt = reacquire(cfg, st, row, t, st.lost + tuple(stale)) if (st.lost or stale) else None
            if lt is not None and lt in stale:  # it continues a live track that stopped being updated
                keep.remove(stale[lt])
            if lt is None:
                pid = prior_id(m) if prior_id is not None else None
                if pid is not None and all(o.id != pid for o in st.meta):
                    st.changed.discard(m.id)
                    m.id = pid
                    st.changed.add(pid)
                st.log.append(("track_confirmed", m.id, t, f"track {m.id} confirmed"))
    if len(keep) != len(st.meta):
        st.keep_rows(np.array(keep, dtype=int))


_MAX_LOST = 64  # lost tracks kept for continuation at most (oldest forgotten first)


def _lost_record(m: TrackMeta, x: np.ndarray, t: float) -> LostTrack:
    """The continuation record of an established track deleted at ``t`` with state ``x`` (4,) predicted to ``t``.
    Its position at its last update is taken back along the velocity (exact for the CV prediction; with the
    IMM the stopped model moved it less, by at most |v| (t - t_last): within ``reacquire_margin_m`` for a
    walker deleted by the quality rule, and the reachability test stays conservative)."""
    a = t - m.t_last
    x0, y0, vx, vy = (float(v) for v in x[:4])
    return LostTrack(m.id, t, m.t_last, x0 - vx * a, y0 - vy * a, m.t_start, m.n_updates, m.sources, m.kinds,
                     m.colours, m.n_colours, m.speakers)


def _stale_candidates(cfg: TrackerConfig, st: TrackerState, row: int, keep: list, t: float) -> dict:
    """Continuation records of the live established intruder tracks that the new track of ``row`` may continue:
    not updated since that track was born (so the two never saw the same time), for at most
    ``reacquire_window_s``. A person who turns round faster than the motion model allows (measured: a
    150-degree turn at 1.3 m/s, two frames without a detection) is picked up by a new track while the old one
    coasts on along the old heading; without this the old id stayed on the map, wrong, until its deletion.
    Returns ``{LostTrack: row}``."""
    m = st.meta[row]
    out = {}
    for r2 in keep:
        o = st.meta[r2]
        if (r2 == row or o.entity is not None or o.status == "tentative" or o.t_last > m.t_start
                or t - o.t_last > cfg.reacquire_window_s):
            continue
        out[_lost_record(o, st.X[r2], t)] = r2
    return out


def colour_distance(a: tuple, b: tuple) -> float:
    """Mean RGB distance (0..441) between two tracks' three principal colours under the best pairing of slots
    (the vision agent sorts colours by pixel share, which swaps when two shares are close)."""
    best = math.inf
    for perm in itertools.permutations(range(len(b))):
        d = sum(math.dist(a[i], b[j]) for i, j in enumerate(perm)) / len(a)
        best = min(best, d)
    return best


def reacquire(cfg: TrackerConfig, st: TrackerState, row: int, t: float,
              candidates: tuple | None = None) -> LostTrack | None:
    """Track continuation ("track segment association", Bar-Shalom, Willett & Tian, *Tracking and Data
    Fusion* 2011, ch. 9; Stone Soup's track stitching): the intruder track of ``row``, just confirmed at ``t``,
    continues a lost one when

    - the lost track was established and deleted without merge at most ``reacquire_window_s`` ago,
    - the two segments do not overlap in time (the new track was born at or after the lost track's last update:
      two people observed at the same time are never joined),
    - the new position is reachable from the lost track's last one: distance <= ``reacquire_max_speed_mps`` x
      (t - its last update) + ``reacquire_margin_m``,
    - their colours (when both have some) do not contradict: :func:`colour_distance` <= ``reacquire_max_colour_distance``.

    ``candidates``: the records to consider (default ``st.lost``; :func:`maintain` adds live tracks that stopped
    being updated, :func:`_stale_candidates`, whose row it then removes). Of several candidates the one with the
    smallest distance / reach wins (ties: the later loss, then the lower id). The track then takes the lost track's id, birth time, update count, sources, kinds, colours (means
    weighted by their counts) and speaker evidence; the lost record is consumed and a ``track_reacquired``
    event replaces ``track_confirmed``. The provisional id simply leaves the state (the owner publishes it as
    deleted). Returns the record used, or None. Everything read and written lives in ``st``: exact under re-runs.
    """
    m = st.meta[row]
    if m.entity is not None:
        return None
    x, y = float(st.X[row, 0]), float(st.X[row, 1])
    best = None
    for lt in (st.lost if candidates is None else candidates):
        if m.t_start < lt.t_last or t - lt.t_lost > cfg.reacquire_window_s:
            continue
        gap = t - lt.t_last
        reach = cfg.reacquire_max_speed_mps * gap + cfg.reacquire_margin_m
        d = math.hypot(x - lt.x_m, y - lt.y_m)
        if d > reach:
            continue
        if m.colours is not None and lt.colours is not None and len(m.colours) == len(lt.colours):
            if colour_distance(lt.colours, m.colours) > cfg.reacquire_max_colour_distance:
                continue
        key = (d / reach if reach > 0 else 0.0, -lt.t_lost, lt.id)
        if best is None or key < best[0]:
            best = (key, lt, d)
    if best is None:
        return None
    _, lt, d = best
    st.lost = tuple(r for r in st.lost if r is not lt)
    old = m.id
    st.changed.discard(old)
    m.id = lt.id
    m.t_start = lt.t_start
    m.n_updates += lt.n_updates
    m.sources = m.sources | lt.sources
    m.kinds = m.kinds | lt.kinds
    if lt.colours is not None:
        if m.colours is None:
            m.colours, m.n_colours = lt.colours, lt.n_colours
        else:
            n = m.n_colours + lt.n_colours
            wa, wb = lt.n_colours / n, m.n_colours / n
            m.colours = tuple(tuple(wa * u + wb * v for u, v in zip(ca, cb)) for ca, cb in zip(lt.colours, m.colours))
            m.n_colours = n
    if lt.speakers:
        d_sp = {s[0]: s[1:] for s in m.speakers}
        for label, best_s, n_s, tot in lt.speakers:
            b0, n0, t0 = d_sp.get(label, (-math.inf, 0, 0.0))
            d_sp[label] = (max(b0, best_s), n0 + n_s, t0 + tot)
        m.speakers = tuple(sorted((k, *v) for k, v in d_sp.items()))
    st.changed.add(m.id)
    st.log.append(("track_reacquired", m.id, t,
                   f"track {m.id} reacquired after {t - lt.t_last:.1f} s, {d:.1f} m away (was tentative {old})"))
    return lt


def merge_duplicates(st: TrackerState, gamma_merge: float) -> None:
    """Delete the younger of two established intruder tracks that estimate the same target: position
    and velocity difference inside the ``merge_probability`` chi-square gate of their summed covariance
    (4 dof; the estimates' correlation is ignored, which makes the test stricter)."""
    idx = [i for i, m in enumerate(st.meta) if m.entity is None and m.status != "tentative"]
    if len(idx) < 2:
        return
    xy = st.X[:, 0:2].tolist()
    vxy = st.P[:, (0, 1), (0, 1)].tolist()  # (var x, var y) per row
    # Cheap prefilters in plain floats: L1 distance < 3 m, and a necessary condition of the test,
    # D_i^2 <= d^2 S_ii for each component (Cauchy-Schwarz; 1 % margin so rounding never drops a pair).
    g = 1.01 * gamma_merge
    pairs = []
    for k, a in enumerate(idx):
        (xa, ya), (va, wa) = xy[a], vxy[a]
        for b in idx[k + 1 :]:
            dx, dy = xy[b][0] - xa, xy[b][1] - ya
            if abs(dx) + abs(dy) < 3.0 and dx * dx <= g * (va + vxy[b][0]) and dy * dy <= g * (wa + vxy[b][1]):
                pairs.append((a, b))
    if not pairs:
        return
    i0, i1 = np.array(pairs).T
    D = st.X[i1] - st.X[i0]  # (pairs, 4)
    S = st.P[i0] + st.P[i1]
    d2 = np.einsum("ki,ki->k", D, np.linalg.solve(S, D[..., None])[..., 0])
    close = np.flatnonzero(d2 < gamma_merge)
    if not len(close):
        return
    drop = set()
    for k in close.tolist():
        a, b = st.meta[pairs[k][0]], st.meta[pairs[k][1]]
        if a.id in drop or b.id in drop:
            continue
        younger = b if (b.t_start, b.id) > (a.t_start, a.id) else a
        older = a if younger is b else b
        older.sources = older.sources | younger.sources
        drop.add(younger.id)
    keep = []
    for row, m in enumerate(st.meta):
        if m.id in drop:
            st.deleted.append((m, st.X[row].copy(), st.P[row].copy(), st.t))
            st.log.append(("track_lost", m.id, st.t, f"track {m.id} merged into a duplicate"))
        else:
            keep.append(row)
    st.keep_rows(np.array(keep, dtype=int))
