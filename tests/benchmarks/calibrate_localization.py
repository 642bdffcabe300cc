"""Calibration of the small-array localization constants (localize.py REFINE_SIGMA_SCALE, LINEAR_*) on rooms and
seeds that are NOT bench_real_localization's (issue 21, item 5).

    OMP_NUM_THREADS=1 python tests/benchmarks/calibrate_localization.py [--arrays a,b] [--positions N]
        [--linear-positions N] [--cache DIR]

The benchmark's recipe (bench_real_localization.py: the real dry speech of ../shared/realdata/dry_speech/ through
seeded pyroomacoustics shoebox rooms, talkers at 1.5 m height 1.2-2.2 m away, 25 dB sensor noise, 0.5 s blocks of
active speech, pyroomacoustics SRP-PHAT / NormMUSIC / MUSIC on the same blocks) in two other rooms:
  - A: 7 x 4.5 x 2.8 m, RT60 0.4 and 0.7 s, array at (3.4, 2.2), seeds 5000 + 100 i_rt60 + k;
  - B: 5.5 x 6 x 3.2 m, RT60 0.35 and 0.55 s, array at (2.6, 3.1), seeds 7000 + 100 i_rt60 + k;
a talker position that falls within 0.3 m of a wall is redrawn from the same seeded generator. The simulated
blocks and the peers' bearings are cached (--cache, default /tmp/dps-calibrate-localization); ours runs again
every time (it is what changes).

Printed: per array and room the benchmark's columns (fix rate, median / mean error of ours and the peers on the
blocks ours fixed, NEES per dof) with the constants in localize.py, then the calibration:
  - REFINE_SIGMA_SCALE: one scale for the planar arrays (every one but the linear), the one that centres their
    NEES per dof on 1 in log terms (minimises the largest |log NEES| over the planar arrays and the four
    room x RT60 cells);
  - the linear array's LINEAR_SIGMA_SCALE, LINEAR_SCALE_BIAS, LINEAR_DISAGREEMENT, LINEAR_BEARING_FLOOR_DEG,
    LINEAR_RANGE_INFLATION on a grid (32 talkers per room and RT60, --linear-positions), for what the
    benchmark's floor asks of one run: the fraction of 800 seeded 8-talker runs drawn from these rooms
    (benchmark_draws: one room, 4 talkers per RT60, as bench_real_localization's default run) whose NEES per
    dof lies in [0.5, 2], the ties broken by the smaller median claimed sigma (the sharper honest claim). A
    worst-cell criterion over the four cells of 32 talkers each cannot see how one 8-talker run scatters (a
    talker's blocks share one error).
The chosen values are what localize.py holds; the benchmark is then run once to check (never tuned on).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
import soundfile as sf  # noqa: E402

import bench_real_localization as B  # noqa: E402
from agents.acoustic.array import linear_axis_rad, load_array_yaml  # noqa: E402
from agents.acoustic.localization import localize as L  # noqa: E402

ROOMS = {
    "A": dict(dim=(7.0, 4.5, 2.8), rt60s=(0.4, 0.7), array_xy=(3.4, 2.2), seed0=5000),
    "B": dict(dim=(5.5, 6.0, 3.2), rt60s=(0.35, 0.55), array_xy=(2.6, 3.1), seed0=7000),
}
WALL_MARGIN_M = 0.3


def talker(seed, room, linear):
    """(range m, azimuth rad, source xy) of one seeded talker, redrawn until 0.3 m inside the walls."""
    rng = np.random.default_rng(seed)
    ax, ay = room["array_xy"]
    while True:
        r = rng.uniform(1.2, 2.2)
        az = rng.uniform(0.15, np.pi - 0.15) if linear else rng.uniform(-np.pi, np.pi)
        x, y = ax + r * np.cos(az), ay + r * np.sin(az)
        m = WALL_MARGIN_M
        if m <= x <= room["dim"][0] - m and m <= y <= room["dim"][1] - m:
            return r, az, (x, y)


def simulated(arr, room_name, ir, k, cache: Path):
    """Blocks (n_blocks, n_mics, n) and the peers' bearings (dict name -> (n_blocks,)) of one talker, cached."""
    room = ROOMS[room_name]
    seed = room["seed0"] + 100 * ir + k
    axis = linear_axis_rad(arr)
    r, az, src = talker(seed, room, axis is not None)
    f = cache / f"{arr.array_id}_{room_name}_{ir}_{seed}.npz"
    if f.exists():
        d = np.load(f)
        return d["blocks"], {p: d[p] for p in B.PEERS}, az
    speech, fs = sf.read(B.SPEECH[(k + ir) % len(B.SPEECH)], dtype="float32")
    assert fs == B.FS
    x = B.simulate(arr, room["rt60s"][ir], src, speech, seed, room_dim=room["dim"], array_xy=room["array_xy"])
    blocks = np.stack(B.blocks(x))
    peers = {p: [] for p in B.PEERS}
    for b in blocks:
        for name, v in B.peers(b, arr).items():
            peers[name].append(v)
    peers = {p: np.array(v) for p, v in peers.items()}
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(f, blocks=blocks, **peers)
    return blocks, peers, az


