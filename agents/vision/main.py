"""The static vision agent process (002 section 3): ``dps vision run --config VISION.yaml``.

source -> historical background -> blobs -> floor detections -> one ``Measurement`` per frame with
detections on ``dps/<site>/meas/<agent>`` (capture time NTP-corrected, sensor pose from the
calibration), plus a low-rate JPEG monitor feed - frame | foreground | historical background side by
side, the paper's SVA window (002 Fig. 5) - as an ``Image`` (kind "thumbnail") on
``dps/<site>/image/<agent>``.

Config (YAML)::

    agent_id: vision1
    site: lab
    bus: {mode: peer, connect: [tcp/127.0.0.1:7447]}
    calibration: calib.yaml          # or omit with a plugin source: its camera is used (sim: the scenario's)
    source: {type: sim, scenario: one_intruder, sensor: cam1, seed: 0}   # a plugin (agents/plugins.py)
    # source: {type: video, path: run.avi, fps: 15}
    # source: {type: live, device: 0}     or  {type: live, device: rtsp://cam/stream}
    detect: {background: {alpha: 0.005, c: 3.0}}
    budget: {min_fps_fraction: 0.34, max_latency_s: 1.0}   # when to report "degraded" (budget.py)
    monitor_period_s: 1.0

Real time: the source delivers the newest frame and counts the skipped ones (``sources.py``), so an agent
slower than its camera processes fewer frames instead of queueing them; ``dropped_frames`` in the status
counters, processed / source frame rates in ``extra["fps"]``, capture -> publication latency of each
measurement in ``extra["capture_latency_ms"]``, coverage (``coverage.py``) in each measurement's
``attrs["coverage"]`` and in ``extra["coverage"]``. States: see :func:`run`.

Sources: the agent's own ``video`` and ``live`` types (``sources.py``); any other ``type`` is a plugin
(``agents/plugins.py``, protocol in ``interface.py``) resolved once at start - ``type: sim`` is the simulator's
rendered camera, which also gates the start (warm-up on the scenario's first frames, then ``ready`` while waiting
for the simulator's ScenarioStart).
"""
from __future__ import annotations

import argparse
import logging
import math
import time
from typing import Annotated, Any, Union

import cv2
import numpy as np
from pydantic import Discriminator, Field, Tag

from agents.plugins import PluginError, PluginSourceConfig, resolve
from agents.vision.budget import BudgetConfig, RealTimeBudget
from agents.vision.calibration import CalibrationError, load_camera
from agents.vision.coverage import floor_range_m, sector_coverage
from agents.vision.detect import DetectConfig, FrameResult, VisionDetector, label_known_entities
from agents.vision.interface import FrameSource, PreStartFrameSource, SourceError, VisionSourcePlugin
from agents.vision.omnicam import OmniCameraModel
from agents.vision.sources import LiveSourceConfig, VideoSourceConfig, open_source
from common.config import ConfigError, load_config
from common.messages import Image, Track
from common.node import Node, NodeConfig

log = logging.getLogger("dps.vision")

_OWN_TYPES = ("video", "live")


def _source_tag(v: Any) -> str | None:
    """Discriminator of the ``source:`` section: the agent's own ``type`` (video, live), else "plugin" (validated
    by its plugin at start); None (no string ``type``) is the "unable to extract tag" error."""
    t = v.get("type") if isinstance(v, dict) else getattr(v, "type", None)
    if not isinstance(t, str):
        return None
    return t if t in _OWN_TYPES else "plugin"


SourceConfig = Annotated[
    Union[Annotated[VideoSourceConfig, Tag("video")], Annotated[LiveSourceConfig, Tag("live")],
          Annotated[PluginSourceConfig, Tag("plugin")]],
    Discriminator(_source_tag, custom_error_type="source_type",
                  custom_error_message="Unable to extract tag using discriminator 'type'"),
]


