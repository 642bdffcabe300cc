"""Localization on real speech through simulated rooms, every sample array (issue 21, item 5).

    OMP_NUM_THREADS=1 python tests/benchmarks/bench_real_localization.py [--quick] [--arrays a,b]

The dry speech of ../shared/realdata/dry_speech/ (6 real recordings, FRIDA/Pyramic source signals)
through pyroomacoustics shoebox rooms (image sources, seeded): room 6 x 5 x 3 m, RT60 0.3 and 0.6 s
(inverse Sabine), the array at (2.6, 2.4), talkers at 1.5 m height, 1.2-3 m away at seeded random
azimuths (the front half-plane for the linear array), white sensor noise at 25 dB SNR. Every array of
deploy/arrays/ (channel maps dropped: the simulated channels are the microphones).

Same blocks for everyone: 0.5 s blocks of active speech (block energy above 10 % of the loudest).
  - ours: agents.acoustic.localization.localize.localize_frames on the 8 frames of 1024 samples of the
    block (default LocalizerConfig, talker height 1.5 m known, as the agent's 'voiced' class); its
    published bearing std is the one of the measurement model (the Localizer's motion term for moving
    talkers is not added: these talkers stand still). For the arrays other than the 32-ring that is the
    all-pair steered response's maximum near the hyperbolic fit and the sandwich variance of its curvature
    (srp_refine.py), plus for the linear array the broadside-pull terms and the fit-range inflation; their
    constants (localize.py REFINE_*, LINEAR_*) were calibrated on other rooms and seeds (7 x 4.5 x 2.8 m,
    RT60 0.4 / 0.7 s, seeds 5000+; 5.5 x 6 x 3.2 m, RT60 0.35 / 0.55 s, seeds 7000+:
    tests/benchmarks/calibrate_localization.py), never on this benchmark's;
  - pyroomacoustics.doa SRP-PHAT, NormMUSIC and MUSIC on the STFT of the same block (nfft 1024, hop 512,
    300-3500 Hz, 1-degree azimuth grid, the array's planar positions).
A linear array cannot tell front from back: everyone is scored against the nearer of the truth and its
mirror (ours states the ambiguity in attrs). Reported per array: blocks, ours' fix rate, median / mean
bearing error (deg) of each method on the blocks ours fixed (the same blocks for all; a block ours
declines - incoherent, ambiguous, unobservable - is scored for nobody, so the fix rate is part of the
result; the peers' errors on all blocks follow in brackets), our median claimed sigma and NEES per
degree of freedom (bearing, 1 dof). Floors per array: ours' median and mean error no worse than the
best peer's; NEES/dof in [0.5, 2]. --dump FILE writes one JSON line per block (talker, truth, ours' error,
claimed sigma and fit range, the peers' errors): which talkers make a mean.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import pyroomacoustics as pra  # noqa: E402
import soundfile as sf  # noqa: E402

from agents.acoustic.array import (linear_axis_rad, load_array_yaml, mic_positions_sensor,  # noqa: E402
                                   mic_positions_sensor_3d)
from agents.acoustic.localization.localize import LocalizerConfig, localize_frames  # noqa: E402

FS = 16000
ROOM = (6.0, 5.0, 3.0)
ARRAY_XY = (2.6, 2.4)
SRC_Z = 1.5
BLOCK = 8 * 1024
PEERS = ("SRP", "NormMUSIC", "MUSIC")
SPEECH = sorted((ROOT.parent / "shared" / "realdata" / "dry_speech").glob("*.wav"))


def _wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


def _err(est, truth, axis):
    e = abs(float(_wrap(est - truth)))
    if axis is not None:  # front-back: the nearer of truth and its mirror across the array axis
        e = min(e, abs(float(_wrap(est - (2 * axis - truth)))))
    return e


def _progress(msg):
    print(msg, file=sys.stderr, flush=True)


def simulate(arr, rt60, src_xy, speech, seed, room_dim=ROOM, array_xy=ARRAY_XY):
    """(n_mics, n) float signals at the array's microphones (site: array centre at array_xy in a room_dim
    shoebox; the defaults are this benchmark's, calibrate_localization.py passes its own rooms)."""
    e_abs, max_order = pra.inverse_sabine(rt60, room_dim)
    room = pra.ShoeBox(room_dim, fs=FS, materials=pra.Material(e_abs), max_order=min(max_order, 20))
    p = mic_positions_sensor_3d(arr)
    mics = np.c_[p[:, :2] + np.array(array_xy), arr.height_m + p[:, 2]].T
    room.add_microphone_array(mics)
    room.add_source([src_xy[0], src_xy[1], SRC_Z], signal=speech)
    room.simulate()
    x = room.mic_array.signals[:, : len(speech) + 2000]
    rng = np.random.default_rng(seed)
    sig_pow = np.mean(x**2)
    return (x + rng.standard_normal(x.shape) * np.sqrt(sig_pow / 10 ** (25.0 / 10))).astype(np.float32)


