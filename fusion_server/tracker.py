"""Multi-target tracker: chi-square gating, GNN assignment, M-of-N initiation, coasting, deletion.

One *scan* (all detections of one Measurement) is one step. All tracks share the tracker clock: every scan
first predicts every track to the scan time (CV with continuous white-noise acceleration, so stepping is
consistent; or, with ``motion: imm``, the CV + near-constant-position IMM of :mod:`fusion_server.imm`),
then per detection kind: gate (chi-square, 99 %), assign (global nearest neighbour,
``scipy.optimize.linear_sum_assignment`` on ``d^2 + ln det S``), update (Joseph form), initiate from what is
left. Out-of-order scans are handled by :class:`fusion_server.oosm.ReorderingWindow` around the whole tracker
state, so late data inside the window gives exactly the in-order result (association decisions included).

Known entities (``Detection.entity``, e.g. the robot) update a track keyed by the entity, never an
intruder track. Bearing-only detections update existing tracks; a new track is started from two bearings
of *different* sensors (positions >= ``min_baseline_m`` apart, rays crossing at >= ``min_crossing_deg``,
both within ``bearing_pair_window_s``), at the triangulated point with its covariance. A lone bearing that
pairs with nothing waits in a small pool. Ghost intersections with several targets and only two bearing
sensors are the geometry's ambiguity and are not resolved here.

002 Sec. 5 (tracks of heterogeneous Gaussian measurements, reordered by time stamp).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from fusion_server import measurement_models as mm
from fusion_server.imm import combine_batch, imm_predict_batch, imm_update_batch, transition_matrix
from fusion_server.kalman import update_batch, update_iterated_batch, update_position_batch
from fusion_server.maintenance import maintain, merge_duplicates
from fusion_server.measurement_models import Group
from fusion_server.motion import cv_F, cv_Q, ncp_F, ncp_Q
from fusion_server.track_state import Scan, TrackerState, TrackMeta, accumulate
from fusion_server.tracker_config import TrackerConfig
from fusion_server.triangulation import Pending, triangulate, triangulation_cov

_BIG = 1e9  # cost of a pair outside the gate
_TENTATIVE = 1e4  # extra cost of giving a detection to a tentative track (>> |d^2 + ln det S|)

__all__ = ["Scan", "TrackMeta", "TrackerCore", "TrackerState"]


class TrackerCore:
    """The scan step: ``step(state, scan)`` mutates ``state``.

    Track ids come from a registry keyed by the detection that gave birth to the track (scan key, kind,
    index; or the entity name), kept *outside* the checkpointed state: a track re-born identically in a
    re-run keeps its id, a different birth never reuses an id. (So ids are labels of births: the same
    tracks under two arrival orders may carry different numbers; their states are identical.)

    Across restarts (the live server, :mod:`fusion_server.snapshot`): ``reserve_ids(next_id) -> limit`` is
    called before an id at or above ``id_limit`` is given; it must persist ``limit`` (ids below it may be in
    use) before returning, so a restarted server starts above every id given before, snapshot or not.
    """

    def __init__(self, cfg: TrackerConfig):
        self.cfg = cfg
        self._ids: dict[tuple, int] = {}
        self._next_id = 1
        self.id_limit = math.inf  # ids at or above need reserve_ids first (inf: no reservation, offline)
        self.reserve_ids = None
        self.mu0 = None if cfg.motion == "cv" else np.array([1.0 - cfg.imm_stop_mu0, cfg.imm_stop_mu0])
        self.gamma = {k: float(chi2.ppf(cfg.gate_probability, m.dim)) for k, m in mm.MODELS.items()}
        # A detection this close to any track (in its innovation metric) never starts a new track.
        self.gamma_merge = float(chi2.ppf(cfg.merge_probability, 4))
        self.gamma_init = {k: float(chi2.ppf(cfg.init_exclusion_probability, m.dim)) for k, m in mm.MODELS.items()}
        self.gamma_entity = {k: float(chi2.ppf(0.9999, m.dim)) for k, m in mm.MODELS.items()}  # others' entity labels
        self._cv: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # dt -> (F', kron(F, F)', Q)
        self._imm: dict[float, tuple] = {}  # dt -> (Pi, IMM model matrices)

    def _cv_matrices(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F', (F kron F)', Q) of CV over ``dt`` s, cached: a re-run meets the same intervals again.
        With P flattened row-major, vec(F P F') = (F kron F) vec(P): one (N, 16) x (16, 16) product."""
        v = self._cv.get(dt)
        if v is None:
            if len(self._cv) >= 4096:
                self._cv.clear()
            F = cv_F(dt)
            v = self._cv[dt] = (F.T.copy(), np.kron(F, F).T.copy(), cv_Q(dt, self.cfg.q_m2ps3))
        return v

    # ------------------------------------------------------------------------------------------ IMM
    def _imm_matrices(self, dt: float):
        """(Pi, ((F_cv, Q_cv), (F_ncp, Q_ncp))) of the IMM over ``dt`` s, cached like ``_cv_matrices``: the
        re-runs of late measurements (oosm.py) meet the same intervals again."""
        v = self._imm.get(dt)
        if v is None:
            if len(self._imm) >= 4096:
                self._imm.clear()
            cfg = self.cfg
            Pi = transition_matrix(np.array([cfg.imm_cv_sojourn_s, cfg.imm_stop_sojourn_s]), dt)
            models = ((cv_F(dt), cv_Q(dt, cfg.q_m2ps3)),
                      (ncp_F(dt, cfg.imm_tau_s), ncp_Q(dt, cfg.imm_q_pos_m2ps, tau_s=cfg.imm_tau_s)))
            v = self._imm[dt] = (Pi, models)
        return v

    def _imm_predict(self, st: TrackerState, dt: float) -> None:
        Pi, models = self._imm_matrices(dt)
        st.mu, st.Xm, st.Pm = imm_predict_batch(st.mu, st.Xm, st.Pm, Pi, models)
        st.X, st.P = combine_batch(st.mu, st.Xm, st.Pm)

    def _imm_update(self, st: TrackerState, rows: np.ndarray, model, sensor, Z: np.ndarray, R: np.ndarray,
                    n_iter: int = 1) -> None:
        mu, Xm, Pm = imm_update_batch(st.mu[rows], st.Xm[rows], st.Pm[rows], model, sensor, Z, R, n_iter)
        st.mu[rows], st.Xm[rows], st.Pm[rows] = mu, Xm, Pm
        st.X[rows], st.P[rows] = combine_batch(mu, Xm, Pm)

    def track_id(self, birth: tuple) -> int:
        tid = self._ids.get(birth)
        if tid is None:
            if self._next_id >= self.id_limit and self.reserve_ids is not None:
                self.id_limit = self.reserve_ids(self._next_id)
            tid = self._ids[birth] = self._next_id
            self._next_id += 1
        return tid

    @property
    def next_id(self) -> int:
        """The id the next new birth gets."""
        return self._next_id

    def export_ids(self) -> tuple[list[tuple[tuple, int]], int]:
        """The id registry ``[(birth key, id), ...]`` and the next id (for :meth:`import_ids`)."""
        return list(self._ids.items()), self._next_id

    def import_ids(self, registry: list[tuple[tuple, int]], next_id: int) -> None:
        """Restore the id registry; the next id is never lowered (``next_id`` or above every id given)."""
        self._ids = {tuple(k): int(v) for k, v in registry}
        self._next_id = max(self._next_id, int(next_id), max(self._ids.values(), default=0) + 1)

    def start_ids_at(self, floor: int) -> None:
        """New births get ids >= ``floor`` (the persisted high-water mark of an earlier run)."""
        self._next_id = max(self._next_id, int(floor))

    def prior_id(self, m: TrackMeta) -> int | None:
        """The id an earlier arrival order gave this target: a late measurement re-ran the window and a
        detection that had started a track (id registered) is now one of this tentative track's early updates
        (its birth moved to the late, earlier detection). Confirmed under that id, the target keeps the id the
        guard already saw instead of appearing as a new one. None in-order (a detection is then either a birth
        or an update, in one history)."""
        ids = self._ids
        for key in m.early:
            tid = ids.get(key)
            if tid is not None and tid != m.id:
                return tid
        return None

    def forget_births_before(self, t: float) -> None:
        """Drop id registry entries of births before ``t`` (they can no longer be re-run)."""
        old = [k for k in self._ids if k[0] != "entity" and k[0] < t]
        for k in old:
            del self._ids[k]

    # ------------------------------------------------------------------------------------------ step
    def step(self, st: TrackerState, scan: Scan) -> None:
        cfg = self.cfg
        dt = scan.t - st.t
        if st.meta and dt > 0:
            if self.mu0 is None:
                Ft, FFt, Q = self._cv_matrices(dt)
                n = len(st.meta)
                st.X = st.X @ Ft  # x = F x
                st.P = (st.P.reshape(n, 16) @ FFt).reshape(n, 4, 4) + Q  # P = F P F' + Q
            else:
                self._imm_predict(st, dt)
        if not math.isfinite(st.t_prev):
            st.t_prev = scan.t
        st.t = scan.t
        updated: set[int] = set()
        n0 = len(st.meta)
        for g in scan.entity_groups:
            self._update_entity(st, scan, g, updated)
        for g in scan.groups:
            self._associate(st, scan, g, updated)
        rows = updated.union(range(n0, len(st.meta)))  # updated or born in this scan
        if rows:
            idx = sorted(rows)
            Xr, Pr = st.X[idx], st.P[idx]  # (copies: the estimate at this scan, published as the track's state)
            for k, row in enumerate(idx):
                st.meta[row].post = (Xr[k], Pr[k])
        maintain(cfg, st, scan, updated, self.prior_id)
        if len(st.meta) > 1 and math.floor(scan.t / cfg.merge_period_s) != math.floor(st.t_prev / cfg.merge_period_s):
            merge_duplicates(st, self.gamma_merge)
        st.t_prev = scan.t

    # ------------------------------------------------------------------------------------- entities
    def _update_entity(self, st: TrackerState, scan: Scan, g: Group, updated: set) -> None:
        row = next((i for i, m in enumerate(st.meta) if m.entity == g.entity), None)
        model = mm.MODELS[g.kind]
        if row is None:
            if not hasattr(model, "initiate"):
                return  # a bearing cannot start an entity track
            x, P = model.initiate(g.Z[0], g.R[0], self.cfg.init_speed_sigma_mps)
            self._add(st, x, P, scan, g, 0, status="confirmed")
            return
        if scan.agent != g.entity and not self._entity_in_gate(st, row, model, g):
            # another agent's label: refused when it contradicts the entity's own track (a hostile or confused
            # sender moved the robot's estimate 4.9 m this way); the entity's own agent is always believed
            m = st.meta[row]
            d = float(np.hypot(*(g.Z[0, :2] - st.X[row, :2]))) if g.Z.shape[1] >= 2 else math.nan
            st.log.append(("entity_refused", m.id, scan.t,
                           f"{scan.agent} reported {g.entity} {d:.1f} m from its track: ignored"))
            return
        if self.mu0 is not None:
            self._imm_update(st, np.array([row]), model, g.sensor, g.Z, g.R)
        else:
            zhat, H = model.predict(st.X[row : row + 1], g.sensor)
            nu = model.residual(g.Z, zhat)
            X1, P1 = update_batch(st.X[row : row + 1], st.P[row : row + 1], nu, H, g.R, None,
                                  getattr(model, "H_rows", None))
            st.X[row], st.P[row] = X1[0], P1[0]
        self._record(st, row, scan, g, 0)
        updated.add(row)

    def _entity_in_gate(self, st: TrackerState, row: int, model, g: Group) -> bool:
        """Whether the entity detection ``g`` lies inside the 0.9999 chi-square gate of the entity's track."""
        zhat, H = model.predict(st.X[row : row + 1], g.sensor)
        nu = model.residual(g.Z, zhat)[0]
        sel = getattr(model, "H_rows", None)
        P = st.P[row]
        HPHt = P[sel, sel] if sel is not None else np.asarray(H)[0] @ P @ np.asarray(H)[0].T
        S = HPHt + g.R[0]  # S = H P H' + R
        try:
            d2 = float(nu @ np.linalg.solve(S, nu))
        except np.linalg.LinAlgError:
            return False
        return d2 <= self.gamma_entity[g.kind]

    # ---------------------------------------------------------------------------------- association
    def _associate(self, st: TrackerState, scan: Scan, g: Group, updated: set) -> None:
        kind = g.kind
        model = mm.MODELS[kind]
        gamma = self.gamma[kind]
        Z, Rm = g.Z, g.R
        M = len(Z)
        assigned: list[int] = []  # detections given to a track
        gated_any = None  # (M,) detections inside some track's init-exclusion gate
        Zpair = None  # (N, M, d) the hypothesis each track-detection pair uses, when a bearing has two
        meta = st.meta
        if any(m.entity is not None for m in meta):
            r = np.array([i for i, m in enumerate(meta) if m.entity is None], dtype=int)
            Xr, Pr = st.X[r], st.P[r]
        else:
            r = None  # all rows
            Xr, Pr = st.X, st.P
        if len(Xr):
            zhat, H = model.predict(Xr, g.sensor)  # (N, d), (N, d, 4)
            sel = getattr(model, "H_rows", None)  # linear model picking state components: skip products
            if sel is not None and model.dim == 2:
                # position fast path on (N, M) component arrays: S = P[sel, sel] + R, never built whole
                i0, i1 = sel.start, sel.start + 1
                z0, z1, r00, r01, r11 = g.rows()  # (1, M) each, computed once per scan (re-runs reuse them)
                sa = Pr[:, i0, i0, None] + r00
                sb = Pr[:, i0, i1, None] + r01
                sc = Pr[:, i1, i1, None] + r11
                n0 = z0 - Xr[:, i0, None]  # nu = z - H x
                n1 = z1 - Xr[:, i1, None]
                det = sa * sc - sb * sb  # det S
                d2 = (n0 * (sc * n0 - 2.0 * sb * n1) + sa * n1 * n1) / det  # nu' S^-1 nu
                logdet = None  # ln det S, computed only if the assignment needs solving
                S = nu = None
            else:
                if sel is not None:
                    HP = Pr[:, sel, :]  # H P
                    HPHt = HP[:, :, sel]  # H P H'
                else:
                    H = np.asarray(H)
                    HP = H @ Pr  # (N, d, 4)
                    HPHt = HP @ np.swapaxes(H, 1, 2)  # (N, d, d)
                S = HPHt[:, None] + Rm[None]  # S = H P H' + R   (N, M, d, d)
                nu = model.residual(Z[None], zhat[:, None])  # (N, M, d)
                Zalt = mm.mirror_hypotheses(g)
                if Zalt is not None:
                    # a front-back ambiguous bearing: per track, the hypothesis nearer its predicted bearing
                    nu_alt = model.residual(Zalt[None], zhat[:, None])
                    use = np.abs(nu_alt[..., 0]) < np.abs(nu[..., 0])  # (N, M)
                    nu = np.where(use[..., None], nu_alt, nu)
                    Zpair = np.where(use[..., None], Zalt[None], Z[None])  # (N, M, d)
                if model.dim == 1:
                    Sv = S[..., 0, 0]
                    d2 = nu[..., 0] ** 2 / Sv
                    logdet = np.log(Sv)
                else:
                    d2 = np.einsum("nmi,nmi->nm", nu, np.linalg.solve(S, nu[..., None])[..., 0])
                    logdet = np.linalg.slogdet(S)[1]
            gate = d2 <= gamma
            near = d2 <= self.gamma_init[kind]
            gated_any = near.any(axis=0)
            ti, di = gate.nonzero()  # row-major: sorted by track row, like linear_sum_assignment
            tl, dl = ti.tolist(), di.tolist()
            if tl:
                # One GNN assignment. Costs d^2 + ln det S inside the gate, _BIG outside; tentative tracks
                # pay _TENTATIVE per assignment, so the optimum first maximises gated pairs, then prefers
                # established tracks, then the likelihood. (Bounded so sums never mix the three levels.)
                if len(set(tl)) != len(tl) or len(set(dl)) != len(dl):
                    # Conflicts: solve. (Without conflicts the gated pairs are a matching, and every optimum
                    # of the cost below contains all of them and no other gated pair: the same answer.)
                    rows = meta if r is None else [meta[i] for i in r.tolist()]
                    tent = np.array([_TENTATIVE if m.status == "tentative" else 0.0 for m in rows])
                    if logdet is None:
                        logdet = np.log(det)
                    cost = np.where(gate, d2 + logdet + tent[:, None], _BIG)
                    ti, di = linear_sum_assignment(cost)
                    ok = gate[ti, di]
                    ti, di = ti[ok], di[ok]
                if len(ti):
                    tr = ti if r is None else r[ti]
                    if self.mu0 is None:
                        if S is None and sel == slice(0, 2):  # position fast path: pair quantities only
                            Xn, Pn = update_position_batch(Xr[ti], Pr[ti], Z[di], Rm[di])
                        else:
                            if S is None:
                                Pt = Pr[ti]
                                nu_p = Z[di] - zhat[ti]
                                S_p = Pt[:, sel, sel] + Rm[di]  # S = H P H' + R
                            else:
                                Pt, nu_p, S_p = Pr[ti], nu[ti, di], S[ti, di]
                            if H is not None and kind == "bearing" and self.cfg.bearing_update_iterations > 1:
                                # iterated EKF (re-linearised at the updated state); gating used the prior
                                Xn, Pn = update_iterated_batch(
                                    Xr[ti], Pt, Z[di] if Zpair is None else Zpair[ti, di], Rm[di],
                                    lambda X_: model.predict(X_, g.sensor),
                                    model.residual, self.cfg.bearing_update_iterations)
                            else:
                                Xn, Pn = update_batch(Xr[ti], Pt, nu_p, None if H is None else H[ti], Rm[di], S_p, sel)
                        st.X[tr], st.P[tr] = Xn, Pn
                    else:
                        self._imm_update(st, tr, model, g.sensor, Z[di] if Zpair is None else Zpair[ti, di], Rm[di],
                                         self.cfg.bearing_update_iterations if kind == "bearing" else 1)
                    assigned = di.tolist()
                    rows_u = tr.tolist()
                    self._record_many(st, rows_u, scan, g, assigned)
                    updated.update(rows_u)
        if gated_any is None:
            new = np.arange(M)
        else:
            free = ~gated_any  # outside every track's init-exclusion gate ...
            if assigned:
                free[assigned] = False  # ... and not given to a track
            new = free.nonzero()[0]
        if len(new):
            if hasattr(model, "initiate_batch"):
                self._initiate_batch(st, scan, g, new)
            else:
                for j in new.tolist():
                    self._initiate(st, scan, g, j)

    # ----------------------------------------------------------------------------------- initiation
    def _initiate(self, st: TrackerState, scan: Scan, g: Group, j: int) -> None:
        cfg = self.cfg
        if len(st.meta) >= cfg.max_tracks or self._tentative_room(st, scan.agent) <= 0:
            return
        model = mm.MODELS[g.kind]
        if hasattr(model, "initiate"):
            x, P = model.initiate(g.Z[j], g.R[j], cfg.init_speed_sigma_mps)
            self._add(st, x, P, scan, g, j)
            return
        if g.kind != "bearing" or not cfg.bearing_initiation:
            return
        sensor = g.sensor
        a = sensor[2] + float(g.Z[j, 0])
        v = float(g.R[j, 0, 0])
        pool = [p for p in st.pool if scan.t - p.t <= cfg.bearing_pair_window_s]
        best = None
        for p in pool:
            if p.agent == scan.agent or math.dist(p.sensor[:2], sensor[:2]) < cfg.min_baseline_m:
                continue
            tri = triangulate(p.sensor, p.angle_site_rad, sensor, a)
            if tri is None or tri[1] <= 0 or tri[2] <= 0:
                continue
            crossing = abs(mm.wrap_angle(a - p.angle_site_rad))
            crossing = min(crossing, math.pi - crossing)
            if crossing < math.radians(cfg.min_crossing_deg) or max(tri[1], tri[2]) > cfg.max_bearing_range_m:
                continue
            Pp = triangulation_cov(p.sensor, p.angle_site_rad, p.var_rad2, sensor, a, v)
            Pp += np.eye(2) * (cfg.init_speed_sigma_mps * (scan.t - p.t)) ** 2
            score = np.trace(Pp)
            if best is None or score < best[0]:
                best = (score, p, tri[0], Pp)
        if best is None:
            pool.append(Pending(scan.t, scan.agent, sensor, a, v, g.attrs[j]))
            st.pool = tuple(pool[-cfg.max_pool:])
            return
        _, p, pos, Pp = best
        st.pool = tuple(q for q in pool if q is not p)
        x = np.array([pos[0], pos[1], 0.0, 0.0])
        P = np.zeros((4, 4))
        P[0:2, 0:2] = Pp
        P[2, 2] = P[3, 3] = cfg.init_speed_sigma_mps**2
        self._add(st, x, P, scan, g, j, extra_source=p.agent)

    def _tentative_room(self, st: TrackerState, agent: str) -> int:
        """How many more tentative tracks ``agent`` may start now (``max_tentative_per_agent``): a sender of
        clutter fills its own share of the track table, never the others' (issue 20, fair share)."""
        n = sum(1 for m in st.meta if m.status == "tentative" and len(m.birth) > 1 and m.birth[1] == agent)
        return self.cfg.max_tentative_per_agent - n

    def _initiate_batch(self, st: TrackerState, scan: Scan, g: Group, js: np.ndarray) -> None:
        """Single-detection initiation of several tracks at once (models with ``initiate_batch``)."""
        room = min(self.cfg.max_tracks - len(st.meta), self._tentative_room(st, scan.agent))
        if room <= 0:
            return
        js = js[:room]
        Xn, Pn = mm.MODELS[g.kind].initiate_batch(g.Z[js], g.R[js], self.cfg.init_speed_sigma_mps)
        st.append_rows(Xn, Pn, self.mu0)
        t, agent, kind = scan.t, scan.agent, g.kind
        srcs, kinds, last = frozenset((agent,)), frozenset((kind,)), (agent, scan.seq)
        text = f"started from {agent} ({kind})"
        for j in js.tolist():
            birth = (t, agent, scan.seq, kind, j)
            tid = self.track_id(birth)
            meta = TrackMeta(tid, "tentative", None, t, t, sources=srcs, kinds=kinds, birth=birth, last=last)
            st.meta.append(meta)
            if g.attrs[j]:
                accumulate(meta, g.attrs[j])
            st.changed.add(tid)
            st.log.append(("track_started", tid, t, f"track {tid} {text}"))

    def _add(self, st, x, P, scan, g: Group, j: int, status="tentative", extra_source=None) -> None:
        birth = ("entity", g.entity) if g.entity else (scan.t, scan.agent, scan.seq, g.kind, j)
        tid = self.track_id(birth)
        st.append_rows(x[None], P[None], self.mu0)
        srcs = frozenset((scan.agent,) if extra_source is None else (scan.agent, extra_source))
        meta = TrackMeta(tid, status, g.entity, scan.t, scan.t, sources=srcs, kinds=frozenset((g.kind,)), birth=birth,
                         last=(scan.agent, scan.seq))
        st.meta.append(meta)
        accumulate(meta, g.attrs[j])
        st.changed.add(tid)
        st.log.append(("track_started", tid, scan.t, f"track {tid} started from {scan.agent} ({g.kind})"))
        if status == "confirmed":
            st.log.append(("track_confirmed", tid, scan.t, f"track {tid} ({g.entity or 'target'}) confirmed"))

    def _record_many(self, st: TrackerState, rows: list, scan: Scan, g: Group, js: list) -> None:
        """:meth:`_record` of several (row, detection) pairs, with the per-scan lookups hoisted."""
        t, agent, kind = scan.t, scan.agent, g.kind
        last = (agent, scan.seq)
        kq = self.cfg.quality_min_updates
        meta, attrs, changed = st.meta, g.attrs, st.changed
        for row, j in zip(rows, js):
            if attrs[j]:
                self._record(st, row, scan, g, j)
                continue
            m = meta[row]
            if m.status == "tentative":
                m.early = m.early + ((t, agent, scan.seq, kind, j),)
            m.t_last = t
            m.last = last
            if kq:
                m.recent = (m.recent + (t,))[-kq:]
            m.n_updates += 1
            if agent not in m.sources:
                m.sources = m.sources | {agent}
            if kind not in m.kinds:
                m.kinds = m.kinds | {kind}
            changed.add(m.id)

    def _record(self, st: TrackerState, row: int, scan: Scan, g: Group, j: int) -> None:
        m = st.meta[row]
        if m.status == "tentative":
            m.early = m.early + ((scan.t, scan.agent, scan.seq, g.kind, j),)
        m.t_last = scan.t
        m.last = (scan.agent, scan.seq)
        kq = self.cfg.quality_min_updates
        if kq:
            m.recent = (m.recent + (scan.t,))[-kq:]
        m.n_updates += 1
        if scan.agent not in m.sources:
            m.sources = m.sources | {scan.agent}
        if g.kind not in m.kinds:
            m.kinds = m.kinds | {g.kind}
        attrs = g.attrs[j]
        if attrs:
            thr = self.cfg.identify_score
            was = max((s[1] for s in m.speakers), default=-math.inf)
            accumulate(m, attrs)
            best = max(m.speakers, key=lambda s: s[3], default=None)  # most evidence
            if best is not None and was < thr <= max(s[1] for s in m.speakers):
                st.log.append(("identified", m.id, scan.t, f"track {m.id} identified as {best[0]}"))
        st.changed.add(m.id)

    def _merge_duplicates(self, st: TrackerState) -> None:
        """:func:`fusion_server.maintenance.merge_duplicates` with this tracker's gate."""
        merge_duplicates(st, self.gamma_merge)