class VisionAgentConfig(NodeConfig):
    """Static vision agent: source, calibration, detector and monitor-feed settings."""

    source: SourceConfig = Field(description="video | live | the type of a plugin (sim), validated by it at start")
    calibration: str | None = Field(
        None, description="calibration YAML (dps vision calibrate); None = the plugin source's camera (sim: the "
                          "scenario's)"
    )
    detect: DetectConfig = Field(default_factory=DetectConfig)
    monitor_period_s: float = Field(1.0, ge=0, description="period of the JPEG monitor feed, s (0 = off)")
    monitor_width_px: int = Field(960, ge=64, le=4096, description="width of the monitor image, px")
    monitor_jpeg_quality: int = Field(70, ge=10, le=100, description="JPEG quality of the monitor feed")
    max_frame_errors: int = Field(50, ge=1, description="consecutive unreadable frames before giving up")
    entity_radius_m: float = Field(0.3, ge=0, description="body radius of known entities (robot), m")
    entity_gate: float = Field(9.21, gt=0, description="chi2(2) gate for labelling a known entity")
    entity_max_age_s: float = Field(2.0, gt=0, description="ignore known-entity tracks older than this, s")
    sim_robot_id: str = Field("robot", description="simulator only: id of the robot whose true pose the camera renders")
    budget: BudgetConfig = Field(default_factory=BudgetConfig)


def monitor_image(frame: np.ndarray, result: FrameResult, history_u8: np.ndarray, width_px: int) -> np.ndarray:
    """The SVA window (002 Fig. 5): frame with foot markers | foreground | historical background.

    frame (H, W, 3) BGR uint8; result.foreground (H, W) uint8; history_u8 (H, W) uint8.
    Returns (h, width_px, 3) BGR uint8.
    """
    vis = frame.copy()
    for b in result.blobs:
        u, v = (int(round(c)) for c in b.foot_px)
        cv2.circle(vis, (u, v), 5, (0, 255, 255), 2)
        x, y, w, h = b.bbox_px
        cv2.rectangle(vis, (x, y), (x + w, y + h), (0, 200, 0), 1)
    fg = cv2.cvtColor(result.foreground, cv2.COLOR_GRAY2BGR)
    hist = cv2.cvtColor(history_u8, cv2.COLOR_GRAY2BGR)
    row = np.hstack([vis, fg, hist])
    scale = width_px / row.shape[1]
    return cv2.resize(row, (width_px, max(1, int(round(row.shape[0] * scale)))), interpolation=cv2.INTER_AREA)


def resolve_camera(cfg: VisionAgentConfig, plugin: VisionSourcePlugin | None = None,
                   plugin_cfg: Any = None) -> OmniCameraModel:
    """The calibration file's camera, else the plugin source's (``plugin.camera_model``); CalibrationError for
    a video or live source without calibration, SourceError from the plugin."""
    if cfg.calibration:
        return load_camera(cfg.calibration)
    if plugin is not None:
        return plugin.camera_model(plugin_cfg)
    raise CalibrationError("calibration: required for video and live sources")


def camera_coverage(cam: OmniCameraModel, detect: DetectConfig) -> dict:
    """The agent's coverage (common/messages.py COVERAGE_KINDS): all bearings, out to the floor radius at which
    the camera model still resolves a standing person as a blob the detector keeps (agents/vision/coverage.py)."""
    rng = floor_range_m(cam, detect.blobs.min_area_px, detect.max_range_m, margin_px=detect.ring_margin_px)
    return sector_coverage(rng, 2.0 * math.pi)


def _fail(node: Node, reason: str, code: int) -> int:
    """Report state "failed" with the reason (others see why), print it, and return the exit code."""
    print(f"dps vision run: {reason}", flush=True)
    log.error("%s", reason)
    node.set_state("failed", reason)
    node.wait(0.2)  # let the status with the reason leave before the session closes
    return code


