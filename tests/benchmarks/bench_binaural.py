"""Binaural speaker localization on the robot's head (issue 23, item 8): seed 000 (bob) and seed 001 (sig) against
pyroomacoustics' SRP-PHAT and MUSIC on the same two microphones.

Scenes: a 6 x 5 x 3 m shoebox room at RT60 0.2 / 0.4 / 0.6 s, the head (rigid sphere, ears 18 cm apart) at
(3.0, 2.5) m, 1.6 m high (``--head-z``; the talkers' mouths are at 1.5-1.7 m: two ears measure the lateral angle,
which equals the azimuth only for a source near the ears' plane), facing +x, 1-3 simultaneous talkers 1.2-2.2 m
away at azimuths within +-60 deg (two or three talkers at least 25 deg apart), real dry speech (``../shared/realdata/dry_speech``, one voice per talker, looped to
the scene length; ``--synthetic``: the simulator's speech-like signals), sensor noise 20 dB SPL. The ear signals
are rendered by ``agents/sim/binaural.py`` (pyroomacoustics image sources, each image through the rigid-sphere
transfer of ``agents/robot/head/sphere.py`` on each ear).

Per 1 s window (the localizer's curve integrated over the window; the peers get the window's STFT):

- audio-only azimuth error: one talker, the window's strongest peak against the truth (a binaural head cannot
  tell front from back: both sides report the lateral angle, within +-60 deg it is the azimuth);
- talkers found: several talkers, the window counts as found when each talker has one of the ``n`` strongest peaks
  within 5 deg (windows where a talker is silent, its dry signal below 10 % of its mean window energy, are left
  out);
- real-time factor: CPU time (``time.process_time``, one core: ``OMP_NUM_THREADS=1``) per second of audio, the
  localizer fed 0.1 s blocks like the agent, the peers per window (their STFT included).

Peers: ``pyroomacoustics.doa`` SRP-PHAT and MUSIC, two microphones at the ear positions (free field: they know
nothing of the head), nfft 512, 300-3500 Hz, the same 181-point grid of -90..90 deg.

Floors (issue 23): audio-only mean error <= 5 deg within +-60 deg with one talker at RT60 0.4 s; both talkers of a
two-talker scene found in >= 90 % of the 1 s windows; real-time factor < 0.5. The audio-visual rows are a section
of their own (``_binaural_av.py``, ``--sections av``): the seed 000 localizer with the head camera's faces,
Algorithm I activity (floor >= 97 % with a false lip movement present) and the audio-visual error of talkers in
view (floor <= 1 deg). ``--sections latency`` (``_head_latency.py``) measures capture -> published live: a
router, the robot agent's process on a head scenario beside one CPU burner (floor: p95 <= 200 ms, seed 001's
figure).

    OMP_NUM_THREADS=1 .venv/bin/python tests/benchmarks/bench_binaural.py [--quick] [--scenes N] [--seed S]
        [--synthetic] [--methods bob,sig,srp,music] [--sections audio,av,latency]
"""

from __future__ import annotations

import argparse
import glob
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from agents.robot.head.binaural import AZIMUTH_GRID_DEG, BinauralConfig  # noqa: E402
from agents.robot.head.localize import make_localizer  # noqa: E402
from agents.sim.binaural import (BinauralScene, HeadPose, RoomSpec, Talker, render_binaural,  # noqa: E402
                                 speech_like_signal)

FS = 16000
ROOM = (6.0, 5.0, 3.0)
HEAD_XY = (3.0, 2.5)
WINDOW_S = 1.0
BLOCK_S = 0.1
FOUND_DEG = 5.0
ERROR_FLOOR_DEG = 5.0
FOUND_FLOOR = 0.90
RT_FLOOR = 0.5
DRY = ROOT.parent / "shared" / "realdata" / "dry_speech"


