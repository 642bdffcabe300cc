"""The simulator's acoustic tools: the acoustic agent's processing on simulated scenarios, offline.

- :func:`make_dataset`: training data of the localization network, rendered in a (simulated) room at a grid
  of emitter positions (002 Fig. 9); the agent's training code (agents/acoustic/offline.py) turns each
  rendering into samples and fits the network (``dps acoustic train``, agents/sim/acoustic_cli.py);
- :func:`sim_measurements`: one array of a scenario rendered with the same ``SimAudioSource`` the live
  agent uses (``source: {type: sim}``, agents/sim/audio_source.py), through the same ``Localizer`` into the
  same Measurements (``agents.acoustic.offline.localize_source``); only the bus, the pacing and the NTP
  correction are left out, so recorded-measurement tests (NEES, fusion replay) exercise the live code path
  deterministically and faster than real time::

      ms = sim_measurements("two_arrays", "array1", seed=0, t0_unix=1.8e9)

- :func:`two_array_fusion`: several arrays' measurements through the fusion replay, scored against the
  scenario's ground truth (:func:`fused_track_error`, and a filterless baseline
  :func:`pair_triangulation_error`).
"""

from __future__ import annotations

import time

import numpy as np

from agents.acoustic.array import ArrayConfig, mic_positions_site
from agents.acoustic.offline import (LocalizerConfig, grid_points, localize_source, recording_samples,
                                     virtual_offsets)
from common.progress import step as progress_step


def make_dataset(array: ArrayConfig, dims_m, rt60_s: float, spacing_m: float = 0.5,
                 range_min_m: float = 1.0, range_max_m: float = 5.0, n_virtual: int = 4,
                 virtual_step_m: float | None = None, signal_s: float = 1.0, snr_db: float = 20.0,
                 source_height_m: float = 1.6, loc_cfg: LocalizerConfig | None = None,
                 pair_config: int = 5, seed: int = 0, quiet: bool = False, origin_xy=(0.0, 0.0),
                 signal: str = "speech") -> tuple[np.ndarray, np.ndarray, dict]:
    """Render the grid in the shoebox ``dims_m`` (m, RT60 ``rt60_s`` s; origin ``origin_xy`` in the site
    frame) and extract (features (N, 8) s, xy_arc (N, 2) m, metadata) with
    ``agents.acoustic.offline.recording_samples``."""
    from agents.sim.acoustics import BlockRenderer, Emission, RoomAcoustics, speech_signal, spl_to_pa

    rng = np.random.default_rng(seed)
    fs = array.sample_rate_hz
    o = np.asarray(origin_xy, dtype=float)
    mics = np.c_[mic_positions_site(array) - o, np.full(array.n_mics, array.height_m)]
    room = RoomAcoustics(tuple(dims_m), rt60_s, mics, fs, quiet=True) if rt60_s > 0 else None
    cfg = loc_cfg or LocalizerConfig(source_height_m=source_height_m)
    n_sig = int(signal_s * fs)
    if signal == "speech":
        base = speech_signal("Vieni qui. Vai al sito A. Prendi l'oggetto B.", "it", fs, spl_to_pa(65.0))
    pts = grid_points(dims_m, array, spacing_m, range_min_m, range_max_m, origin_xy=o)
    step = virtual_step_m if virtual_step_m is not None else spacing_m / 2.0
    offsets = virtual_offsets(step, n_virtual)
    feats, targets = [], []
    for k, p in enumerate(pts):
        if signal == "speech":
            start = int(rng.integers(0, max(1, len(base) - n_sig)))
            sig = base[start : start + n_sig].copy()
        else:
            sig = (rng.standard_normal(n_sig) * spl_to_pa(65.0)).astype(np.float32)
        p_room = p - o
        em = Emission("train", "speech", 0.0, sig, lambda t, q=p_room: q, source_height_m, static=True)
        r = BlockRenderer(mics, fs, [em], room, noise_spl_db=65.0 - 6.02 - snr_db,
                          seed=int(rng.integers(2**31)))
        x = np.concatenate([r.render(1024) for _ in range(-(-n_sig // 1024))], axis=1)
        f, t = recording_samples(x, array, mics, p, offsets, dims_m, cfg, source_height_m, pair_config, o)
        feats += f
        targets += t
        progress_step("rendering training grid (points)", k + 1, len(pts), quiet)
    meta = dict(array=array.model_dump(), room=dict(dims_m=list(map(float, dims_m)), rt60_s=rt60_s,
                origin_xy=o.tolist()), grid=dict(spacing_m=spacing_m, range_min_m=range_min_m,
                range_max_m=range_max_m, n_points=int(len(pts)), n_virtual=n_virtual,
                virtual_step_m=step), signal=signal, snr_db=snr_db, source_height_m=source_height_m)
    return np.asarray(feats), np.asarray(targets), meta


def sim_measurements(scenario: str, array_id: str, seed: int = 0, t0_unix: float = 0.0,
                     cfg: LocalizerConfig | None = None, agent: str | None = None) -> list:
    """Measurements (common.messages.Measurement) of one array over the whole scenario.

    scenario: shipped name or YAML path; t0_unix: UNIX time of scenario time 0 (stamps);
    agent: agent id (default the array id); cfg: the localizer (default: the scenario's
    ``agents.sim.acoustics.installer_localizer``, as ``dps sim`` configures its agents). Returns
    measurements in capture order.
    """
    from agents.sim.audio_source import SimAudioSource
    from agents.sim.source import SimSourceConfig

    # a start time in the future: the source renders from scenario time 0; stamps shifted to t0_unix
    t_start = time.time() + 1e5
    src = SimAudioSource(SimSourceConfig(scenario=scenario, seed=seed, t0_unix=t_start, sensor=array_id),
                         block=1024, pace=False)
    if cfg is None:   # what `dps sim` gives its acoustic agents
        from agents.sim.acoustics import installer_localizer
        from agents.sim.scenario import load_scenario

        cfg = LocalizerConfig(**installer_localizer(load_scenario(scenario)))
    return localize_source(src, cfg, agent or array_id, t_source0=t_start, t0_unix=t0_unix)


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