def collect(path, n_pos, cache):
    """Per-block records of one array over both rooms: ours with its refinement's terms, the peers, the truth."""
    arr0 = load_array_yaml(path).model_copy(update=dict(channel_map=None, n_channels=None, heading_rad=0.0))
    axis = linear_axis_rad(arr0)
    cfg = L.LocalizerConfig(source_height_m=B.SRC_Z)
    recs = []
    for room_name, room in ROOMS.items():
        arr = arr0.model_copy(update=dict(x_m=room["array_xy"][0], y_m=room["array_xy"][1]))
        for ir in range(len(room["rt60s"])):
            for k in range(n_pos):
                blocks, peers, az = simulated(arr, room_name, ir, k, cache)
                for j, b in enumerate(blocks):
                    frames = b.reshape(arr.n_mics, 8, 1024).transpose(1, 0, 2)
                    min_coh, L.LINEAR_MIN_COHERENCE = L.LINEAR_MIN_COHERENCE, 0.0  # the threshold is applied below
                    try:
                        f = L.localize_frames(frames, arr, cfg, 0.0, source_height_m=B.SRC_Z)
                    finally:
                        L.LINEAR_MIN_COHERENCE = min_coh
                    rec = dict(room=room_name, ir=ir, k=k, az=az, axis=axis,
                               peers={p: B._err(peers[p][j], az, axis) for p in B.PEERS})
                    if f is not None:
                        est = float(f.z[0]) if f.kind == "bearing" else float(np.arctan2(
                            f.z[1] - arr.y_m, f.z[0] - arr.x_m))
                        a = f.attrs
                        rec.update(est=est, err=B._err(est, az, axis), var=float(a["bearing_std_rad"]) ** 2)
                        if "steered_var_rad2" in a:
                            th_fit = a["fit_bearing_rad"]
                            rng_m = a["range_m"] if axis is not None else None
                            rec.update(v_st=a["steered_var_rad2"], coh=a["steered_coherence"], th_fit=th_fit,
                                       range_m=rng_m,
                                       extra=rec["var"] - L.refined_bearing_var(a["steered_var_rad2"],
                                                                                a["steered_coherence"], est,
                                                                                th_fit, axis, range_m=rng_m))
                    recs.append(rec)
        _progress(f"  {arr0.array_id}: {len(recs)} blocks")
    return arr0.array_id, recs


def _progress(msg):
    print(msg, file=sys.stderr, flush=True)


def claimed_var(rec, consts):
    """The published bearing variance of a record under candidate constants (localize.refined_bearing_var)."""
    if "v_st" not in rec:
        return rec["var"]
    v = L.refined_bearing_var(rec["v_st"], rec["coh"], rec["est"], rec["th_fit"], rec["axis"],
                              range_m=rec.get("range_m"), **consts)
    return v + rec["extra"]


def score(recs, consts=None, min_coh=None):
    """(fix rate, ours med/mean deg, best peer med/mean deg, NEES/dof, median sigma deg) on the records."""
    consts = consts or {}
    fixed = [r for r in recs if "est" in r and (min_coh is None or r.get("coh", 1.0) >= min_coh)]
    if not fixed:
        return None
    e = np.rad2deg([r["err"] for r in fixed])
    peer = {p: np.rad2deg([r["peers"][p] for r in fixed]) for p in B.PEERS}
    v = np.array([claimed_var(r, consts) for r in fixed])
    nees = float(np.mean(np.deg2rad(e) ** 2 / v))
    return dict(fix=len(fixed) / len(recs), med=float(np.median(e)), mean=float(np.mean(e)),
                peer_med=min(float(np.median(x)) for x in peer.values()),
                peer_mean=min(float(np.mean(x)) for x in peer.values()),
                peers={p: (float(np.median(x)), float(np.mean(x))) for p, x in peer.items()},
                nees=nees, sigma=float(np.rad2deg(np.median(np.sqrt(v)))))


