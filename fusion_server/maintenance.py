"""Track maintenance after each scan: M-of-N confirmation, coasting, deletion (time, clutter quality,
covariance) and the periodic duplicate-track merge. Pure functions of the tracker state.

002 Sec. 5 (track management of the fused tracks).
"""

from __future__ import annotations

import numpy as np

from fusion_server.coverage import could_see
from fusion_server.track_state import Scan, TrackerState
from fusion_server.tracker_config import TrackerConfig


def maintain(cfg: TrackerConfig, st: TrackerState, scan: Scan, updated: set) -> None:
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
                st.log.append(("track_confirmed", m.id, t, f"track {m.id} confirmed"))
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
        else:
            keep.append(row)
    if len(keep) != len(st.meta):
        st.keep_rows(np.array(keep, dtype=int))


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
