"""Acoustic localization benchmark (issue 5) and simulator rendering speed (issue 4).

    OMP_NUM_THREADS=1 python tests/benchmarks/bench_acoustic.py [--quick] [--nn] [--scenes N]
    OMP_NUM_THREADS=1 python tests/benchmarks/bench_acoustic.py --fusion [--seeds 0,1,2]

Rendered scenes (shoebox 8 x 6 x 2.8 m, array at (3.0, 2.5), RT60 0.2/0.4/0.6 s, diffuse noise at
SNR 20/10/5 dB measured on the reverberant source at the microphones, speech and footsteps,
sources 1.5-4 m away). On the same signals and the same 16 microphones (the half facing the true
source - an advantage given to the peers) we run:
  - ours: agents.acoustic.localization.localize (MCSP, all pairs of the 16, geometric LS; default config),
  - ours-8: the paper's 8 pairs of Table 1 configuration 5,
  - pyroomacoustics SRP-PHAT and NormMUSIC (pyroomacoustics.doa.algorithms), one estimate per
    0.5 s window overlapping an emission, STFT 512 / hop 256, 150-7500 Hz.
Reported: bearing error mean / p90 (deg), position error of published 'position' detections and of
the range estimate of every fix (m), NEES of what we publish, and CPU real-time factor on one core
(32 channels, 16 kHz; process time, so a loaded machine does not distort it, and the fastest of
--repeats identical runs per scene, for ours and SRP alike) vs pra SRP.
Also: render time per scenario second for the shipped scenarios (agents/sim/acoustics.py).

--fusion: two arrays through the fusion server. Scenario two_arrays (arrays 4.5 m apart, one
walker talking every 7 s and stepping, RT60 0.45 s, SNR 25 dB); each array's measurements from the
live agent's path (agents/sim/acoustic_tools.py: sim source -> Localizer -> Measurements), merged
in time order, replayed through fusion_server.replay (default TrackerConfig), scored against the
World's truth at 10 Hz: mean position error of the fused track at truth times where a confirmed
track is within 2 m (coverage shown), the fusion scorer's RMSE and track NEES, and side by side the
filter-free baseline (intersection of near-simultaneous bearing pairs of the two arrays).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from agents.acoustic.array import ArrayConfig, mic_angles_rad, mic_positions_sensor, mic_positions_site, site_to_sensor  # noqa: E402
from agents.acoustic.localization.localize import Localizer, LocalizerConfig  # noqa: E402
from agents.acoustic.localization.selection import select_facing_bearing  # noqa: E402
from agents.sim.acoustics import (BlockRenderer, DiffuseNoise, Emission, RoomAcoustics, footstep_signal,  # noqa: E402
                                  speech_signal, spl_to_pa)

FS = 16000
ROOM = (8.0, 6.0, 2.8)
ARRAY = ArrayConfig(array_id="bench", x_m=3.0, y_m=2.5, heading_rad=0.0, height_m=1.2)
WIN_S = 0.5


def source_positions(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        r, b = rng.uniform(1.5, 4.0), rng.uniform(-np.pi, np.pi)
        p = np.array([ARRAY.x_m, ARRAY.y_m]) + r * np.array([np.cos(b), np.sin(b)])
        if 0.4 < p[0] < ROOM[0] - 0.4 and 0.4 < p[1] < ROOM[1] - 0.4:
            out.append(p)
    return out


def make_signal(kind: str, rng) -> tuple[np.ndarray, float, list[tuple[float, float]]]:
    """(signal Pa at 1 m, source height, active intervals (s)). A talker's mouth is at a height drawn
    uniformly in 1.45-1.75 m (people differ; the echo localizer assumes 1.6 m with a 0.06 m std)."""
    if kind == "speech":
        s = speech_signal("Is anybody here? I am looking for the server room.", "en", FS, spl_to_pa(65.0))
        s = s[: int(2.5 * FS)]
        z = round(float(rng.uniform(1.45, 1.75)), 3)
        return np.concatenate([np.zeros(int(0.2 * FS), np.float32), s]), z, [(0.2, 0.2 + len(s) / FS)]
    x = np.zeros(int(2.4 * FS), np.float32)
    iv = []
    for k in range(4):
        t0 = 0.2 + 0.5 * k
        st = footstep_signal(FS, spl_to_pa(70.0), rng)
        a = int(t0 * FS)
        x[a : a + len(st)] += st
        iv.append((t0, t0 + 0.1))
    return x, 0.1, iv


def render(room, sig, src, z, snr_db, seed):
    mics = np.c_[mic_positions_site(ARRAY), np.full(32, ARRAY.height_m)]
    em = Emission("s", "x", 0.0, sig, lambda t: src, z, static=True)
    r = BlockRenderer(mics, FS, [em], room, None, seed)
    clean = np.concatenate([r.render(1024) for _ in range(len(sig) // 1024 + 4)], axis=1).astype(np.float64)
    active = np.abs(sig) > 0
    act = np.convolve(active, np.ones(2048), "same")[: clean.shape[1]] > 0 if len(sig) >= clean.shape[1] else \
        np.r_[np.convolve(active, np.ones(2048), "same"), np.zeros(clean.shape[1] - len(sig))] > 0
    p_sig = np.mean(clean[:, act] ** 2)
    noise = DiffuseNoise(mics, FS, 1.0, seed + 1)
    nz = np.concatenate([noise.block(1024) for _ in range(clean.shape[1] // 1024)], axis=1).astype(np.float64)
    nz *= np.sqrt(p_sig / np.mean(nz**2) / 10 ** (snr_db / 10))
    return (clean[:, : nz.shape[1]] + nz).astype(np.float32)


def bearing_of(src):
    q = site_to_sensor(src, ARRAY)
    return float(np.arctan2(q[1], q[0])), float(np.hypot(*q))


def wrap_deg(a):
    return float(np.rad2deg(abs(np.angle(np.exp(1j * a)))))


def run_ours(x, cfg, src, z, nn_model=None, given_height=True, repeats=1):
    """given_height: the true emitter height is the configured one (else the localizer's own
    classes and heights decide: the 'echo' column). repeats: the CPU time returned is the
    fastest of that many runs on the same signal (timeit's rule: the others were disturbed)."""
    tb, r = bearing_of(src)
    cpu = float("inf")
    for _ in range(max(1, repeats)):
        loc = Localizer(ARRAY, cfg.model_copy(update={"source_height_m": z}) if given_height else cfg,
                        nn_model=nn_model)
        t = time.process_time()
        fixes = []
        for i in range(0, x.shape[1] - 1023, 1024):
            fixes += loc.process(x[:, i : i + 1024], i / FS)
        fixes += loc.finish()
        cpu = min(cpu, time.process_time() - t)
    b_err, p_err, r_err, nees = [], [], [], []
    for f in fixes:
        if f.kind == "position":
            q = site_to_sensor(f.z, ARRAY)
            b = np.arctan2(q[1], q[0])
            e = f.z - src
            p_err.append(float(np.hypot(*e)))
            nees.append(float(e @ np.linalg.solve(f.R, e)) / 2.0)
        else:
            b = f.z[0]
            nees.append(float(np.angle(np.exp(1j * (b - tb))) ** 2 / f.R[0, 0]))
        b_err.append(wrap_deg(b - tb))
        rr = f.attrs["range_m"]
        est = np.array([ARRAY.x_m, ARRAY.y_m]) + rr * np.array([np.cos(b), np.sin(b)])
        r_err.append(float(np.hypot(*(est - src))))
    return b_err, p_err, r_err, nees, cpu


def run_pra(x, name, src, intervals, repeats=1):
    """A pyroomacoustics DOA on the same windows; CPU time: the fastest of ``repeats`` runs."""
    import pyroomacoustics as pra

    tb, _ = bearing_of(src)
    sel = select_facing_bearing(mic_angles_rad(ARRAY), tb, 16)
    L = mic_positions_sensor(ARRAY)[sel].T
    nfft, hop = 512, 256
    grid = np.deg2rad(np.arange(-180.0, 180.0, 0.5))
    cpu = float("inf")
    for _ in range(max(1, repeats)):
        t = time.process_time()
        doa = pra.doa.algorithms[name](L, FS, nfft, c=343.0, num_src=1, azimuth=grid)
        errs = []
        n_win = int(WIN_S * FS)
        for s0 in range(0, x.shape[1] - n_win + 1, n_win):
            t0, t1 = s0 / FS, (s0 + n_win) / FS
            if not any(a < t1 and b > t0 for a, b in intervals):
                continue
            X = np.array([pra.transform.stft.analysis(x[m, s0 : s0 + n_win], nfft, hop).T for m in sel])
            doa.locate_sources(X, freq_range=[150.0, 7500.0])
            errs.append(wrap_deg(doa.azimuth_recon[0] - tb))
        cpu = min(cpu, time.process_time() - t)
    return errs, cpu


def render_speed(scenarios, seconds: float):
    from agents.sim.acoustics import SceneRenderer
    from agents.sim.world import World

    rows = []
    for name in scenarios:
        w = World(name, 0)
        for a in w.scenario.sensors.arrays:
            t = time.perf_counter()
            sr = SceneRenderer(w, a.id, quiet=False)
            setup = time.perf_counter() - t
            n = int(min(seconds, w.duration_s) * sr.fs) // 1024
            t = time.perf_counter()
            c = time.process_time()
            for _ in range(n):
                sr.read(1024)
            wall, cpu = time.perf_counter() - t, time.process_time() - c
            dur = n * 1024 / sr.fs
            rows.append((name, a.id, dur, setup, wall / dur, cpu / dur))
    return rows


def fusion_table(seeds: list[int], bearing_iterations: int | None = None, motion: str = "cv") -> int:
    import tempfile

    from agents.sim.acoustic_tools import two_array_fusion
    from fusion_server.tracker_config import TrackerConfig

    kw = {"motion": motion}
    if bearing_iterations is not None:
        kw["bearing_update_iterations"] = bearing_iterations
    tcfg = TrackerConfig(**kw)
    print(f"two arrays through the fusion server (scenario two_arrays; motion {tcfg.motion}; bearing update: "
          f"{'EKF' if tcfg.bearing_update_iterations == 1 else f'iterated EKF, {tcfg.bearing_update_iterations} linearisations'}):")
    print("  fused = at every 10 Hz truth time with a confirmed track within 2 m; 1.5-4 m = the same, restricted to "
          "the times the walker is 1.5-4 m from both arrays")
    print(f"{'seed':>4} {'meas':>5} | {'fused mean':>10} {'median':>7} {'p90':>6} {'covered':>9} {'1.5-4 m':>7} {'covered':>9} "
          f"{'RMSE':>6} {'trk NEES':>8} | {'pair-triangulation mean':>23} {'n':>4}")
    means, band = [], []
    with tempfile.TemporaryDirectory() as td:
        for seed in seeds:
            r = two_array_fusion("two_arrays", seed, Path(td) / f"s{seed}", tracker_cfg=tcfg)
            f, sc, tri = r["fused"], r["score"], r["triangulation"]
            means.append(f["mean_m"])
            band.append(f["band_mean_m"])
            print(f"{seed:>4} {r['n_measurements']:>5} | {f['mean_m']:10.3f} {f['median_m']:7.3f} {f['p90_m']:6.3f} "
                  f"{f['covered']:>4}/{f['n']:<4} {f['band_mean_m']:7.3f} {f['band_covered']:>4}/{f['band_n']:<4} "
                  f"{sc['rmse_m'].get('p1', float('nan')):6.3f} {sc['nees_mean']:8.2f} | "
                  f"{tri['mean_m']:23.3f} {tri['n']:>4}", flush=True)
    m, mb = float(np.mean(means)), float(np.nanmean(band))
    print(f"fused-track mean position error over seeds: {m:.3f} m (floor <= 0.15)  {'PASS' if m <= 0.15 else 'FAIL'}")
    print(f"  restricted to 1.5-4 m from both arrays: {mb:.3f} m  {'PASS' if mb <= 0.15 else 'FAIL'}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 scenes per condition, 4 conditions, short render check")
    ap.add_argument("--scenes", type=int, default=None, help="source positions per condition")
    ap.add_argument("--nn", default=None, metavar="MODEL.npz", help="also evaluate a trained NN model (dps acoustic train)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="speed: each scene's CPU time is the fastest of N identical runs (ours and SRP alike)")
    ap.add_argument("--no-render", action="store_true", help="skip the scenario render-speed table")
    ap.add_argument("--fusion", action="store_true", help="only the two-array fusion table (scenario two_arrays)")
    ap.add_argument("--seeds", default="0,1,2", help="--fusion: comma-separated world seeds")
    ap.add_argument("--motion", choices=("cv", "imm"), default="cv",
                    help="--fusion: tracker motion model (the demo runs imm)")
    ap.add_argument("--bearing-iterations", type=int, default=None, metavar="N",
                    help="--fusion: TrackerConfig.bearing_update_iterations (1 = plain EKF; default: the tracker's)")
    args = ap.parse_args(argv)
    if args.fusion:
        return fusion_table([int(v) for v in args.seeds.split(",")], args.bearing_iterations, args.motion)
    n_sc = args.scenes or (2 if args.quick else 6)
    conds = [(rt, snr, k) for rt in (0.2, 0.4, 0.6) for snr in (20, 10, 5) for k in ("speech", "footsteps")]
    if args.quick:
        conds = [(0.2, 20, "speech"), (0.6, 5, "speech"), (0.6, 5, "footsteps"), (0.4, 10, "speech")]
    mics = np.c_[mic_positions_site(ARRAY), np.full(32, ARRAY.height_m)]
    rooms = {}
    cfg = LocalizerConfig()
    cfg8 = LocalizerConfig(pair_config=5, rho=0.5)
    # range from the floor/ceiling echoes (agents/acoustic/localization/range_cues.py): the room's height is
    # known, the emitter height comes from the localizer's class (voiced 1.6 m / impulsive 0.1 m),
    # not from the benchmark's truth (talkers at 1.45-1.75 m) - the settings `dps sim` gives its agents
    cfg_echo = LocalizerConfig(range_cue="echo", ceiling_height_m=ROOM[2], impulsive_max_frames=4,
                               source_height_m=1.6, impulsive_height_m=0.1)
    nn_model = None
    if args.nn:
        from agents.acoustic.localization.nn import load_model

        nn_model = load_model(args.nn, ARRAY)
    rows = []
    totals = {"dur": 0.0, "ours": 0.0, "srp": 0.0, "echo": 0.0}
    print(f"{'RT60':>5} {'SNR':>4} {'signal':>9} | {'ours mean/p90':>14} {'ours-8':>12} {'SRP-PHAT':>12} "
          f"{'NormMUSIC':>12} | {'pos err':>8} {'range err':>9} {'NEES':>5} {'n':>4} | {'echo pos/n':>11} "
          f"{'mean/p90 m':>11} {'NEES':>5}" + ("  nn pos err" if nn_model else ""))
    for rt, snr, kind in conds:
        if rt not in rooms:
            rooms[rt] = RoomAcoustics(ROOM, rt, mics, FS, quiet=True)
        rng = np.random.default_rng(int(rt * 100 + snr))
        res = {k: [] for k in ("ours", "ours8", "SRP", "NormMUSIC", "pos", "rng", "nees", "nn", "epos", "enees", "en")}
        for j, src in enumerate(source_positions(n_sc, seed=int(rt * 1000 + snr * 10 + (kind == "speech")))):
            sig, z, iv = make_signal(kind, rng)
            x = render(rooms[rt], sig, src, z, snr, seed=1000 + j)
            b, p, r, ne, cpu = run_ours(x, cfg, src, z, repeats=args.repeats)
            res["ours"] += b; res["pos"] += p; res["rng"] += r; res["nees"] += ne
            totals["ours"] += cpu
            totals["dur"] += x.shape[1] / FS
            res["ours8"] += run_ours(x, cfg8, src, z)[0]
            eb, ep, _, ene, ecpu = run_ours(x, cfg_echo, src, z, given_height=False, repeats=args.repeats)
            totals["echo"] += ecpu
            res["epos"] += ep; res["enees"] += ene; res["en"] += eb
            for name in ("SRP", "NormMUSIC"):
                e, c = run_pra(x, name, src, iv, repeats=args.repeats if name == "SRP" else 1)
                res[name] += e
                if name == "SRP":
                    totals["srp"] += c
            if nn_model is not None:
                _, pn, rn, _, _ = run_ours(x, cfg.model_copy(update={"method": "nn"}), src, z, nn_model)
                res["nn"] += rn

        def mp(v):
            return f"{np.mean(v):5.2f}/{np.percentile(v, 90):5.2f}" if v else "    -/-    "

        pos = f"{np.mean(res['pos']):8.2f}" if res["pos"] else "       -"
        line = (f"{rt:5.1f} {snr:4d} {kind:>9} | {mp(res['ours']):>14} {mp(res['ours8']):>12} {mp(res['SRP']):>12} "
                f"{mp(res['NormMUSIC']):>12} | {pos} {np.mean(res['rng']) if res['rng'] else float('nan'):9.2f} "
                f"{np.mean(res['nees']) if res['nees'] else float('nan'):5.2f} {len(res['ours']):4d} | "
                f"{len(res['epos']):>5}/{len(res['en']):<5} {mp(res['epos']):>11} "
                f"{np.mean(res['enees']) if res['enees'] else float('nan'):5.2f}")
        if nn_model is not None:
            line += f"  {np.mean(res['nn']) if res['nn'] else float('nan'):8.2f}"
        print(line, flush=True)
        rows.append((rt, snr, kind, res))
    worst = [r for r in rows if r[0] == 0.6 and r[1] == 5]
    w_mean = np.mean([e for r in worst for e in r[3]["ours"]]) if worst else float("nan")
    all_rng = [e for r in rows for e in r[3]["rng"]]
    all_pos = [e for r in rows for e in r[3]["pos"]]
    rtf, rtf_srp = totals["dur"] / max(totals["ours"], 1e-9), totals["dur"] / max(totals["srp"], 1e-9)
    rtf_echo = totals["dur"] / max(totals["echo"], 1e-9)
    print()
    print(f"bearing, RT60 0.6 s / SNR 5 dB: ours {w_mean:.2f} deg mean (floor <= 2)  "
          f"{'PASS' if w_mean <= 2 else 'FAIL'}")
    # without room knowledge a 30 cm array cannot see range at 1.5-4 m: the default config publishes
    # bearings (the floor applies to the echo-range rows below, the positions the agent publishes)
    print(f"default config (no room knowledge): {len(all_pos)} 'position' detections"
          f"{f' (mean error {np.mean(all_pos):.2f} m)' if all_pos else ''}, the rest bearings; its internal range "
          f"estimate would put fixes {np.mean(all_rng):.2f} m off (why it is not published)")
    from scipy.stats import chi2

    for kind in ("speech", "footsteps"):
        v = [e for r in rows if r[2] == kind for e in r[3]["epos"]]
        n = sum(len(r[3]["en"]) for r in rows if r[2] == kind)
        print(f"single-array position, echo range (floor/ceiling images): {kind} {len(v)}/{n} fixes are "
              f"'position', mean error {np.mean(v) if v else float('nan'):.3f} m (floor <= 0.30)  "
              f"{'PASS' if v and np.mean(v) <= 0.3 else 'FAIL'}")
    en = [e for r in rows for e in r[3]["enees"]]
    npos = sum(len(r[3]["epos"]) for r in rows)
    dof = 2 * npos + (len(en) - npos)
    lo, hi = chi2.ppf(0.025, dof) / dof, chi2.ppf(0.975, dof) / dof
    print(f"echo config NEES per dof over all {len(en)} fixes: {np.mean(en):.2f} (95% interval {lo:.2f}-{hi:.2f})  "
          f"{'PASS' if lo <= np.mean(en) <= hi else 'FAIL'}")
    if nn_model is not None:
        for kind in ("speech", "footsteps"):
            v = [e for r in rows if r[2] == kind for e in r[3]["nn"]]
            print(f"single-array position, NN ({nn_model.meta.get('algo')}, trained RT60 "
                  f"{nn_model.meta.get('room', {}).get('rt60_s')} s): {kind} mean error "
                  f"{np.mean(v) if v else float('nan'):.2f} m over {len(v)} fixes (floor <= 0.30)  "
                  f"{'PASS' if v and np.mean(v) <= 0.3 else 'FAIL'}")
    print(f"real-time factor (CPU, one core, 32 ch @ 16 kHz, fastest of {args.repeats} runs per scene): ours {rtf:.0f}x, with the echo range {rtf_echo:.0f}x, "
          f"pra SRP-PHAT {rtf_srp:.0f}x (floor >= 50x and faster than SRP)  "
          f"{'PASS' if min(rtf, rtf_echo) >= 50 and min(rtf, rtf_echo) > rtf_srp else 'FAIL'}")
    if not args.no_render:
        from agents.sim.scenario import list_scenarios

        names = ["one_intruder"] if args.quick else list_scenarios()
        print("\nrender time per scenario second (agents/sim/acoustics.py, 32 ch @ 16 kHz, cached RIR grid):")
        print(f"{'scenario':>16} {'array':>7} {'sim s':>6} {'setup s':>8} {'wall s/s':>9} {'cpu s/s':>8}")
        for name, aid, dur, setup, wall, cpu in render_speed(names, 5.0 if args.quick else 15.0):
            print(f"{name:>16} {aid:>7} {dur:6.1f} {setup:8.1f} {wall:9.3f} {cpu:8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