def _warm_up_before_start(src: PreStartFrameSource, det: VisionDetector, node: Node) -> None:
    """Learn the background from the stream's first frames (``src.warmup_frame``: the scenario's frames at
    scenario times k / fps before it starts), so the agent detects from the first frame of the run; progress in
    the state's reason. The learned state is cached across runs (``warmup_cache.py``) when the frames are
    deterministic (``src.warmup_id()`` not None: the robot at its scripted pose, no live pose)."""
    from agents.vision import warmup_cache

    n = det.background.config.warmup_frames
    key = None
    ident = src.warmup_id()
    if ident is not None:
        key = warmup_cache.warmup_key(*ident, det.cam.model_dump_json(), det.config.model_dump_json(), n)
        hit = warmup_cache.load(key)
        if hit is not None:
            try:
                det.background.load_state(*hit)
                det.n_frames = det.background.n_frames
                node.set_state("starting", f"background of the first {n} frames from the cache")
                log.info("background of the first %d frames from the cache (%s)", n, key)
                return
            except (ValueError, KeyError, AttributeError, TypeError) as exc:
                log.warning("cached background %s unusable (%s): learning it again", key, exc)
                det.background = type(det.background)(det.background.config)
    for k in range(n):
        if node.stop_event.is_set():
            return
        if k % 5 == 0:
            node.set_state("starting", f"learning the background, {k} of {n} frames")
        det.process(src.warmup_frame(k))
    if key is not None and det.background.warmed_up:
        warmup_cache.save(key, *det.background.state())


def run(cfg: VisionAgentConfig, node: Node) -> int:
    """The agent loop inside an open Node; returns the exit code (failures are reported as state "failed").

    States: ``starting`` (loading the camera and the source, learning the background: the reason counts the
    frames) -> ``ready`` (``waiting for the scenario to start`` while a plugin source awaits its start - the
    simulator's ScenarioStart) -> ``degraded`` when behind (``budget.py``) -> ``ready`` when it recovers.
    A plugin source (``interface.py``) is resolved first: a section its plugin refuses is state ``failed``.
    """
    node.set_state("starting", "loading the camera model")
    plugin: VisionSourcePlugin | None = None
    plugin_cfg = None
    if isinstance(cfg.source, PluginSourceConfig):
        try:
            plugin, plugin_cfg = resolve("vision", cfg.source)
        except PluginError as exc:
            return _fail(node, str(exc), 2)
    try:
        cam = resolve_camera(cfg, plugin, plugin_cfg)
    except (CalibrationError, SourceError) as exc:
        return _fail(node, str(exc), 2)
    node.set_state("starting", "opening the camera source")
    gate: PreStartFrameSource | None = None
    try:
        if plugin is not None:
            src = gate = plugin.open(plugin_cfg, node, robot_id=cfg.sim_robot_id)
        else:
            src = open_source(cfg.source, now=node.clock.now, stop_event=node.stop_event)
    except SourceError as exc:
        return _fail(node, str(exc), 2)
    try:
        return _loop(cfg, node, cam, src, gate)
    finally:
        src.close()


