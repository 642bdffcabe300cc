"""Benchmark of the static vision agent against OpenCV's MOG2 and KNN on simulator sequences.

    python tests/benchmarks/bench_vision.py [--quick] [--scenarios a,b] [--frames N]

Per sequence (agents/sim scenarios with ground-truth person masks: people walking, waving clutter,
lighting drift, boxes moved that stay), on the same frames, after the same warm-up and the same
post-processing (morphological cleanup, objects of at least ``min_area_px`` pixels), inside the
mirror ring:

- per-pixel precision / recall / F-measure of the foreground (truth: the renderer's mask > 0);
- frames per second at 640x480 on one core (cv2.setNumThreads(1)): ours = historical background
  + blobs (+ full detect: ghosts, projection, covariance), peers = ``apply`` alone;
- floor-position error of the detected people against ground truth (nearest person within 0.5 m),
  mean and 90th percentile, the mean NEES of the published covariance (2 for an honest 2-D
  covariance) and the share inside the chi2(2) 95% gate, detection rate and false detections/frame.

Floors (issue 7): F(ours) >= F(MOG2) on every sequence; fps(bg + blobs) >= 300 and >= fps(MOG2).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from agents.sim.camera_render import render_frame  # noqa: E402
from agents.sim.world import World  # noqa: E402
from agents.vision.background import HistoricalBackground  # noqa: E402
from agents.vision.blobs import BlobConfig, clean_mask, find_blobs  # noqa: E402
from agents.vision.detect import DetectConfig, VisionDetector  # noqa: E402
from agents.vision.omnicam import valid_pixel_mask  # noqa: E402

SEQUENCES = {
    "one_intruder": "person walking + stop, waving clutter, lighting drift",
    "two_crossing": "two people crossing, clutter, lighting drift",
    "boxes_moved": "boxes moved that stay, person, lighting drift 10%",
    "robot_pursuit": "person + moving robot, clutter, drift",
}
WARMUP = 30
GATE_M = 0.5
CHI2_95 = 5.991


def render(scenario: str, n_frames: int | None, seed: int = 0):
    w = World(scenario, seed=seed)
    cam_id = w.scenario.sensors.cameras[0].id
    place = w.scenario.camera(cam_id)
    n = int(w.duration_s * place.fps) if n_frames is None else min(n_frames, int(w.duration_s * place.fps))
    frames, masks, truth = [], [], []
    for i in range(n):
        t = i / place.fps
        bgr, mask = render_frame(w, cam_id, t, frame_index=i)
        frames.append(bgr)
        masks.append(mask)
        truth.append([(p.x_m, p.y_m) for p in w.people_at(t) if p.visible])
    return place.model, frames, masks, truth


def prf(tp: int, fp: int, fn: int) -> tuple[float, float, float]:
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return p, r, (2 * p * r / (p + r) if p + r else 0.0)


def score_masks(masks_pred, masks_true, ring) -> tuple[float, float, float]:
    tp = fp = fn = 0
    for pred, true in zip(masks_pred[WARMUP:], masks_true[WARMUP:]):
        p = (pred > 200) & ring
        t = (true > 0) & ring
        tp += int(np.count_nonzero(p & t))
        fp += int(np.count_nonzero(p & ~t))
        fn += int(np.count_nonzero(~p & t))
    return prf(tp, fp, fn)


def object_mask(fg: np.ndarray, cfg: BlobConfig = BlobConfig()) -> np.ndarray:
    """The post-processing every method gets: morphological cleanup (``clean_mask``) and only the
    connected components of at least ``min_area_px`` pixels (the objects the detector would keep)."""
    m = clean_mask((fg > 200).astype(np.uint8) * 255, cfg)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    keep = np.zeros(n, np.uint8)
    keep[1:] = (stats[1:, cv2.CC_STAT_AREA] >= cfg.min_area_px) * 255
    return keep[labels]


def masks_peer(make, frames, ring_u8):
    sub = make()
    return [object_mask(cv2.bitwise_and(sub.apply(f), ring_u8)) for f in frames]


def masks_ours(cam, frames, config: DetectConfig):
    det = VisionDetector(cam, config)
    results = [det.process(f) for f in frames]
    return [object_mask(r.foreground, config.blobs) for r in results], results


def speeds(cam, frames, rounds: int = 3, n: int = 100) -> dict[str, float]:
    """Frames per second, best of ``rounds`` rounds over the same ``n`` frames, one core.

    ours = HistoricalBackground.apply + find_blobs (the issue's floor), ours-Y = the same with the
    paper's Y-only test, full = VisionDetector.process (ghosts, projection, covariances), peers =
    MOG2 / KNN ``apply``.
    """
    clip = frames[:n]
    cfg = DetectConfig()
    y_only = cfg.background.model_copy(update={"chroma_floor": 0.0})
    state = {
        "ours": HistoricalBackground(cfg.background),
        "ours-Y": HistoricalBackground(y_only),
        "full": VisionDetector(cam, cfg),
        "MOG2": cv2.createBackgroundSubtractorMOG2(),
        "KNN": cv2.createBackgroundSubtractorKNN(),
    }
    centre = (cam.cx, cam.cy)

    def step(name, f):
        o = state[name]
        if name in ("ours", "ours-Y"):
            find_blobs(f, o.apply(f), centre, cfg.blobs)
        elif name == "full":
            o.process(f)
        else:
            o.apply(f)

    # interleaved frame by frame, so a load change on the shared machine hits every method alike
    best = {k: 0.0 for k in state}
    for _ in range(rounds):
        spent = {k: 0.0 for k in state}
        for f in clip:
            for name in state:
                t0 = time.perf_counter()
                step(name, f)
                spent[name] += time.perf_counter() - t0
        for name in state:
            best[name] = max(best[name], len(clip) / spent[name])
    return best


def score_positions(results, truth):
    errs, nees, n_truth, n_hit, n_false = [], [], 0, 0, 0
    for r, people in zip(results[WARMUP:], truth[WARMUP:]):
        n_truth += len(people)
        used = set()
        for d in r.detections:
            if not people:
                n_false += 1
                continue
            dist = [np.hypot(d.z[0] - x, d.z[1] - y) for x, y in people]
            j = int(np.argmin(dist))
            if dist[j] > GATE_M or j in used:
                n_false += 1
                continue
            used.add(j)
            e = d.z - np.array(people[j])
            errs.append(dist[j])
            nees.append(float(e @ np.linalg.solve(d.R, e)))
        n_hit += len(used)
    n_frames = max(len(results) - WARMUP, 1)
    errs, nees = np.array(errs), np.array(nees)
    return {
        "err_mean_m": float(errs.mean()) if errs.size else float("nan"),
        "err_p90_m": float(np.percentile(errs, 90)) if errs.size else float("nan"),
        "nees": float(nees.mean()) if nees.size else float("nan"),
        "in_gate95": float(np.mean(nees < CHI2_95)) if nees.size else float("nan"),
        "det_rate": n_hit / n_truth if n_truth else float("nan"),
        "false_per_frame": n_false / n_frames,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 sequences x 150 frames")
    ap.add_argument("--scenarios", default=None, help="comma-separated scenario names")
    ap.add_argument("--frames", type=int, default=None, help="frames per sequence (default: whole scenario)")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    names = args.scenarios.split(",") if args.scenarios else list(SEQUENCES)
    n_frames = args.frames
    if args.quick:
        names = names[:2] if not args.scenarios else names
        n_frames = n_frames or 150
    rows, ok = [], True
    for name in names:
        cam, frames, masks, truth = render(name, n_frames)
        ring = valid_pixel_mask(cam)
        ring_u8 = ring.astype(np.uint8) * 255
        cfg = DetectConfig()
        cfg_y = cfg.model_copy(update={"background": cfg.background.model_copy(update={"chroma_floor": 0.0})})
        ours_masks, results = masks_ours(cam, frames, cfg)
        y_masks, _ = masks_ours(cam, frames, cfg_y)
        f = {
            "ours": score_masks(ours_masks, masks, ring),
            "ours-Y": score_masks(y_masks, masks, ring),
            "MOG2": score_masks(masks_peer(cv2.createBackgroundSubtractorMOG2, frames, ring_u8), masks, ring),
            "KNN": score_masks(masks_peer(cv2.createBackgroundSubtractorKNN, frames, ring_u8), masks, ring),
        }
        fps = speeds(cam, frames)
        pos = score_positions(results, truth)
        floor_f = f["ours"][2] >= f["MOG2"][2]
        floor_fps = fps["ours"] >= 300 and fps["ours"] >= fps["MOG2"]
        ok &= floor_f and floor_fps
        rows.append((name, len(frames), f, fps, pos, floor_f, floor_fps))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nbench_vision: {len(rows)} sequences, warm-up {WARMUP} frames, one core, 640x480, "
          f"load average {load:.1f} on {os.cpu_count()} cores (fps are best of 3 rounds)")
    print("ours = historical background (002 Eq. 1-2) + chroma test + ghosts; ours-Y = Y only (as in 002)\n")
    print(f"{'sequence':14s} {'frames':>6s} | {'F ours':>6s} {'ours-Y':>6s} {'MOG2':>6s} {'KNN':>6s} | "
          f"{'P/R ours':>11s} {'P/R MOG2':>11s} | {'fps ours':>8s} {'ours-Y':>6s} {'full':>6s} {'MOG2':>6s} "
          f"{'KNN':>6s} | {'err m':>6s} {'p90 m':>6s} {'NEES':>5s} {'gate95':>6s} {'det%':>5s} {'false/f':>7s} "
          f"| F  fps")
    for name, n, f, fps, pos, flf, flp in rows:
        print(f"{name:14s} {n:6d} | {f['ours'][2]:6.3f} {f['ours-Y'][2]:6.3f} {f['MOG2'][2]:6.3f} "
              f"{f['KNN'][2]:6.3f} | {f['ours'][0]:5.2f}/{f['ours'][1]:5.2f} {f['MOG2'][0]:5.2f}/{f['MOG2'][1]:5.2f} | "
              f"{fps['ours']:8.0f} {fps['ours-Y']:6.0f} {fps['full']:6.0f} {fps['MOG2']:6.0f} {fps['KNN']:6.0f} | "
              f"{pos['err_mean_m']:6.3f} {pos['err_p90_m']:6.3f} {pos['nees']:5.2f} {pos['in_gate95']:6.2f} "
              f"{100 * pos['det_rate']:5.1f} {pos['false_per_frame']:7.2f} | {'ok' if flf else 'NO'} "
              f"{'ok' if flp else 'NO'}")
    print("\nfloor: F(ours) >= F(MOG2) per sequence; fps(background + blobs) >= 300 and >= fps(MOG2)")
    print(f"overall: {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