# ------------------------------------------------------------------------------------------------ scenes
def voices(n_samples: int, synthetic: bool, rng: np.random.Generator) -> list[np.ndarray]:
    """Source signals (Pa at 1 m, 0.05 Pa RMS over speech) of ``n_samples``: the real dry voices, looped."""
    files = sorted(glob.glob(str(DRY / "*.wav")))
    if synthetic or not files:
        return [speech_like_signal(n_samples / FS, FS, rng) for _ in range(6)]
    import soundfile as sf
    out = []
    for f in files:
        x, fs = sf.read(f, dtype="float64")
        if fs != FS:
            raise SystemExit(f"{f}: expected {FS} Hz, got {fs}")
        x = x if x.ndim == 1 else x[:, 0]
        x = np.tile(x, int(math.ceil(n_samples / len(x))))[:n_samples]
        frame = x[: len(x) // 320 * 320].reshape(-1, 320)
        e = np.mean(frame ** 2, axis=1)
        rms = math.sqrt(float(np.mean(e[e > e.max() * 1e-3])))
        out.append(x * (0.05 / rms))
    return out


def draw_azimuths(rng: np.random.Generator, n: int, min_sep_deg: float = 25.0) -> list[float]:
    while True:
        az = list(rng.uniform(-60.0, 60.0, n))
        if n == 1 or min(abs(a - b) for i, a in enumerate(az) for b in az[i + 1:]) >= min_sep_deg:
            return az


def make_scene(rng: np.random.Generator, rt60_s: float, n_talkers: int, dur_s: float, synthetic: bool,
               head_z_m: float = 1.6):
    head = HeadPose(HEAD_XY[0], HEAD_XY[1], head_z_m, 0.0, 0.0)
    pool = voices(int(dur_s * FS), synthetic, rng)
    pick = rng.choice(len(pool), n_talkers, replace=False)
    talkers = []
    for k, (az, vi) in enumerate(zip(draw_azimuths(rng, n_talkers), pick)):
        r = rng.uniform(1.2, 2.2)
        pos = (head.x_m + r * math.cos(math.radians(az)), head.y_m + r * math.sin(math.radians(az)),
               rng.uniform(1.5, 1.7))
        talkers.append(Talker(f"t{k}", pos, pool[vi]))
    return BinauralScene(RoomSpec(ROOM, rt60_s), head, tuple(talkers), FS), [pool[v] for v in pick]


def lateral(az_deg: float) -> float:
    return math.degrees(math.asin(max(-1.0, min(1.0, math.sin(math.radians(az_deg))))))


# ------------------------------------------------------------------------------------------------ methods
def run_ours(method: str, left: np.ndarray, right: np.ndarray, n_src: int):
    """Peaks per 1 s window and the CPU seconds, the localizer fed BLOCK_S blocks.

    A window's peaks are the localizer's own (``AzimuthFrames.peaks``, at most ``max(3, n_src)``) at the last
    frame ending in the window: its window curve's peaks (``find_peaks``), for seed 000 with their positions
    refined on the high channels' curve (``binaural_bob``'s module docstring).
    """
    cfg = BinauralConfig(method=method, integration_s=WINDOW_S, max_peaks=max(3, n_src))
    loc = make_localizer(cfg)
    block = int(BLOCK_S * FS)
    frame_peaks, times = [], []
    t0 = time.process_time()
    for i in range(0, len(left), block):
        out = loc.process(left[i:i + block], right[i:i + block])
        frame_peaks += out.peaks
        times.append(out.times_s)
    cpu = time.process_time() - t0
    t = np.concatenate(times)
    frame = cfg.frame_s
    peaks = []
    for w in range(int(len(left) / FS / WINDOW_S)):
        t_end = (w + 1) * WINDOW_S
        j = int(np.searchsorted(t, t_end - frame / 2 + 1e-9)) - 1   # last frame ending in the window
        peaks.append(list(frame_peaks[j]) if j >= 0 else [])
    return peaks, cpu


def run_pra(name: str, left: np.ndarray, right: np.ndarray, n_src: int):
    import pyroomacoustics as pra
    nfft = 512
    mics = np.array([[0.0, 0.0], [0.09, -0.09]])          # (dim, M): left ear (y = +a), right ear
    grid = np.radians(AZIMUTH_GRID_DEG)
    doa = pra.doa.algorithms[name](mics, FS, nfft, c=343.0, num_src=n_src, azimuth=grid)
    peaks = []
    t0 = time.process_time()
    for w in range(int(len(left) / FS / WINDOW_S)):
        seg = np.stack([left, right])[:, int(w * WINDOW_S * FS):int((w + 1) * WINDOW_S * FS)]
        X = np.array([pra.transform.stft.analysis(s, nfft, nfft // 2).T for s in seg])   # (M, F, S)
        doa.locate_sources(X, num_src=n_src, freq_range=[300.0, 3500.0])
        az = [math.degrees(a) for a in np.atleast_1d(doa.azimuth_recon)]
        az = [lateral(a) for a in az]
        peaks.append([(a, 1.0) for a in az])
    return peaks, time.process_time() - t0


METHODS = {
    "bob": ("seed 000 (gammatone, skeleton)", lambda l, r, n: run_ours("bob", l, r, n)),
    "sig": ("seed 001 (IPD/IID, D-S)", lambda l, r, n: run_ours("sig", l, r, n)),
    "srp": ("pyroomacoustics SRP-PHAT", lambda l, r, n: run_pra("SRP", l, r, n)),
    "music": ("pyroomacoustics MUSIC", lambda l, r, n: run_pra("MUSIC", l, r, n)),
}


# ------------------------------------------------------------------------------------------------ scoring
def window_active(dry: list[np.ndarray], n_windows: int) -> np.ndarray:
    """(talkers, windows) bool: the talker's dry signal holds at least 10 % of its mean window energy."""
    w = int(WINDOW_S * FS)
    e = np.array([[np.sum(x[i * w:(i + 1) * w] ** 2) for i in range(n_windows)] for x in dry])
    return e >= 0.1 * e.mean(axis=1, keepdims=True)


def score_scene(peaks, truth_deg: list[float], active: np.ndarray):
    """(errors of a one-talker scene, found flags of a several-talker scene) over the windows."""
    errs, found = [], []
    n = len(truth_deg)
    for w, pk in enumerate(peaks):
        if not active[:, w].all():
            continue
        if n == 1:
            errs.append(abs(pk[0][0] - lateral(truth_deg[0])) if pk else 90.0)
        else:
            top = [p[0] for p in pk[:n]]
            found.append(all(any(abs(a - lateral(t)) <= FOUND_DEG for a in top) for t in truth_deg))
    return errs, found


def audio_only_section(args) -> list[tuple]:
    """Rows: (method, RT60, talkers, metric, value, floor text, ok or None)."""
    rng = np.random.default_rng(args.seed)
    rows = []
    conds = [(0.2, 1), (0.4, 1), (0.6, 1), (0.2, 2), (0.4, 2), (0.6, 2), (0.4, 3)]
    if args.quick:
        conds = [(0.4, 1), (0.4, 2)]
    methods = args.methods.split(",")
    stats = {(m, c): {"err": [], "found": [], "cpu": 0.0, "audio_s": 0.0} for m in methods for c in conds}
    for ci, (rt60, n) in enumerate(conds):
        for s in range(args.scenes):
            scene, dry = make_scene(rng, rt60, n, args.duration, args.synthetic, args.head_z)
            ren = render_binaural(scene, duration_s=args.duration, seed=s)
            truth = [ren.azimuth_deg[t.id] for t in scene.talkers]
            n_w = int(args.duration / WINDOW_S)
            active = window_active(dry, n_w)
            for m in methods:
                peaks, cpu = METHODS[m][1](ren.left, ren.right, n)
                e, f = score_scene(peaks, truth, active)
                st = stats[(m, (rt60, n))]
                st["err"] += e
                st["found"] += f
                st["cpu"] += cpu
                st["audio_s"] += args.duration
            print(f"  [{ci + 1}/{len(conds)}] RT60 {rt60} s, {n} talker(s), scene {s + 1}/{args.scenes}: "
                  f"truth {', '.join(f'{t:+.1f}' for t in truth)} deg", flush=True)
    for (m, (rt60, n)), st in stats.items():
        rt = st["cpu"] / max(st["audio_s"], 1e-9)
        if n == 1:
            err = float(np.mean(st["err"])) if st["err"] else math.nan
            floor = rt60 == 0.4 and m in ("bob", "sig")
            rows.append((m, rt60, n, "mean error (deg)", err, f"<= {ERROR_FLOOR_DEG}" if floor else "",
                         (err <= ERROR_FLOOR_DEG) if floor else None))
            p90 = float(np.percentile(st["err"], 90)) if st["err"] else math.nan
            rows.append((m, rt60, n, "90th pct error (deg)", p90, "", None))
        else:
            share = float(np.mean(st["found"])) if st["found"] else math.nan
            floor = n == 2 and m in ("bob", "sig")
            rows.append((m, rt60, n, f"all found <= {FOUND_DEG:g} deg (share of windows, {len(st['found'])})",
                         share, f">= {FOUND_FLOOR}" if floor else "", (share >= FOUND_FLOOR) if floor else None))
        ours = m in ("bob", "sig")
        rows.append((m, rt60, n, "real-time factor (CPU s / s)", rt, f"< {RT_FLOOR}" if ours else "",
                     (rt < RT_FLOOR) if ours else None))
    return rows


def av_section(args) -> list[tuple]:
    """The audio-visual rows: ``_binaural_av.av_rows``."""
    from tests.benchmarks._binaural_av import av_rows
    return av_rows(args)


#: the table's sections, in order: each takes the parsed arguments and returns rows
#: (method, RT60 s, talkers, metric, value, floor, ok: True/False or None when the row has no floor)
def latency_section(args) -> list[tuple]:
    """The live latency rows: ``_head_latency.latency_rows`` (a router, the robot agent's process on a head
    scenario, a CPU burner; about 2 minutes, so not in the default sections)."""
    from tests.benchmarks._head_latency import latency_rows
    return latency_rows(args)


SECTIONS = {"audio": ("audio only", audio_only_section),
            "av": ("audio-visual (seed 000 Algorithms I and II)", av_section),
            "latency": ("capture -> published measurement, live (seed 001's 200 ms)", latency_section)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="RT60 0.4 s, 1 and 2 talkers, 2 scenes")
    ap.add_argument("--scenes", type=int, default=None, help="scenes per condition (default 6, quick 2)")
    ap.add_argument("--duration", type=float, default=4.0, help="scene length (s)")
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--head-z", type=float, default=1.6, help="height of the head's centre (m); the mouths are at "
                    "1.5-1.7 m: a lower head hears them from above, on a cone of smaller lateral angle")
    ap.add_argument("--synthetic", action="store_true", help="speech-like signals instead of the real voices")
    ap.add_argument("--methods", default="bob,sig,srp,music")
    ap.add_argument("--sections", default="audio,av", help="audio (audio-only rows), av (audio-visual "
                    "rows), latency (live capture -> published, a robot process; not in the default)")
    args = ap.parse_args(argv)
    if args.scenes is None:
        args.scenes = 2 if args.quick else 6
    if os.environ.get("OMP_NUM_THREADS") != "1":
        print("note: set OMP_NUM_THREADS=1 for one-core timings", flush=True)
    names = {k: v[0] for k, v in METHODS.items()}
    all_rows = []
    chosen = [k.strip() for k in args.sections.split(",") if k.strip()]
    unknown = [k for k in chosen if k not in SECTIONS]
    if unknown:
        ap.error(f"--sections: unknown {unknown}; choose from {sorted(SECTIONS)}")
    for key in [k for k in SECTIONS if k in chosen]:
        title, fn = SECTIONS[key]
        print(f"== {title}", flush=True)
        rows = fn(args)
        all_rows += rows
        print(f"\n{'method':<34} {'RT60':>5} {'talk':>4}  {'metric':<46} {'value':>8}  {'floor':<8} ok")
        for m, rt60, n, metric, val, floor, ok in rows:
            flag = "" if ok is None else ("ok" if ok else "FAIL")
            print(f"{names.get(m, m):<34} {rt60:>5} {n:>4}  {metric:<46} {val:>8.3f}  {floor:<8} {flag}")
        print()
    failed = [r for r in all_rows if r[6] is False]
    print(f"{len(failed)} floor(s) failed" if failed else "all floors met")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
