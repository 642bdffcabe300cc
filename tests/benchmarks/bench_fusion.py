"""Fusion benchmark: throughput and accuracy, ours vs Stone Soup vs a plain filterpy loop, same data.

Scenario (fusion_server.scenario.generate): 10 walking targets in a 20 m x 20 m site, 3 position sensors
(10 Hz / 0.35 m, 5 Hz / 0.25 m, 3 Hz / 0.5 m, Pd 0.95/0.9/0.85, ~1 clutter per scan), 40 % of the scans
delivered late by U(0, 1 s) (so out of order). Throughput counts detections per second of CPU time
(``time.process_time``, one core, OMP_NUM_THREADS=1). The scenario is moved out of the cyclic GC
(``gc.freeze``) before the timed runs, for every contestant. Columns ``x SS`` / ``x fpy``: throughput relative to
Stone Soup / to the filterpy loop in the same run. ``--repeat N`` (default 3): ours and the filterpy loop
run N times and the fastest run is reported (Stone Soup, ~10 s a run, runs once).

Contestants:
- ours, per arrival: ``Fuser.ingest`` on every arriving scan (exact: late data re-run from a checkpoint);
- ours, batched: what the server's owner thread does under load (all scans that arrived within 20 ms
  ingested together, at most one rollback);
- ours with the IMM (constant velocity + near-constant position) motion model, per arrival;
- Stone Soup 1.9 ``MultiTargetTracker`` (GNNWith2DAssignment, Mahalanobis DistanceHypothesiser with the same
  99 % gate, KalmanPredictor with the same continuous white-noise CV model, MultiMeasurementInitiator with
  3 points, UpdateTimeDeleter 3 s or covariance trace as our limit) fed the scans in *time order* (its best case: an oracle reordering; Stone
  Soup cannot reorder late data itself);
- filterpy loop: one ``KalmanFilter`` per target with ORACLE association (truth labels, clutter dropped),
  scans in arrival order, late data applied as if current (the robot_localization default).

Accuracy with our scorer (GOSPA checked against Stone Soup's GOSPAMetric in tests/fusion): GOSPA mean,
mean RMSE, track switches, average position NEES (one run, P propagated with the CV Q over the track's age);
fused RMSE vs the best single sensor alone (ours).

NEES consistency (``--nees-seeds N``, default 5): per-run average NEES of ours over N independent seeds and the
95 % interval of their mean from the between-run spread (fusion_server.score.nees_interval_over_runs; samples
along one run are correlated, so the chi-square interval of all samples as if independent is far too narrow),
(a) on truth drawn from the tracker's own CV continuous white-noise model (scenario.cv_paths, same q in generator
and tracker: here a NEES outside the interval means a wrong P), (b) on the walkers (not CV: reported only).

    python tests/benchmarks/bench_fusion.py [--duration-s 30] [--seed 1] [--bus]

``--bus`` adds the latency over a real Zenoh router on loopback: a publisher sends 1,000 measurements/s
(100 scans/s of 10 detections, 4 agents) to a ``dps fusion run`` process; latency = arrival at the server -> publication of the updated track (the
server's own percentiles, from its status) and publish -> reception of the track at a test subscriber.
"""

from __future__ import annotations

import argparse
import datetime
import gc
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from scipy.stats import chi2  # noqa: E402

from common.messages import Track  # noqa: E402
from fusion_server.fuser import Fuser  # noqa: E402
from fusion_server.scenario import generate  # noqa: E402
from fusion_server.score import score  # noqa: E402
from fusion_server.tracker_config import TrackerConfig  # noqa: E402

Q = TrackerConfig().q_m2ps3


def n_detections(ms) -> int:
    return sum(len(m.detections) for m in ms)


def run_ours(ms, batch_s: float | None = None, arrival=None, cfg: TrackerConfig | None = None):
    """Returns (tracks published, cpu seconds, fuser)."""
    f = Fuser(cfg or TrackerConfig())
    out, cpu = [], 0.0
    if batch_s is None:
        for m in ms:
            t0 = time.process_time()
            r = f.ingest(m)
            changed = f.track_messages(r.changed)
            cpu += time.process_time() - t0
            out += changed + r.deleted
    else:
        i = 0
        while i < len(ms):
            j = i
            while j < len(ms) and arrival[j] < arrival[i] + batch_s:
                j += 1
            t0 = time.process_time()
            r = f.ingest_many(ms[i:j])
            changed = f.track_messages(r.changed)
            cpu += time.process_time() - t0
            out += changed + r.deleted
            i = j
    return out, cpu, f


