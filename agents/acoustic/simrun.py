"""The acoustic agent's processing path on a simulated scenario, offline and unpaced.

``sim_measurements`` renders one array of a scenario with the same ``SimAudioSource`` the live
agent uses (``source: {type: sim}``), runs the same ``Localizer`` and turns fixes into the same
Measurements (``fix_to_measurement``); only the bus, the pacing and the NTP correction are left
out, so recorded-measurement tests (NEES, fusion replay) exercise the live code path
deterministically and faster than real time::

    ms = sim_measurements("two_arrays", "array1", seed=0, t0_unix=1.8e9)
"""

from __future__ import annotations

import time

from agents.acoustic.localize import Localizer, LocalizerConfig


def sim_measurements(scenario: str, array_id: str, seed: int = 0, t0_unix: float = 0.0,
                     cfg: LocalizerConfig | None = None, agent: str | None = None) -> list:
    """Measurements (common.messages.Measurement) of one array over the whole scenario.

    scenario: shipped name or YAML path; t0_unix: UNIX time of scenario time 0 (stamps);
    agent: agent id (default the array id); cfg: the localizer (default: the scenario's
    ``agents.sim.acoustics.installer_localizer``, as ``dps sim`` configures its agents). Returns
    measurements in capture order.
    """
    from agents.acoustic.cli import fix_to_measurement
    from agents.acoustic.sources import SimAudioSource
    from agents.sim.source import SimSourceConfig

    # a start time in the future: the source renders from scenario time 0; stamps shifted to t0_unix
    t_start = time.time() + 1e5
    src = SimAudioSource(SimSourceConfig(scenario=scenario, seed=seed, t0_unix=t_start, sensor=array_id),
                         block=1024, pace=False)
    if cfg is None:   # what `dps sim` gives its acoustic agents
        from agents.sim.acoustics import installer_localizer
        from agents.sim.scenario import load_scenario

        cfg = LocalizerConfig(**installer_localizer(load_scenario(scenario)))
    loc = Localizer(src.array, cfg)
    fixes = []
    while True:
        x, t = src.read_block()
        if x is None:
            break
        fixes += loc.process(x, t - t_start + t0_unix)
    fixes += loc.finish()
    return [fix_to_measurement(f, src.array, agent or array_id, k + 1) for k, f in enumerate(fixes)]


def fused_track_error(truth, tracks, max_age_s: float = 1.0, gate_m: float = 2.0,
                      sensors_xy=None, band_m: tuple[float, float] = (1.5, 4.0)) -> dict:
    """Position error of fused tracks against ground truth, per truth time and person.

    truth: GroundTruth messages; tracks: Track messages (published states). At each truth time the
    latest confirmed/coasting state of every track (no older than max_age_s) is predicted to that
    time; the error of a person is the distance to the nearest (<= gate_m counts as covered).
    Returns {"mean_m", "median_m", "p90_m", "covered", "n"} (errors in m). With ``sensors_xy``
    ((S, 2) m, the arrays), also "band_mean_m", "band_covered", "band_n": the same over the truth
    samples where the person is within ``band_m`` (m) of every sensor (issue 5's 1.5-4 m range).
    """
    import numpy as np

    truth = sorted(truth, key=lambda g: g.t)
    tracks = sorted(tracks, key=lambda t: t.t)
    latest: dict = {}
    k, errs, n = 0, [], 0
    band_errs, band_n = [], 0
    S = None if sensors_xy is None else np.asarray(sensors_xy, dtype=float).reshape(-1, 2)
    for g in truth:
        while k < len(tracks) and tracks[k].t <= g.t:
            tr = tracks[k]
            k += 1
            if tr.status == "deleted":
                latest.pop(tr.id, None)
            else:
                latest[tr.id] = tr
        live = [tr for tr in latest.values() if tr.status in ("confirmed", "coasting") and g.t - tr.t <= max_age_s
                and tr.entity is None]
        for o in g.objects:
            if o.kind != "person":
                continue
            n += 1
            in_band = False
            if S is not None:
                r_m = np.hypot(S[:, 0] - o.x_m, S[:, 1] - o.y_m)
                in_band = bool(np.all(r_m >= band_m[0]) and np.all(r_m <= band_m[1]))
            band_n += in_band
            if live:
                e = min(float(np.hypot(*(tr.x[:2] + (g.t - tr.t) * tr.x[2:4] - [o.x_m, o.y_m]))) for tr in live)
                if e <= gate_m:
                    errs.append(e)
                    if in_band:
                        band_errs.append(e)
    e = np.array(errs)
    nan = float("nan")
    out = {"mean_m": float(e.mean()) if len(e) else nan, "median_m": float(np.median(e)) if len(e) else nan,
           "p90_m": float(np.percentile(e, 90)) if len(e) else nan, "covered": len(e), "n": n}
    if S is not None:
        out.update(band_mean_m=float(np.mean(band_errs)) if band_errs else nan, band_covered=len(band_errs),
                   band_n=band_n)
    return out


