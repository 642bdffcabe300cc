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
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from fusion_server import measurement_models as mm
from fusion_server.imm import combine_batch, imm_predict_batch, imm_update_batch, transition_matrix
from fusion_server.kalman import update_batch, update_position_batch
from fusion_server.measurement_models import Group
from fusion_server.motion import cv_F, cv_Q, ncp_F, ncp_Q
from fusion_server.tracker_config import TrackerConfig
from fusion_server.triangulation import Pending, triangulate, triangulation_cov

_BIG = 1e9  # cost of a pair outside the gate
_TENTATIVE = 1e4  # extra cost of giving a detection to a tentative track (>> |d^2 + ln det S|)


@dataclass(slots=True)
class TrackMeta:
    """Bookkeeping of one track (all fields replaced, never mutated in place, so clones can share them)."""

    id: int
    status: str  # tentative | confirmed | coasting
    entity: str | None
    t_start: float
    t_last: float
    n_updates: int = 1
    hits: int = 1  # bit k set = hit k opportunities ago (bit 0 newest); tentative: the initiating hit
    n_opp: int = 0  # opportunities seen while tentative
    recent: tuple = ()  # times of the last quality_min_updates updates
    sources: frozenset = frozenset()
    colours: tuple | None = None  # ((r, g, b), (r, g, b), (r, g, b)) running means
    n_colours: int = 0
    speakers: tuple = ()  # ((label, best_score, count, score_sum), ...)
    kinds: frozenset = frozenset()
    birth: tuple = ()  # (t, agent, seq, kind, index) of the detection that started it, or ("entity", name)
    last: tuple = ()  # (agent, seq) of the last measurement that updated it

    def clone(self) -> TrackMeta:
        return TrackMeta(
            self.id, self.status, self.entity, self.t_start, self.t_last, self.n_updates, self.hits, self.n_opp,
            self.recent, self.sources, self.colours, self.n_colours, self.speakers, self.kinds, self.birth, self.last,
        )


@dataclass(slots=True)
class Scan:
    """One validated Measurement ready for the tracker."""

    t: float
    agent: str
    seq: int
    groups: list  # list[Group] of unknown-target detections, one per kind
    entity_groups: list  # list[Group] of known-entity detections (one detection each)


@dataclass
class TrackerState:
    """Everything the window checkpoints. X (N, 4), P (N, 4, 4) rows aligned with ``meta``."""

    t: float = -math.inf
    t_prev: float = -math.inf  # time of the previous step (merge schedule)
    X: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    meta: list = field(default_factory=list)
    # IMM only (motion == "imm"): per-model states and mode probabilities; X, P hold the combination
    Xm: np.ndarray | None = None  # (N, r, 4)
    Pm: np.ndarray | None = None  # (N, r, 4, 4)
    mu: np.ndarray | None = None  # (N, r)
    pool: tuple = ()  # Pending bearings
    # Per-step outputs (reset by the owner after each push; not semantically state but cloned cheaply)
    log: list = field(default_factory=list)  # (kind, track_id, t, text) events in processing order
    changed: set = field(default_factory=set)  # ids updated since the owner last cleared it
    deleted: list = field(default_factory=list)  # (meta, x, P, t) of deleted tracks

    def clone(self) -> TrackerState:
        imm = (None, None, None) if self.mu is None else (self.Xm.copy(), self.Pm.copy(), self.mu.copy())
        return TrackerState(
            self.t, self.t_prev, self.X.copy(), self.P.copy(), list(map(TrackMeta.clone, self.meta)), *imm, self.pool,
            [], set(), [],
        )

    def append_rows(self, X: np.ndarray, P: np.ndarray, mu0: np.ndarray | None) -> None:
        """Add tracks: X (k, 4), P (k, 4, 4); with IMM every model starts from (X, P) with probabilities mu0."""
        self.X = np.concatenate([self.X, X])
        self.P = np.concatenate([self.P, P])
        if mu0 is not None:
            r = len(mu0)
            Xm, Pm = np.repeat(X[:, None], r, axis=1), np.repeat(P[:, None], r, axis=1)
            mu = np.tile(mu0, (len(X), 1))
            if self.mu is None:
                self.Xm, self.Pm, self.mu = Xm, Pm, mu
            else:
                self.Xm, self.Pm = np.concatenate([self.Xm, Xm]), np.concatenate([self.Pm, Pm])
                self.mu = np.concatenate([self.mu, mu])

    def keep_rows(self, k: np.ndarray) -> None:
        self.X, self.P = self.X[k], self.P[k]
        if self.mu is not None:
            self.Xm, self.Pm, self.mu = self.Xm[k], self.Pm[k], self.mu[k]
        self.meta = [self.meta[i] for i in k.tolist()]


