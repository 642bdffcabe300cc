"""The audio-visual rows of ``bench_binaural.py`` (issue 23 item 8, ``--sections av``): Algorithm I activity and
the audio-visual azimuth error of talkers in view, scored by ``agents/robot/head/av_eval.py``."""

from __future__ import annotations

import math

import numpy as np

from agents.robot.head.binaural import BinauralConfig
from agents.robot.head.localize import make_localizer
from agents.sim.binaural import render_binaural

FS = 16000
AV_FLOOR_DEG = 1.0
ACTIVITY_FLOOR = 0.97


def av_rows(args) -> list[tuple]:
    """The audio-visual rows (issue 23 item 8; agents/robot/head/av_eval.py): seeded scenes of
    ``agents.sim.binaural.benchmark_scene`` (1 or 2 talkers and a silent talker moving its lips, within +-20 deg
    and 12 deg apart so that the faces are in the camera's view, or the first talker occluded; the head at
    ``--head-z``, 1.6 m, as in the audio rows: a camera at the old 1.2 m cut the top of near faces off, and the
    detector missed them) with their head camera (``agents.sim.face_camera``, 25 fps, 50 deg), the seed 000
    localizer on the whole scene, faces by the Haar detector on every 5th frame, Algorithm I (activity per 0.5 s segment from the
    Eq. 6 extraction toward each face; the localizer's per-frame curve says which face is louder) and Algorithm II
    (fusion per segment). Per RT60 and case: audio-only error,
    audio-visual error of talkers in view (floor <= 1 deg), of talkers not in view, and activity accuracy
    (floor >= 97 %, judged where the false lip movement is present; not judged when no face was matched), and
    the spurious speakers per segment (reported > 5 deg from every speaking talker), audio-only and
    audio-visual. Speech-like signals (the scene's)."""
    from agents.robot.head.av import ActivityConfig
    from agents.robot.head.av_eval import TalkerTruth, av_benchmark_rows, av_case
    from agents.robot.head.binaural_bob import extract_speaker
    from agents.robot.head.camera import HeadCameraModel
    from agents.robot.head.faces import FaceDetector, track_faces
    from agents.sim.binaural import active_segments, benchmark_scene
    from agents.sim.face_camera import render_frames

    cam = HeadCameraModel(640, 480, 50.0)
    seg_s = ActivityConfig().segment_s
    cases = [("1 talker + false lip", 1, 0), ("2 talkers + false lip", 2, 0), ("1 talker occluded + false lip", 1, 1)]
    rt60s = (0.4,) if args.quick else (0.2, 0.4, 0.6)
    rows = []
    for rt60 in rt60s:
        results = []
        for label, n, occ in cases:
            for s in range(args.scenes):
                seed = args.seed * 1000 + int(rt60 * 10) * 100 + n * 10 + occ * 5 + s
                scene = benchmark_scene(seed, rt60, n, false_lip=True, duration_s=args.duration, occluded=occ,
                                        azimuth_range_deg=20.0, min_separation_deg=12.0,  # in the 50 deg view
                                        head_z_m=args.head_z)  # the audio rows' head height (the robot's: 1.55 m)
                ren = render_binaural(scene, duration_s=args.duration, seed=seed)
                fr = make_localizer(BinauralConfig(method="bob")).process(ren.left, ren.right)
                times, frames, _ = render_frames(scene, args.duration, fps=25.0, camera=cam, seed=seed)
                series = track_faces(times, FaceDetector(cam).detect_series(frames, detect_every=5))
                starts = np.arange(int(args.duration / seg_s)) * seg_s
                truth = [TalkerTruth(t.id, ren.azimuth_deg[t.id], ren.audible[t.id], ren.lips_move[t.id],
                                     ren.visible[t.id] and cam.in_view(ren.azimuth_deg[t.id]),
                                     active_segments(t, FS, starts, seg_s)) for t in scene.talkers]
                results.append(av_case(label, fr.times_s, fr.frame_curve,
                                       lambda az, fr=fr: extract_speaker(fr, az, 8.0)[0], times, series, truth))
                print(f"  AV RT60 {rt60} s, {label}, scene {s + 1}/{args.scenes}: faces "
                      f"{results[-1].faces_matched} matched, {results[-1].faces_unmatched} unmatched", flush=True)
        for r in av_benchmark_rows("bob", results, AV_FLOOR_DEG, ACTIVITY_FLOOR):
            n = next(c[1] for c in cases if c[0] == r["case"])
            case = r["case"].replace(" + false lip", "")
            rows.append(("bob", rt60, n, f"{case}: audio-only error (deg)", r["audio_err_deg"], "", None))
            in_view = r["av_err_in_view_deg"]
            rows.append(("bob", rt60, n, f"{case}: AV error, in view (deg)", in_view,
                         f"<= {AV_FLOOR_DEG}" if math.isfinite(in_view) else "",
                         (in_view <= AV_FLOOR_DEG) if math.isfinite(in_view) else None))
            rows.append(("bob", rt60, n, f"{case}: AV error, not in view (deg)", r["av_err_not_in_view_deg"], "",
                         None))
            acc = r["activity_acc"]  # nan: no face matched in any scene of the row, nothing to judge
            rows.append(("bob", rt60, n, f"{case}: activity accuracy ({r['segments']} segs)", acc,
                         f">= {ACTIVITY_FLOOR}" if math.isfinite(acc) else "",
                         (acc >= ACTIVITY_FLOOR) if math.isfinite(acc) else None))
            rows.append(("bob", rt60, n, f"{case}: false lip judged silent", r["false_lip_acc"], "", None))
            rows.append(("bob", rt60, n, f"{case}: spurious speakers/seg, audio", r["audio_spurious_per_seg"], "",
                         None))
            rows.append(("bob", rt60, n, f"{case}: spurious speakers/seg, AV", r["av_spurious_per_seg"], "", None))
    return rows