def pair_triangulation_error(measurements, world, t0_unix: float = 0.0, max_dt_s: float = 0.3,
                             min_angle_deg: float = 15.0) -> dict:
    """Baseline without a filter: intersect each bearing with the latest bearing of another array
    (<= max_dt_s older, rays crossing at >= min_angle_deg); error against the person nearest the
    intersection at the later time, and its NEES (2 dof) under the covariance propagated from the
    two published bearing variances. Returns {"mean_m", "median_m", "nees": [...], "n"}."""
    import numpy as np

    from fusion_server.triangulation import triangulate, triangulation_cov

    last: dict = {}
    errs, nees = [], []
    for m in sorted(measurements, key=lambda m: m.t):
        d = m.detections[0]
        if d.kind != "bearing":
            continue
        a = m.sensor.heading_rad + float(d.z[0])
        s = (m.sensor.x_m, m.sensor.y_m)
        v = float(d.R[0, 0])
        for agent, (t2, s2, a2, v2) in last.items():
            if agent == m.agent or m.t - t2 > max_dt_s:
                continue
            ang = abs(np.angle(np.exp(1j * (a - a2))))
            if not np.deg2rad(min_angle_deg) <= ang <= np.pi - np.deg2rad(min_angle_deg):
                continue
            res = triangulate(s, a, s2, a2)
            if res is None or res[1] <= 0 or res[2] <= 0:
                continue
            ps = world.people_at(m.t - t0_unix)
            if ps:
                e = min((res[0] - [p.x_m, p.y_m] for p in ps), key=lambda e: float(np.hypot(*e)))
                errs.append(float(np.hypot(*e)))
                nees.append(float(e @ np.linalg.solve(triangulation_cov(s, a, v, s2, a2, v2), e)))
        last[m.agent] = (m.t, s, a, v)
    e = np.array(errs)
    return {"mean_m": float(e.mean()) if len(e) else float("nan"),
            "median_m": float(np.median(e)) if len(e) else float("nan"), "nees": nees, "n": len(e)}


def two_array_fusion(scenario: str, seed: int, out_dir, arrays: tuple[str, ...] = ("array1", "array2"),
                     t0_unix: float = 1.8e9, cfg: LocalizerConfig | None = None, tracker_cfg=None) -> dict:
    """Arrays' measurements -> measurements.jsonl -> fusion replay -> tracks.jsonl, truth.jsonl in
    out_dir; returns fused_track_error, the fusion scorer's result and the triangulation baseline.
    tracker_cfg: fusion_server TrackerConfig of the replay (default: TrackerConfig())."""
    from pathlib import Path

    from agents.sim.offline import write_truth
    from agents.sim.world import World
    from common.codec import read_jsonl, write_jsonl
    from fusion_server.replay import replay_file
    from fusion_server.score import score_files

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ms = []
    for a in arrays:
        ms += sim_measurements(scenario, a, seed, t0_unix, cfg)
    ms.sort(key=lambda m: m.t)
    write_jsonl(out / "measurements.jsonl", ms)
    world = World(scenario, seed)
    write_truth(world, out / "truth.jsonl", world.duration_s, 10.0, t0_unix)
    summary = replay_file(out / "measurements.jsonl", out / "tracks.jsonl", cfg=tracker_cfg)
    sensors = [(a.x_m, a.y_m) for a in world.scenario.sensors.arrays if a.id in arrays]
    return {
        "n_measurements": len(ms),
        "fused": fused_track_error(read_jsonl(out / "truth.jsonl"), read_jsonl(out / "tracks.jsonl"),
                                   sensors_xy=sensors),
        "score": score_files(str(out / "truth.jsonl"), str(out / "tracks.jsonl")),
        "triangulation": pair_triangulation_error(ms, world, t0_unix),
        "replay": summary,
    }