class TrackerCore:
    """The scan step: ``step(state, scan)`` mutates ``state``.

    Track ids come from a registry keyed by the detection that gave birth to the track (scan key, kind,
    index; or the entity name), kept *outside* the checkpointed state: a track re-born identically in a
    re-run keeps its id, a different birth never reuses an id. (So ids are labels of births: the same
    tracks under two arrival orders may carry different numbers; their states are identical.)
    """

    def __init__(self, cfg: TrackerConfig):
        self.cfg = cfg
        self._ids: dict[tuple, int] = {}
        self._next_id = 1
        self.mu0 = None if cfg.motion == "cv" else np.array([1.0 - cfg.imm_stop_mu0, cfg.imm_stop_mu0])
        self.gamma = {k: float(chi2.ppf(cfg.gate_probability, m.dim)) for k, m in mm.MODELS.items()}
        # A detection this close to any track (in its innovation metric) never starts a new track.
        self.gamma_merge = float(chi2.ppf(cfg.merge_probability, 4))
        self.gamma_init = {k: float(chi2.ppf(cfg.init_exclusion_probability, m.dim)) for k, m in mm.MODELS.items()}
        self._cv: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # dt -> (F', kron(F, F)', Q)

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
    def _imm_predict(self, st: TrackerState, dt: float) -> None:
        cfg = self.cfg
        Pi = transition_matrix(np.array([cfg.imm_cv_sojourn_s, cfg.imm_stop_sojourn_s]), dt)
        models = ((cv_F(dt), cv_Q(dt, cfg.q_m2ps3)),
                  (ncp_F(dt, cfg.imm_tau_s), ncp_Q(dt, cfg.imm_q_pos_m2ps, tau_s=cfg.imm_tau_s)))
        st.mu, st.Xm, st.Pm = imm_predict_batch(st.mu, st.Xm, st.Pm, Pi, models)
        st.X, st.P = combine_batch(st.mu, st.Xm, st.Pm)

    def _imm_update(self, st: TrackerState, rows: np.ndarray, model, sensor, Z: np.ndarray, R: np.ndarray) -> None:
        mu, Xm, Pm = imm_update_batch(st.mu[rows], st.Xm[rows], st.Pm[rows], model, sensor, Z, R)
        st.mu[rows], st.Xm[rows], st.Pm[rows] = mu, Xm, Pm
        st.X[rows], st.P[rows] = combine_batch(mu, Xm, Pm)

    def track_id(self, birth: tuple) -> int:
        tid = self._ids.get(birth)
        if tid is None:
            tid = self._ids[birth] = self._next_id
            self._next_id += 1
        return tid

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
        for g in scan.entity_groups:
            self._update_entity(st, scan, g, updated)
        for g in scan.groups:
            self._associate(st, scan, g, updated)
        self._maintain(st, scan, updated)
        if len(st.meta) > 1 and math.floor(scan.t / cfg.merge_period_s) != math.floor(st.t_prev / cfg.merge_period_s):
            self._merge_duplicates(st)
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

    # ---------------------------------------------------------------------------------- association
    def _associate(self, st: TrackerState, scan: Scan, g: Group, updated: set) -> None:
        kind = g.kind
        model = mm.MODELS[kind]
        gamma = self.gamma[kind]
        Z, Rm = g.Z, g.R
        M = len(Z)
        assigned: list[int] = []  # detections given to a track
        gated_any = None  # (M,) detections inside some track's init-exclusion gate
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
            ti, di = np.nonzero(gate)  # row-major: sorted by track row, like linear_sum_assignment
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
                            Xn, Pn = update_batch(Xr[ti], Pt, nu_p, None if H is None else H[ti], Rm[di], S_p, sel)
                        st.X[tr], st.P[tr] = Xn, Pn
                    else:
                        self._imm_update(st, tr, model, g.sensor, Z[di], Rm[di])
                    assigned = di.tolist()
                    rows_u = tr.tolist()
                    self._record_many(st, rows_u, scan, g, assigned)
                    updated.update(rows_u)
        if gated_any is None:
            new = np.arange(M)
        else:
            new = np.flatnonzero(~gated_any)
            if assigned and len(new):
                a = set(assigned)
                new = np.array([j for j in new.tolist() if j not in a], dtype=int)
        if len(new):
            if hasattr(model, "initiate_batch"):
                self._initiate_batch(st, scan, g, new)
            else:
                for j in new.tolist():
                    self._initiate(st, scan, g, j)

    # ----------------------------------------------------------------------------------- initiation
    def _initiate(self, st: TrackerState, scan: Scan, g: Group, j: int) -> None:
        cfg = self.cfg
        if len(st.meta) >= cfg.max_tracks:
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

    def _initiate_batch(self, st: TrackerState, scan: Scan, g: Group, js: np.ndarray) -> None:
        """Single-detection initiation of several tracks at once (models with ``initiate_batch``)."""
        room = self.cfg.max_tracks - len(st.meta)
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
                _accumulate(meta, g.attrs[j])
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
        _accumulate(meta, g.attrs[j])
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
            _accumulate(m, attrs)
            best = max(m.speakers, key=lambda s: s[3], default=None)  # most evidence
            if best is not None and was < thr <= max(s[1] for s in m.speakers):
                st.log.append(("identified", m.id, scan.t, f"track {m.id} identified as {best[0]}"))
        st.changed.add(m.id)

    # ---------------------------------------------------------------------------------- maintenance
    def _maintain(self, st: TrackerState, scan: Scan, updated: set) -> None:
        """Confirmation, coasting and deletion.

        Tentative: M-of-N over the scans that carried detections (every sensor is assumed to cover the
        site and to report all it sees in one Measurement; a sensor reporting one object per message
        would starve tentative tracks); deleted after N such scans without M hits, or
        ``tentative_delete_after_s`` without update. Established: coasting after
        ``coast_after_s`` without update, deleted after ``delete_after_s``, or when fewer than
        ``quality_min_updates`` updates fell in the last ``quality_window_s`` (tracks kept alive by clutter).
        """
        cfg = self.cfg
        t = scan.t
        mask_c = (1 << cfg.confirm_n) - 1
        kq = cfg.quality_min_updates
        keep = []
        var = (st.P[:, 0, 0] + st.P[:, 1, 1]).tolist()  # var(x) + var(y) per row
        vmax = cfg.max_position_var_m2
        opportunity = bool(scan.groups)
        confirm_m, confirm_n = cfg.confirm_m, cfg.confirm_n
        t_del, t_coast, t_tent, t_ent = cfg.delete_after_s, cfg.coast_after_s, cfg.tentative_delete_after_s, cfg.entity_delete_after_s
        wq = cfg.quality_window_s
        for row, m in enumerate(st.meta):
            status = m.status
            if m.entity is not None:
                dead = t - m.t_last > t_ent
            elif status == "tentative":
                if opportunity and m.t_start < t:
                    m.hits = ((m.hits << 1) | (row in updated)) & mask_c
                    m.n_opp += 1
                if m.hits.bit_count() >= confirm_m:
                    m.status = "confirmed"
                    st.changed.add(m.id)
                    st.log.append(("track_confirmed", m.id, t, f"track {m.id} confirmed"))
                dead = (m.n_opp >= confirm_n and m.status == "tentative") or t - m.t_last > t_tent
            else:
                age = t - m.t_last
                dead = age > t_del or (kq > 0 and len(m.recent) >= kq and t - m.recent[0] > wq)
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


    def _merge_duplicates(self, st: TrackerState) -> None:
        """Delete the younger of two established intruder tracks that estimate the same target: position
        and velocity difference inside the ``merge_probability`` chi-square gate of their summed covariance
        (4 dof; the estimates' correlation is ignored, which makes the test stricter)."""
        idx = [i for i, m in enumerate(st.meta) if m.entity is None and m.status != "tentative"]
        if len(idx) < 2:
            return
        xy = st.X[:, 0:2].tolist()
        vxy = np.stack([st.P[:, 0, 0], st.P[:, 1, 1]], axis=1).tolist()
        # Cheap prefilters in plain floats: L1 distance < 3 m, and a necessary condition of the test,
        # D_i^2 <= d^2 S_ii for each component (Cauchy-Schwarz; 1 % margin so rounding never drops a pair).
        g = 1.01 * self.gamma_merge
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
        close = np.flatnonzero(d2 < self.gamma_merge)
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