def run_stonesoup(ms):
    from stonesoup.buffered_generator import BufferedGenerator
    from stonesoup.dataassociator.neighbour import GNNWith2DAssignment
    from stonesoup.deleter.error import CovarianceBasedDeleter
    from stonesoup.deleter.multi import CompositeDeleter
    from stonesoup.deleter.time import UpdateTimeDeleter
    from stonesoup.hypothesiser.distance import DistanceHypothesiser
    from stonesoup.initiator.simple import MultiMeasurementInitiator
    from stonesoup.measures import Mahalanobis
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.models.transition.linear import CombinedLinearGaussianTransitionModel, ConstantVelocity
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.reader.base import DetectionReader
    from stonesoup.tracker.simple import MultiTargetTracker
    from stonesoup.types.detection import Detection as SSDetection
    from stonesoup.types.state import GaussianState
    from stonesoup.updater.kalman import KalmanUpdater

    base = datetime.datetime(2026, 1, 1)
    t_ref = ms[0].t
    ordered = sorted(ms, key=lambda m: (m.t, m.agent, m.seq))
    models = {}

    def mm_for(R):
        key = R.tobytes()
        if key not in models:
            models[key] = LinearGaussian(ndim_state=4, mapping=(0, 2), noise_covar=R)
        return models[key]

    scans = []
    for m in ordered:
        ts = base + datetime.timedelta(seconds=m.t - t_ref)
        scans.append((ts, {SSDetection(np.array([[d.z[0]], [d.z[1]]]), timestamp=ts, measurement_model=mm_for(d.R))
                           for d in m.detections}))

    class Feeder(DetectionReader):
        @BufferedGenerator.generator_method
        def detections_gen(self):
            yield from scans

    transition = CombinedLinearGaussianTransitionModel([ConstantVelocity(Q), ConstantVelocity(Q)])
    predictor = KalmanPredictor(transition)
    mm0 = LinearGaussian(ndim_state=4, mapping=(0, 2), noise_covar=np.eye(2) * 0.25**2)
    updater = KalmanUpdater(mm0)
    gate = float(np.sqrt(chi2.ppf(0.99, 2)))
    hyp = DistanceHypothesiser(predictor, updater, Mahalanobis(), missed_distance=gate)
    assoc = GNNWith2DAssignment(hyp)
    deleter = CompositeDeleter([UpdateTimeDeleter(datetime.timedelta(seconds=3.0)),
                                CovarianceBasedDeleter(covar_trace_thresh=TrackerConfig().max_position_var_m2 + 2 * 1.5**2)],
                               intersect=False)
    init_deleter = UpdateTimeDeleter(datetime.timedelta(seconds=1.0))
    prior = GaussianState(np.zeros((4, 1)), np.diag([0.0, 1.5**2, 0.0, 1.5**2]))
    initiator = MultiMeasurementInitiator(prior, init_deleter, GNNWith2DAssignment(hyp), updater, mm0, min_points=3)
    tracker = MultiTargetTracker(initiator, deleter, Feeder(), assoc, updater)
    ids: dict[int, int] = {}
    out = []
    t0 = time.process_time()
    for ts, tracks in tracker:
        t_unix = t_ref + (ts - base).total_seconds()
        for tr in tracks:
            st = tr.state
            if st.timestamp != ts:
                continue
            tid = ids.setdefault(id(tr), len(ids) + 1)
            sv = np.asarray(st.state_vector, dtype=float).ravel()
            P = np.asarray(st.covar, dtype=float)
            perm = [0, 2, 1, 3]
            out.append(Track(id=tid, t=t_unix, x=sv[perm], P=P[np.ix_(perm, perm)], status="confirmed"))
    cpu = time.process_time() - t0
    return out, cpu


def run_filterpy(sc):
    """Oracle association, arrival order, late data applied as current."""
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter

    kfs: dict[int, KalmanFilter] = {}
    last_t: dict[int, float] = {}
    out = []
    H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    perm = [0, 2, 1, 3]
    t0 = time.process_time()
    for m in sc.measurements:
        for j, d in enumerate(m.detections):
            tid = sc.det_truth.get((m.agent, m.seq, j))
            if tid is None:
                continue
            kf = kfs.get(tid)
            if kf is None:
                kf = KalmanFilter(dim_x=4, dim_z=2)
                kf.x = np.array([d.z[0], 0.0, d.z[1], 0.0])
                kf.P = np.diag([d.R[0, 0], 1.5**2, d.R[1, 1], 1.5**2])
                kf.H = H
                kfs[tid], last_t[tid] = kf, m.t
            dt = max(0.0, m.t - last_t[tid])  # late data applied as current
            if dt > 0:
                kf.F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1.0]])
                kf.Q = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=Q, block_size=2)
                kf.predict()
                last_t[tid] = m.t
            kf.update(d.z, R=d.R)
            out.append(Track(id=tid + 1, t=last_t[tid], x=kf.x.ravel()[perm].copy(),
                             P=kf.P[np.ix_(perm, perm)].copy(), status="confirmed"))
    cpu = time.process_time() - t0
    return out, cpu