def table(data, consts=None, min_coh=None):
    hdr = (f"{'array':<13} {'room':<4} {'blocks':>6} {'fix%':>5} | {'ours med/mean':>13} | " +
           " | ".join(f"{p + ' med/mean':>16}" for p in B.PEERS) + f" | {'sigma med':>9} {'NEES/dof':>8}")
    print(hdr)
    print("-" * len(hdr))
    for name, recs in data.items():
        mc = min_coh if recs and recs[0]["axis"] is not None else None
        for room in list(ROOMS) + ["all"]:
            rr = recs if room == "all" else [r for r in recs if r["room"] == room]
            s = score(rr, consts, mc)  # refined_bearing_var uses the LINEAR_* terms only for a linear array
            if s is None:
                print(f"{name:<13} {room:<4} {len(rr):>6}   no fix")
                continue
            print(f"{name:<13} {room:<4} {len(rr):>6} {100 * s['fix']:>5.0f} | {s['med']:>6.2f}/{s['mean']:<6.2f} | " +
                  " | ".join(f"{s['peers'][p][0]:>7.2f}/{s['peers'][p][1]:<8.2f}" for p in B.PEERS) +
                  f" | {s['sigma']:>9.2f} {s['nees']:>8.2f}")


def cells(recs):
    """The records of each (room, RT60): the units whose NEES per dof the calibration centres on 1."""
    return [[x for x in recs if x["room"] == room and x["ir"] == ir] for room in ROOMS
            for ir in range(len(ROOMS[room]["rt60s"]))]


def fit_scale(data):
    planar = {n: r for n, r in data.items() if r and r[0]["axis"] is None and any("v_st" in x for x in r)}
    best = None
    for s in np.round(np.arange(0.8, 3.01, 0.05), 2):
        worst = max(abs(np.log(score(cell, {"sigma_scale": s})["nees"])) for r in planar.values() for cell in cells(r))
        if best is None or worst < best[0] - 1e-9:
            best = (worst, float(s))
    return best[1], best[0]


def benchmark_draws(recs, n_draws=400, seed=0):
    """Index sets of seeded 8-talker runs drawn from the records: per room, n_draws sets of 4 talkers per RT60
    (bench_real_localization's run: one room, 2 RT60s x 4 talkers), the unit its NEES floor is scored on."""
    rng = np.random.default_rng(seed)
    n_pos = max(r["k"] for r in recs) + 1
    room = np.array([r["room"] for r in recs])
    ir, k = np.array([r["ir"] for r in recs]), np.array([r["k"] for r in recs])
    draws = []
    for name in ROOMS:
        for _ in range(n_draws):
            ks = [rng.choice(n_pos, 4, replace=False) for _ in range(len(ROOMS[name]["rt60s"]))]
            take = np.zeros(len(recs), dtype=bool)
            for i, kk in enumerate(ks):
                take |= (room == name) & (ir == i) & np.isin(k, kk)
            draws.append(np.flatnonzero(take))
    return draws


def _runs_now(recs):
    """(fraction in [0.5, 2], (5, 50, 95) percentiles) of the 8-talker runs' NEES per dof with localize.py's
    constants."""
    fixed = [r for r in recs if "est" in r and r.get("coh", 1.0) >= L.LINEAR_MIN_COHERENCE]
    nees = np.array([r["err"] ** 2 / claimed_var(r, {}) for r in fixed])
    runs = np.array([nees[d].mean() for d in benchmark_draws(fixed) if len(d)])
    return float(np.mean((runs >= 0.5) & (runs <= 2.0))), np.percentile(runs, [5, 50, 95])


