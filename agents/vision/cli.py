"""``dps vision ...``: offline detection, calibration, and the static vision agent process."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_commands(subparsers) -> None:
    """Add ``vision detect|calibrate|run`` to the ``dps`` subparsers."""
    p = subparsers.add_parser(
        "vision",
        help="static omnidirectional vision agent (002 sec. 3)",
        description="Static omnidirectional vision agent: historical background subtraction, colour "
        "blobs, floor positions with covariances, three principal colours (002 section 3).",
    )
    p.set_defaults(_parser=p)
    sub = p.add_subparsers(dest="vision_command", metavar="SUBCOMMAND")

    d = sub.add_parser(
        "detect",
        help="run the detector on a video file or image directory, print JSON Lines Measurements",
        description="Run background subtraction + blobs + floor projection on VIDEO (a video file or a "
        "directory of images) and print one Measurement (JSON Lines) per frame that has detections.",
    )
    d.add_argument("video", metavar="VIDEO", help="video file or directory of images (sorted by name)")
    d.add_argument("--calib", required=True, metavar="CALIB.yaml", help="camera calibration (dps vision calibrate)")
    d.add_argument("--masks", metavar="DIR", help="write the foreground masks as DIR/<frame index>.png")
    d.add_argument("--fps", type=float, default=None, metavar="F",
                   help="frame rate for the timestamps (default: from the file, else 15)")
    d.add_argument("--t0", type=float, default=0.0, metavar="UNIX_S", help="capture time of frame 0, UNIX s")
    d.add_argument("--config", metavar="DETECT.yaml", help="DetectConfig YAML (background/blobs/sigmas)")
    d.add_argument("--agent", default="vision1", help="agent id written in the Measurements")
    d.add_argument("--out", metavar="FILE.jsonl", help="write the Measurements here instead of stdout")
    d.set_defaults(func=cmd_detect)

    c = sub.add_parser(
        "calibrate",
        help="fit the camera model and pose to floor point correspondences",
        description="Estimate the unified-projection parameters (xi, gamma_x, gamma_y, cx, cy) and the "
        "camera pose in the site frame (x_m, y_m, height_m, yaw_rad) from floor correspondences. "
        'POINTS.json: [{"pixel": [u, v], "site": [x_m, y_m]}, ...]. Prints the RMS error.',
    )
    c.add_argument("points", metavar="POINTS.json", help="pixel <-> site floor correspondences")
    c.add_argument("--out", required=True, metavar="CALIB.yaml", help="output calibration YAML")
    c.add_argument("--init", metavar="CALIB.yaml", help="initial camera (default: built-in defaults)")
    c.add_argument("--width", type=int, default=None, help="image width, px (principal point guess)")
    c.add_argument("--height", type=int, default=None, help="image height, px (principal point guess)")
    c.add_argument("--fix", default="", metavar="P1,P2",
                   help="parameters held at their initial value, e.g. height_m,xi")
    c.set_defaults(func=cmd_calibrate)

    r = sub.add_parser(
        "run",
        help="run the static vision agent process (bus)",
        description="Static vision agent: source -> background -> blobs -> one Measurement per frame "
        "with detections on dps/<site>/meas/<agent>, and a low-rate JPEG monitor feed (frame | "
        "foreground | historical background) on dps/<site>/image/<agent>.",
    )
    r.add_argument("--config", required=True, metavar="VISION.yaml", help="agent config (VisionAgentConfig)")
    r.set_defaults(func=cmd_run)


def cmd_detect(args: argparse.Namespace) -> int:
    import cv2

    from agents.vision.calibration import CalibrationError, load_camera
    from agents.vision.detect import DetectConfig, VisionDetector
    from agents.vision.sources import SourceError, VideoFileSource, VideoSourceConfig
    from common.codec import to_json_line
    from common.config import ConfigError, load_config

    try:
        cam = load_camera(args.calib)
        cfg = load_config(args.config, DetectConfig) if args.config else DetectConfig()
        src = VideoFileSource(VideoSourceConfig(path=args.video, fps=args.fps, t0_unix=args.t0))
    except (CalibrationError, ConfigError, SourceError) as exc:
        print(f"dps vision detect: {exc}", file=sys.stderr)
        return 2
    masks = Path(args.masks) if args.masks else None
    if masks is not None:
        masks.mkdir(parents=True, exist_ok=True)
    det = VisionDetector(cam, cfg)
    out = open(args.out, "w", encoding="utf-8") if args.out else sys.stdout
    n_frames = n_meas = n_det = n_bad = 0
    seq = 0
    try:
        while True:
            item = src.read()
            if item is None:
                break
            frame, t = item
            idx = n_frames
            n_frames += 1
            try:
                res = det.process(frame)
            except (ValueError, cv2.error) as exc:
                n_bad += 1
                print(f"dps vision detect: frame {idx}: {exc}", file=sys.stderr)
                continue
            if masks is not None:
                cv2.imwrite(str(masks / f"{idx:06d}.png"), res.foreground)
            if res.detections:
                out.write(to_json_line(det.measurement(args.agent, seq, t, res)) + "\n")
                seq += 1
                n_meas += 1
                n_det += len(res.detections)
    finally:
        src.close()
        if out is not sys.stdout:
            out.close()
    print(f"dps vision detect: {n_frames} frames, {n_meas} measurements, {n_det} detections, "
          f"{n_bad} bad frames", file=sys.stderr)
    return 0 if n_frames else 1


def cmd_calibrate(args: argparse.Namespace) -> int:
    from agents.vision.calibration import CalibrationError, calibrate, load_camera, load_points, save_calibration
    from agents.vision.omnicam import OmniCameraModel

    try:
        pixels, site, extra = load_points(args.points)
        init = load_camera(args.init) if args.init else OmniCameraModel()
        w = args.width or extra.get("width_px")
        h = args.height or extra.get("height_px")
        upd = {}
        if w:
            upd.update(width_px=int(w), cx=(int(w) - 1) / 2.0)
        if h:
            upd.update(height_px=int(h), cy=(int(h) - 1) / 2.0)
        if upd and not args.init:
            init = OmniCameraModel.model_validate({**init.model_dump(), **upd})
        fixed = tuple(s.strip() for s in args.fix.split(",") if s.strip())
        res = calibrate(pixels, site, init, fixed=fixed)
    except (CalibrationError, ValueError) as exc:
        print(f"dps vision calibrate: {exc}", file=sys.stderr)
        return 2
    save_calibration(args.out, res)
    cam = res.camera
    print(f"points: {res.n_points}  RMS reprojection: {res.rms_px:.3f} px  RMS floor: {res.rms_m:.4f} m  "
          f"max: {res.summary()['max_px']:.3f} px  ({'converged' if res.success else 'NOT converged'})")
    for p in res.fitted:
        print(f"  {p:9s} = {getattr(cam, p):12.5f}  +- {res.std.get(p, float('nan')):.5f}")
    print(f"wrote {args.out}")
    return 0 if res.success else 1


def cmd_run(args: argparse.Namespace) -> int:
    from agents.vision.main import main

    return main(["--config", args.config])