def mean_rmse(res) -> float:
    v = list(res["rmse_m"].values())
    return float(np.mean(v)) if v else float("nan")


def nees_over_seeds(seeds, duration_s: float, consistent: bool) -> tuple[list[float], dict]:
    """Per-run average position NEES of ours (per arrival) over independent seeded runs, and the 95 %
    acceptance interval of their mean (fusion_server.score.nees_interval_over_runs: between-run spread,
    because samples along one run are correlated).

    consistent=True: truth drawn from the tracker's own model (CV, continuous white-noise acceleration,
    q = CV_Q_M2PS3 for generator and tracker, start velocity from the initiation prior, 40 m site), same
    sensors / clutter / late delivery. consistent=False: the benchmark's walkers (10 targets, 20 m site) with
    the default tracker."""
    from fusion_server.scenario import cv_paths
    from fusion_server.score import nees_interval_over_runs

    means = []
    for seed in seeds:
        if consistent:
            cfg = TrackerConfig(q_m2ps3=CV_Q_M2PS3)
            paths = cv_paths(10, duration_s, np.random.default_rng(1000 + seed), CV_Q_M2PS3,
                             cfg.init_speed_sigma_mps, site_m=(40.0, 40.0))
            sc = generate(duration_s=duration_s, seed=seed, paths=paths, site_m=(40.0, 40.0))
        else:
            cfg = TrackerConfig()
            sc = generate(10, duration_s, seed=seed)
        out, _, _ = run_ours(sc.measurements, cfg=cfg)
        means.append(score(sc.truth, out, q_m2ps3=cfg.q_m2ps3)["nees_mean"])
    return means, nees_interval_over_runs(means, dof=2)


CV_Q_M2PS3 = 0.1  # the CV-consistent NEES scenario (tests/fusion/test_fusion_nees.py uses the same)