def fit_linear(recs, min_coh):
    """The linear array's constants on a grid: the largest fraction of 8-talker runs (benchmark_draws) whose NEES per
    dof lies in [0.5, 2] (rounded to 0.01), ties to the smaller median claimed sigma (the sharper honest claim).
    Returns (constants, fraction, (5, 50, 95) percentiles of the runs' NEES per dof)."""
    fixed = [r for r in recs if "est" in r and r.get("coh", 1.0) >= min_coh]
    err2 = np.array([r["err"] ** 2 for r in fixed])
    draws = [d for d in benchmark_draws(fixed) if len(d)]
    best = None
    for s, sb, dis, fl, ri in itertools.product((0.6, 0.8, 1.0, 1.2, 1.45), (0.05, 0.1, 0.15, 0.2, 0.25),
                                                (0.0, 0.1, 0.25), (0.0, 0.5, 1.0), (0.0, 1.0, 2.0, 3.0, 4.0, 6.0)):
        c = dict(sigma_scale=s, scale_bias=sb, disagreement=dis, floor_deg=fl, range_inflation=ri)
        v = np.array([claimed_var(r, c) for r in fixed])
        nees = err2 / v
        runs = np.array([nees[d].mean() for d in draws])
        frac = float(np.mean((runs >= 0.5) & (runs <= 2.0)))
        key = (-round(frac, 2), float(np.median(np.sqrt(v))))
        if best is None or key < best[0]:
            best = (key, c, frac, np.percentile(runs, [5, 50, 95]))
    return best[1], best[2], best[3]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arrays", default=None, help="comma-separated stems of deploy/arrays/*.yaml (ring32 is the "
                    "paper's path, not calibrated here)")
    ap.add_argument("--positions", type=int, default=16, help="talker positions per room and RT60 (planar arrays)")
    ap.add_argument("--linear-positions", type=int, default=32, help="talker positions per room and RT60 for a "
                    "linear array (its fit draws 4-talker subsets: more talkers, less overlap between the draws)")
    ap.add_argument("--cache", default="/tmp/dps-calibrate-localization", help="simulated blocks and peers")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="try another value of a localize.py constant (REFINE_PAIR_CYCLES=1.5, "
                    "REFINE_BAND_HZ=300,4000)")
    ap.add_argument("--no-fit", action="store_true", help="only the table with localize.py's constants")
    ap.add_argument("--dump", default=None, help="write the per-block records here (JSON lines)")
    a = ap.parse_args(argv)
    for item in a.set:
        name, _, value = item.partition("=")
        if not hasattr(L, name) or not name.isupper():
            ap.error(f"--set: localize.py has no constant {name!r}")
        try:
            v = tuple(float(x) for x in value.split(","))
            setattr(L, name, v if len(v) > 1 else v[0])
        except ValueError:
            setattr(L, name, value)
    paths = [p for p in sorted((B.ROOT / "deploy" / "arrays").glob("*.yaml")) if p.stem != "ring32"]
    if a.arrays:
        paths = [p for p in paths if p.stem in a.arrays.split(",")]
    data = {}
    for p in paths:
        _progress(f"{p.stem}")
        linear = linear_axis_rad(load_array_yaml(p)) is not None
        name, recs = collect(p, a.linear_positions if linear else a.positions, Path(a.cache))
        data[name] = recs
    if a.dump:
        with open(a.dump, "w") as fh:
            for name, recs in data.items():
                for r in recs:
                    fh.write(json.dumps({"array": name, **r}) + "\n")
    rooms = "; ".join(f"{n}: {r['dim']} m, RT60 {'/'.join(str(x) for x in r['rt60s'])} s, seeds {r['seed0']}+"
                      for n, r in ROOMS.items())
    print(f"\nCalibration rooms (not the benchmark's): {rooms}; {a.positions} talkers per room and RT60 "
          f"({a.linear_positions} for a linear array)")
    print(f"\nWith localize.py's constants (REFINE_BAND_HZ {L.REFINE_BAND_HZ}, REFINE_PAIR_CYCLES "
          f"{L.REFINE_PAIR_CYCLES}, REFINE_SIGMA_SCALE {L.REFINE_SIGMA_SCALE}, LINEAR_SCALE_BIAS "
          f"{L.LINEAR_SCALE_BIAS}, LINEAR_DISAGREEMENT {L.LINEAR_DISAGREEMENT}, LINEAR_BEARING_FLOOR_DEG "
          f"{L.LINEAR_BEARING_FLOOR_DEG}, LINEAR_RANGE_INFLATION {L.LINEAR_RANGE_INFLATION}, LINEAR_MIN_COHERENCE "
          f"{L.LINEAR_MIN_COHERENCE}):")
    table(data, min_coh=L.LINEAR_MIN_COHERENCE)
    if a.no_fit:
        return 0
    if any(r and r[0]["axis"] is None for r in data.values()):
        s, w = fit_scale(data)
        print(f"\nREFINE_SIGMA_SCALE fitted: {s:.2f} (largest |log NEES/dof| over the planar arrays, rooms and "
              f"RT60s {w:.2f})")
    lin = {n: r for n, r in data.items() if r and r[0]["axis"] is not None}
    for n, recs in lin.items():
        c, frac, pct = fit_linear(recs, L.LINEAR_MIN_COHERENCE)
        frac_now, pct_now = _runs_now(recs)
        print(f"{n}: LINEAR_SIGMA_SCALE {c['sigma_scale']}, LINEAR_SCALE_BIAS {c['scale_bias']}, LINEAR_DISAGREEMENT "
              f"{c['disagreement']}, LINEAR_BEARING_FLOOR_DEG {c['floor_deg']}, LINEAR_RANGE_INFLATION "
              f"{c['range_inflation']}: {100 * frac:.1f} % of "
              f"{len(benchmark_draws(recs))} 8-talker runs with NEES/dof in [0.5, 2] (5/50/95 %: "
              f"{pct[0]:.2f}/{pct[1]:.2f}/{pct[2]:.2f}); localize.py's constants: {100 * frac_now:.1f} % "
              f"({pct_now[0]:.2f}/{pct_now[1]:.2f}/{pct_now[2]:.2f})")
        print("\nWith the fitted constants:")
        table({n: recs}, c, L.LINEAR_MIN_COHERENCE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