def blocks(x):
    n = x.shape[1] // BLOCK
    e = np.array([np.mean(x[:, k * BLOCK:(k + 1) * BLOCK] ** 2) for k in range(n)])
    return [x[:, k * BLOCK:(k + 1) * BLOCK] for k in range(n) if e[k] > 0.1 * e.max()]


def ours(block, arr, cfg, out=None):
    """(bearing rad, claimed std rad) of ours on one block, (None, None) without a fix; out: a dict that receives
    the fix's attrs (--dump)."""
    frames = block.reshape(arr.n_mics, 8, 1024).transpose(1, 0, 2)
    f = localize_frames(frames, arr, cfg, 0.0, source_height_m=SRC_Z)
    if f is None:
        return None, None
    if out is not None:
        out.update(f.attrs)
    if f.kind == "bearing":
        return float(f.z[0]), float(f.attrs["bearing_std_rad"])
    d = f.z - np.array([arr.x_m, arr.y_m])
    return float(np.arctan2(d[1], d[0]) - arr.heading_rad), float(f.attrs["bearing_std_rad"])


def peers(block, arr):
    L = mic_positions_sensor(arr).T  # (2, M) planar
    X = pra.transform.stft.analysis(block.T, 1024, 512).transpose([2, 1, 0])  # (M, F, snapshots)
    out = {}
    grid = np.deg2rad(np.arange(-180.0, 180.0, 1.0))
    for name in PEERS:
        d = pra.doa.algorithms[name](L, FS, 1024, c=arr.sound_speed_mps, num_src=1, azimuth=grid)
        d.locate_sources(X, freq_range=[300.0, 3500.0])
        out[name] = float(d.azimuth_recon[0])
    return out