def _accumulate(m: TrackMeta, attrs: dict) -> None:
    """Fold detection attributes into the track: running mean of the three principal colours (slot-wise);
    per speaker label the best score, the count and the sum of scores (the label with the largest sum is
    the track's speaker)."""
    cols = attrs.get("colours")
    if cols is not None:
        try:
            c = tuple(tuple(float(v) for v in col[:3]) for col in cols[:3])
            if len(c) == 3 and all(len(v) == 3 and all(math.isfinite(u) for u in v) for v in c):
                n = m.n_colours + 1
                if m.colours is None:
                    m.colours = c
                else:
                    m.colours = tuple(
                        tuple(o + (u - o) / n for o, u in zip(old, new)) for old, new in zip(m.colours, c)
                    )
                m.n_colours = n
        except (TypeError, ValueError):
            pass
    spk = attrs.get("speaker")
    if isinstance(spk, str) and spk:
        score = attrs.get("speaker_score", 0.0)
        score = float(score) if isinstance(score, (int, float)) and math.isfinite(score) else 0.0
        d = {s[0]: s[1:] for s in m.speakers}
        best, n, total = d.get(spk, (-math.inf, 0, 0.0))
        d[spk] = (max(best, score), n + 1, total + score)
        m.speakers = tuple(sorted((k, *v) for k, v in d.items()))