def _loop(cfg: VisionAgentConfig, node: Node, cam: OmniCameraModel, src: FrameSource,
          gate: PreStartFrameSource | None) -> int:
    """Detect on every frame ``src`` delivers until it ends or the node stops; ``gate``: the same source when it
    is a plugin's (warm-up before its start, then the wait for the start: ``interface.py``)."""
    det = VisionDetector(cam, cfg.detect)
    coverage = camera_coverage(cam, cfg.detect)
    budget = RealTimeBudget(cfg.budget)
    key_meas = node.keys.measurement(cfg.agent_id)
    key_img = node.keys.image(cfg.agent_id)
    known: dict[str, Track] = {}  # latest fused track of each known entity (the robot)
    intruders: dict[int, Track] = {}  # latest confirmed/coasting intruder tracks (a person beside the robot)

    def on_track(tr: Track) -> None:
        if tr.entity is not None:
            if tr.status == "deleted":
                known.pop(tr.entity, None)
            else:
                known[tr.entity] = tr
        elif tr.status in ("confirmed", "coasting"):
            intruders[tr.id] = tr
        else:
            intruders.pop(tr.id, None)

    node.subscribe(node.keys.tracks, on_track, Track)

    def extra() -> dict:
        proc_fps, src_fps = budget.rates(time.monotonic())
        return {"frames": det.n_frames, "camera": {"x_m": cam.x_m, "y_m": cam.y_m}, "coverage": coverage,
                "fps": {"processed": round(proc_fps, 2), "source": round(src_fps, 2),
                        "nominal": round(float(getattr(src, "rate_hz", 0.0)), 2)},
                "dropped_frames": int(src.dropped)}

    node.status_extra = extra
    if gate is not None and gate.warmup_due():
        _warm_up_before_start(gate, det, node)  # the stream has not begun: its first frames are known
    if gate is not None and gate.awaits_start:
        node.set_state("ready", gate.waiting_reason())
        if not gate.wait_start(node.stop_event):
            return 0
    warm = det.background.warmed_up
    node.set_state("ready" if warm else "starting",
                   "" if warm else f"learning the background, 0 of {det.background.config.warmup_frames} frames")
    seq = 0
    errors = 0
    dropped_seen = 0
    last_monitor = -1e18
    next_assess = 0.0
    while not node.stop_event.is_set():
        item = src.read()
        if item is None:
            if node.stop_event.is_set():
                break
            if isinstance(cfg.source, LiveSourceConfig):
                if getattr(src, "ended", False):
                    return _fail(node, f"camera {cfg.source.device!r} stopped delivering frames", 1)
                errors += 1
                node.count("frame_errors")
                if errors >= cfg.max_frame_errors:
                    return _fail(node, f"camera {cfg.source.device!r}: {errors} reads without a frame", 1)
                node.set_state("degraded", f"camera {cfg.source.device!r} delivers no frames")
                continue
            log.info("source ended after %d frames", det.n_frames)
            break
        errors = 0
        frame, t_capture = item
        n_drop = int(src.dropped) - dropped_seen
        dropped_seen += n_drop
        if n_drop:
            node.count("dropped_frames", n_drop)
        try:
            res = det.process(frame)
        except (ValueError, cv2.error) as exc:
            node.count("bad_frames")
            log.warning("frame rejected: %s", exc)
            continue
        node.count("frames")
        if res.detections and known:
            ent = {}
            for name, tr in list(known.items()):
                dt = float(t_capture) - tr.t
                if abs(dt) <= cfg.entity_max_age_s:
                    # constant-velocity prediction of the entity's track to the capture time
                    ent[name] = (tr.x[:2] + dt * tr.x[2:4], tr.P[:2, :2] + dt * dt * tr.P[2:4, 2:4])
            others = []
            for tid, tr in list(intruders.items()):
                dt = float(t_capture) - tr.t
                if abs(dt) <= cfg.entity_max_age_s:
                    others.append((tr.x[:2] + dt * tr.x[2:4], tr.P[:2, :2] + dt * dt * tr.P[2:4, 2:4]))
                elif dt > cfg.entity_max_age_s:
                    intruders.pop(tid, None)  # (bounded: tracks that stopped being published)
            node.count("entity_detections", label_known_entities(
                res.detections, ent, cfg.entity_radius_m, cfg.entity_gate, others))
        if res.detections:
            m = det.measurement(cfg.agent_id, seq, t_capture, res)
            m.attrs["coverage"] = coverage
            node.publish(key_meas, m)
            node.latency.observe(node.clock.now() - t_capture)
            seq += 1
            node.count("detections", len(res.detections))
        now = time.monotonic()
        budget.frame(now, n_drop, node.clock.now() - t_capture)
        if not det.background.warmed_up:
            k, n = det.background.n_frames, det.background.config.warmup_frames
            if k % 5 == 0:
                node.set_state("starting", f"learning the background, {k} of {n} frames")
        elif now >= next_assess:
            next_assess = now + 0.5
            degraded, why = budget.assess(now)
            node.set_state("degraded" if degraded else "ready", why)
        if (cfg.monitor_period_s > 0 and now - last_monitor >= cfg.monitor_period_s
                and det.background.history is not None):
            last_monitor = now
            img = monitor_image(frame, res, det.background.background_image(), cfg.monitor_width_px)
            ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, cfg.monitor_jpeg_quality])
            if ok:
                node.publish(key_img, Image(
                    agent=cfg.agent_id, t=float(t_capture), kind="thumbnail", jpeg=jpg.tobytes(),
                    width=int(img.shape[1]), height=int(img.shape[0]),
                    attrs={"view": "sva", "panels": ["frame", "foreground", "history"],
                           "n_blobs": len(res.blobs)},
                ))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="dps vision run", description=__doc__.split("\n")[0])
    ap.add_argument("--config", required=True, help="VisionAgentConfig YAML")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config, VisionAgentConfig)
    except ConfigError as exc:
        print(exc)
        return 2
    try:
        with Node(cfg, role="vision") as node:
            return run(cfg, node)
    except (CalibrationError, SourceError) as exc:
        print(f"dps vision run: {exc}")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