def run_array(path, rt60s, n_pos, seed0, dump=None):
    arr = load_array_yaml(path).model_copy(update=dict(channel_map=None, n_channels=None, x_m=ARRAY_XY[0],
                                                       y_m=ARRAY_XY[1], heading_rad=0.0))
    axis = linear_axis_rad(arr)
    cfg = LocalizerConfig(source_height_m=SRC_Z)
    res = {"ours": [], "sigma": [], "nees": [], "nofix": 0, **{p: [] for p in PEERS}, **{p + "_all": [] for p in PEERS}}
    n_blocks = 0
    t_ours = t_peer = 0.0
    for ir, rt60 in enumerate(rt60s):
        for k in range(n_pos):
            seed = seed0 + 100 * ir + k
            rng = np.random.default_rng(seed)
            r = rng.uniform(1.2, 2.2)
            az = rng.uniform(0.15, np.pi - 0.15) if axis is not None else rng.uniform(-np.pi, np.pi)
            src = (ARRAY_XY[0] + r * np.cos(az), ARRAY_XY[1] + r * np.sin(az))
            speech, fs = sf.read(SPEECH[(k + ir) % len(SPEECH)], dtype="float32")
            assert fs == FS
            x = simulate(arr, rt60, src, speech, seed)
            for j, b in enumerate(blocks(x)):
                n_blocks += 1
                attrs: dict = {}
                t = time.process_time()
                est, sig = ours(b, arr, cfg, attrs)
                t_ours += time.process_time() - t
                if est is None:
                    res["nofix"] += 1
                else:
                    e = _err(est, az, axis)
                    res["ours"].append(e)
                    res["sigma"].append(sig)
                    res["nees"].append((e / sig) ** 2)
                t = time.process_time()
                pv = peers(b, arr)
                for name, v in pv.items():
                    res[name + "_all"].append(_err(v, az, axis))
                    if est is not None:
                        res[name].append(_err(v, az, axis))
                t_peer += time.process_time() - t
                if dump is not None:
                    dump.write(json.dumps(dict(
                        array=arr.array_id, seed=seed0, rt60_s=rt60, talker=k, talker_seed=seed, range_m=round(r, 3),
                        azimuth_deg=round(float(np.rad2deg(az)), 2), block=j,
                        ours_err_deg=None if est is None else round(float(np.rad2deg(_err(est, az, axis))), 3),
                        ours_sigma_deg=None if est is None else round(float(np.rad2deg(sig)), 3),
                        fit_range_m=attrs.get("range_m"),
                        **{f"{p}_err_deg": round(float(np.rad2deg(_err(v, az, axis))), 3) for p, v in pv.items()})) + "\n")
            _progress(f"  {arr.array_id}: RT60 {rt60:.1f} s, talker {k + 1}/{n_pos} at {r:.1f} m, "
                      f"{np.rad2deg(az):.0f} deg: {n_blocks} blocks so far")
    res["blocks"] = n_blocks
    res["t_ours"], res["t_peer"] = t_ours, t_peer
    return arr.array_id, res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one RT60, 2 talkers per array")
    ap.add_argument("--arrays", default=None, help="comma-separated stems of deploy/arrays/*.yaml")
    ap.add_argument("--positions", type=int, default=4, help="talker positions per room")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dump", default=None, help="write one JSON line per block here (talker, truth, ours' error, "
                    "claimed sigma and fit range, the peers' errors): which talkers make a mean")
    a = ap.parse_args(argv)
    paths = sorted((ROOT / "deploy" / "arrays").glob("*.yaml"))
    if a.arrays:
        paths = [p for p in paths if p.stem in a.arrays.split(",")]
    rt60s = (0.4,) if a.quick else (0.3, 0.6)
    n_pos = 2 if a.quick else a.positions
    rows = []
    dump = open(a.dump, "w") if a.dump else None
    try:
        for i, p in enumerate(paths):
            _progress(f"[{i + 1}/{len(paths)}] {p.stem}")
            rows.append(run_array(p, rt60s, n_pos, a.seed, dump))
    finally:
        if dump is not None:
            dump.close()
    print()
    print(f"Real dry speech (../shared/realdata/dry_speech) through pyroomacoustics rooms {ROOM} m, RT60 "
          f"{', '.join(f'{r:.1f}' for r in rt60s)} s, {n_pos} talkers per room, 25 dB SNR; 0.5 s blocks")
    hdr = (f"{'array':<13} {'blocks':>6} {'fix%':>5} | {'ours med/mean':>13} | " +
           " | ".join(f"{p + ' med/mean':>18}" for p in PEERS) +
           f" | {'sigma med':>9} {'NEES/dof':>8} | {'cpu ours/SRP':>12} | floors")
    print(hdr)
    print("-" * len(hdr))
    ok_all = True
    for name, r in rows:
        d = {m: np.rad2deg(np.array(r[m])) for m in ("ours",) + PEERS}
        med = {m: float(np.median(v)) if len(v) else np.nan for m, v in d.items()}
        mean = {m: float(np.mean(v)) if len(v) else np.nan for m, v in d.items()}
        best_med = min(med[p] for p in PEERS)
        best_mean = min(mean[p] for p in PEERS)
        nees = float(np.mean(r["nees"])) if r["nees"] else np.nan
        f_err = med["ours"] <= best_med and mean["ours"] <= best_mean
        f_nees = 0.5 <= nees <= 2.0
        ok_all &= f_err and f_nees
        fix = 100.0 * len(r["ours"]) / max(r["blocks"], 1)
        all_med = {p: float(np.median(np.rad2deg(r[p + "_all"]))) for p in PEERS}
        ratio = r["t_ours"] / max(r["t_peer"] / len(PEERS), 1e-9)
        print(f"{name:<13} {r['blocks']:>6} {fix:>5.0f} | {med['ours']:>6.2f}/{mean['ours']:<6.2f} | " +
              " | ".join(f"{med[p]:>5.2f}/{mean[p]:<5.2f}({all_med[p]:5.2f})" for p in PEERS) +
              f" | {np.rad2deg(np.median(r['sigma'])) if r['sigma'] else np.nan:>9.2f} {nees:>8.2f} | "
              f"{ratio:>12.2f} | error<=best peer {'ok' if f_err else 'FAIL'} "
              f"({best_med:.2f}/{best_mean:.2f}), NEES/dof in [0.5, 2] {'ok' if f_nees else 'FAIL'}")
    print("(errors in degrees on the blocks ours fixed; in brackets: a peer's median on all blocks; cpu: "
          "process time of ours per block over one peer's mean)")
    print("all floors met" if ok_all else "FLOORS NOT MET (FAIL rows above)")
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