def bench_bus(duration_s: float = 8.0, rate_hz: float = 1000.0) -> dict:
    """Latency over a real router on loopback at ``rate_hz`` measurements/s (1 detection each)."""
    import subprocess
    import tempfile
    import threading

    import yaml

    from common import codec
    from common.bus import BusConfig, open_session
    from common.messages import AgentStatus, Detection, Measurement, Pose2D
    from tests.conftest import free_port, spawn, stop, wait_tcp

    port = free_port()
    router = spawn(["-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"], stdout=subprocess.DEVNULL)
    wait_tcp(port)
    bus = {"mode": "peer", "connect": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False}
    tmp = Path(tempfile.mkdtemp())
    (tmp / "fusion.yaml").write_text(yaml.safe_dump({"agent_id": "fusion", "site": "bench", "bus": bus,
                                                      "status_period_s": 0.5,  # 250 meas/s per agent here:
                                                      "admission": {"rate_hz": 2000.0, "burst": 4000}}))
    server = spawn(["-m", "common.cli", "fusion", "run", "--config", str(tmp / "fusion.yaml")])
    session = open_session(BusConfig(**bus))
    sent: dict[tuple, float] = {}
    recv_lat: list[float] = []
    statuses: list = []
    lock = threading.Lock()

    def on_track(sample):
        t_rx = time.perf_counter()
        tr = codec.decode(sample.payload.to_bytes(), limits=codec.FILE_LIMITS)
        key = tr.attrs.get("last_meas")
        with lock:
            if key is not None and tuple(key) in sent:
                recv_lat.append(t_rx - sent.pop(tuple(key)))

    def on_status(sample):
        st = codec.decode(sample.payload.to_bytes(), limits=codec.FILE_LIMITS)
        if isinstance(st, AgentStatus):
            statuses.append(st)

    subs = [session.declare_subscriber("dps/bench/tracks", on_track),
            session.declare_subscriber("dps/bench/status/fusion", on_status)]
    try:
        deadline = time.monotonic() + 20
        while not statuses and time.monotonic() < deadline:
            time.sleep(0.05)
        pubs = {a: session.declare_publisher(f"dps/bench/meas/{a}") for a in ("cam1", "cam2", "mic1", "cam3")}
        agents = list(pubs)
        rng = np.random.default_rng(0)
        n_targets = 10
        n = int(duration_s * rate_hz / n_targets)  # scans; each carries all targets
        period = n_targets / rate_hz
        pos = rng.uniform(4, 16, size=(n_targets, 2))
        vel = rng.normal(0, 0.5, size=(n_targets, 2))
        t_start = time.perf_counter()
        warmup = int(1.0 / period)  # first second: tracks start, caches warm up (not in e2e percentiles)
        for k in range(n):
            if k == warmup:
                with lock:
                    recv_lat.clear()
            target_time = t_start + k * period
            while time.perf_counter() < target_time:
                time.sleep(0.0002)
            t = time.time()
            p = pos + vel * (k * period)
            agent = agents[k % len(agents)]
            dets = [Detection("position", p[i] + rng.normal(0, 0.2, 2), np.eye(2) * 0.04) for i in range(n_targets)]
            m = Measurement(agent=agent, seq=k, t=t, sensor=Pose2D(0, 0, 0), detections=dets)
            data = codec.encode(m)
            with lock:
                sent[(agent, k)] = time.perf_counter()
            pubs[agent].put(data)
        time.sleep(1.5)
        st = statuses[-1]
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        stop(server)
        stop(router)
    lat = st.extra.get("latency_ms", {})
    rx = np.array(recv_lat) * 1e3 if recv_lat else np.array([np.nan])
    return {"sent": n * n_targets, "scans": n, "rate_hz": rate_hz, "server_p50_ms": lat.get("p50"), "server_p99_ms": lat.get("p99"),
            "e2e_p50_ms": float(np.percentile(rx, 50)), "e2e_p99_ms": float(np.percentile(rx, 99)),
            "e2e_n": int(len(recv_lat)), "accepted": st.extra.get("accepted")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration-s", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--bus", action="store_true", help="also measure latency over a real router (1,000 meas/s)")
    ap.add_argument("--no-stonesoup", action="store_true")
    ap.add_argument("--nees-seeds", type=int, default=5, help="independent seeded runs for the NEES intervals")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs of ours and of the filterpy loop; the fastest is reported (Stone Soup runs once: ~10 s)")
    args = ap.parse_args(argv)

    load0 = os.getloadavg()[0]
    sc = generate(args.targets, args.duration_s, seed=args.seed)
    ms = sc.measurements
    n = n_detections(ms)
    # The scenario (thousands of messages) is input, not tracker state: move it out of the cyclic GC's
    # generations so that collections triggered during the timed runs do not walk it (same for every contestant).
    gc.collect()
    gc.freeze()
    late = sum(1 for i in range(1, len(ms)) if ms[i].t < max(m.t for m in ms[:i])) if len(ms) < 3000 else -1
    print(f"scenario: {args.targets} targets, {args.duration_s:g} s, {len(ms)} scans, {n} detections "
          f"({late} scans arrive after a newer one), seed {args.seed}")
    rows = []
    def best(fn):
        """Fastest of --repeat runs (least CPU time): other processes share the cores."""
        return min((fn() for _ in range(max(1, args.repeat))), key=lambda res: res[1])

    out, cpu, f = best(lambda: run_ours(ms))
    r_ours = score(sc.truth, out, q_m2ps3=Q)
    rows.append(("ours (exact OOSM, per arrival)", n / cpu, r_ours))
    c = f.counters()
    out_b, cpu_b, _ = best(lambda: run_ours(ms, 0.02, sc.arrival_s))
    rows.append(("ours (exact OOSM, 20 ms batches)", n / cpu_b, score(sc.truth, out_b, q_m2ps3=Q)))
    out_i, cpu_i, _ = best(lambda: run_ours(ms, cfg=TrackerConfig(motion="imm")))
    rows.append(("ours (IMM CV+NCP, per arrival)", n / cpu_i, score(sc.truth, out_i, q_m2ps3=Q)))
    if not args.no_stonesoup:
        out_s, cpu_s = run_stonesoup(ms)
        rows.append(("Stone Soup MultiTargetTracker (time-sorted)", n / cpu_s, score(sc.truth, out_s, q_m2ps3=Q)))
    out_f, cpu_f = best(lambda: run_filterpy(sc))
    n_f = sum(1 for k, v in sc.det_truth.items() if v is not None)
    rows.append(("filterpy loop (oracle assoc., late as current)", n_f / cpu_f, score(sc.truth, out_f, q_m2ps3=Q)))

    print(f"\nours: {c['late']} late scans re-run exactly ({c['rollbacks']} rollbacks, {c['replayed']} scans "
          f"re-processed), {c['too_late']} too late\n")
    peers = {k: thr for k, thr, _ in rows if k.startswith(("Stone Soup", "filterpy"))}
    thr_ss = next((v for k, v in peers.items() if k.startswith("Stone Soup")), None)
    thr_fp = next((v for k, v in peers.items() if k.startswith("filterpy")), None)
    hdr = (f"{'tracker':<48s} {'meas/s':>9s} {'x SS':>6s} {'x fpy':>6s} {'GOSPA m':>8s} {'RMSE m':>7s} {'switch':>6s} "
           f"{'miss s':>7s} {'false s':>7s} {'NEES':>6s}")
    print(hdr)
    print("-" * len(hdr))
    for name, thr, r in rows:
        x_ss = f"{thr / thr_ss:6.2f}" if thr_ss else f"{'-':>6s}"
        x_fp = f"{thr / thr_fp:6.2f}" if thr_fp else f"{'-':>6s}"
        print(f"{name:<48s} {thr:9.0f} {x_ss} {x_fp} {r['gospa_mean_m']:8.3f} {mean_rmse(r):7.3f} {r['track_switches']:6d} "
              f"{r['missed_track_s']:7.1f} {r['false_track_s']:7.1f} {r['nees_mean']:6.2f}")
    print(f"x SS / x fpy: throughput relative to Stone Soup / to the filterpy loop, same data, same process; "
          f"ours and filterpy: fastest of {max(1, args.repeat)} runs, Stone Soup: 1 run")

    singles = []
    for s in sc.sensors:
        o, _, _ = run_ours([m for m in ms if m.agent == s.agent])
        singles.append((s.agent, mean_rmse(score(sc.truth, o))))
    best = min(singles, key=lambda x: x[1])
    print("\nsingle sensor alone (ours): " + ", ".join(f"{a} RMSE {v:.3f} m" for a, v in singles))
    ratio = mean_rmse(r_ours) / best[1]
    print(f"fused RMSE / best single ({best[0]}) = {ratio:.2f}   (target <= 0.90)")
    seeds = list(range(args.seed, args.seed + args.nees_seeds))
    print(f"\naverage position NEES (2 dof) of ours, per-run averages over seeds {seeds[0]}..{seeds[-1]}; "
          f"95 % interval of the mean from the between-run spread (samples within a run are correlated):")
    for label, consistent, dur in (("CV-consistent truth (q 0.1 m^2/s^3 = tracker q, 40 m site), 20 s", True, 20.0),
                                   (f"walkers (tracker q {Q:g}; truth is not CV: see below), {args.duration_s:g} s",
                                    False, args.duration_s)):
        means, iv = nees_over_seeds(seeds, dur, consistent)
        verdict = "inside" if iv["inside"] else ("below: conservative" if iv["mean"] < iv["lo"] else "above: optimistic")
        print(f"  {label:<62s} mean {iv['mean']:.3f}  interval [{iv['lo']:.3f}, {iv['hi']:.3f}]  {verdict}   "
              f"runs: {', '.join(f'{v:.3f}' for v in means)}")
    print("  walkers are not the tracker's model: constant 1.3 m/s with a Brownian heading (0.6 rad/sqrt(s)) and\n"
          "  steering back from the walls, so their acceleration is lateral only (PSD v^2 0.36 = 0.61 m^2/s^3 across\n"
          f"  the path, 0 along it) against the model's isotropic {Q:g}: too loose along, too tight across; the\n"
          "  2-dof average mixes both, so it is reported, not a test of P (the CV-consistent row is the test).")
    print(f"throughput floor 20,000 meas/s: per arrival {rows[0][1]:.0f}, batched {rows[1][1]:.0f} "
          f"(1-min load average {load0:.1f} at start, {os.getloadavg()[0]:.1f} at end, {os.cpu_count()} cores)")
    if args.bus:
        b = bench_bus()
        print(f"\nbus latency at {b['rate_hz']:.0f} meas/s ({b['sent']} detections in {b['scans']} scans sent, "
              f"{b['accepted']} scans accepted): "
              f"arrival->publication p50 {b['server_p50_ms']:.2f} ms, p99 {b['server_p99_ms']:.2f} ms (floor p99 <= 10 ms); "
              f"publisher->track received (after 1 s warm-up) p50 {b['e2e_p50_ms']:.2f} ms, p99 {b['e2e_p99_ms']:.2f} ms "
              f"(n={b['e2e_n']}); load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
