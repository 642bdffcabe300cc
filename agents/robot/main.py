"""The mobile robot agent process (002 Sec. 6): drive, pose, behaviours, commands, recognition, voice.

::

    dps robot run --config robot.yaml

One owner thread (the control loop, ``control_rate_hz``) holds all robot state: it drains the inbox filled by the
bus callbacks (fused tracks, commands), corrects the pose with the robot's own fused track, steps the behaviour
and the drive, and publishes at ``publish_rate_hz``: the pose as a ``Measurement`` (one ``position`` detection,
``entity="robot"``, covariance growing with the distance since the last correction), and - simulator only - the
robot's TRUE pose as ``GroundTruth`` (``TruthObject`` kind ``robot``) so the simulated static cameras can draw
it. Replies to commands go to ``robot/<id>/reply`` and a ``robot_command`` event to ``events``.

The drive base, the senses (camera, site map, microphone) and the start come from the ``source:`` plugin
(``agents.plugins``; ``type: sim`` -> ``agents/sim/robot_io.py``) through ``agents/robot/interface.py`` only:
this module never imports the simulator.

A perception worker thread takes the robot camera's frames, learns the colour background of the site
(outside the image regions of the known people), recognises the followed track's person by colour (``Image``
kind ``closeup`` + ``recognition`` event) and runs voice verifications (``voice_verification`` event on the
track). Results come back through a queue.

States (``AgentStatus.state``): ``starting`` -> ``ready`` (with ``source.await_start``: "waiting for the scenario
to start" until the simulator's ScenarioStart) -> ``degraded`` while the control loop runs below half its rate,
or while the head skips more than a quarter of its hops (``HeadLoad``; the reason in words) -> ``ready``; ``failed`` with the reason when the source (the simulator's world) cannot be opened. The status lists
the tracks the robot knows (``extra["tracks"]``), the coverage of its pose measurement (its body) and of its camera
(``extra["camera"]``).
A camera job waiting longer than ``camera_period_s`` is dropped (``dropped_frames``), never rendered late.

The head (issue 23; optional ``head:`` section, ``agents/robot/head/pipeline.py``: without it nothing of this
paragraph exists): the source plugin's ``open_head`` gives the pan axis and the ears/camera
(``interface.HeadIO``). A head worker thread takes, every hop (``head.block_s``, 0.1 s), the ears and the head
camera's frames that came in since the last hop, runs ``HeadPipeline`` (its localizer's state runs on across hops)
and publishes the ``bearing`` detections at once as a ``Measurement`` whose sensor pose is the robot's pose + the
measured pan (as of the last control step); the control loop gets the result and steers the pan
(``head/attention.py``: ``look_at``, the speaker after a ``goto_track`` is done - with that face's close-up -, the
loudest new voice out of view) and reports ``extra["head"]`` in the status. A worker late by less than
``head.max_lag_s`` catches up in one longer hop; older audio is skipped and counted (``head_dropped_blocks``,
hops). The latency is given twice: ``latency_s`` (``latency_p95_s`` over the last 100 hops) from the hop's end
(its capture time) to the publication, and ``latency_after_sense_s`` from the moment the ears and frames were in
hand (``sense_s_per_block`` is the reading: about nothing for a device, the rendering for the simulator;
``proc_s_per_block`` the ``HeadPipeline``). ``sense_cpu_s_per_block``/``proc_cpu_s_per_block`` are the head
worker thread's CPU seconds of the same two and ``face_thread_cpu_s`` the face thread's so far: wall time well
above the CPU time is time spent waiting for a core (or the GIL), not work.

Nothing a message contains ends the robot (issue 20): commands are validated at the door
(``commands.CommandHandler``: types, finite numbers, points inside the site map + margin, bounded args; a refusal
names the field and is counted in ``extra["commands"]["refused"]``), every plan is bounded
(``planner.max_expansions`` / ``max_plan_s``: "no path within budget"), and a fused track is checked before the
robot uses it (``inputs``: id, position within ``track_margin_m`` of the site, speed, covariance, colours):
a bad one is counted as ``track_refused:<field>`` and dropped. The bus callbacks only enqueue into bounded
queues (``inputs.inbox_tracks`` / ``inbox_commands``; excess counted ``inbox_full:<kind>``), and the processing
of one message that raises anyway is counted as ``inbox_error:<Type>`` without stopping the control loop.

Simulator speed ``source.speed = k``: the drive advances ``k`` scenario seconds per wall second, like the
people (``RobotIO.time_scale``); speeds and limits are per scenario second, message times and timeouts stay on
the wall clock.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import queue
import sys
import threading
import time

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.plugins import PluginError, PluginSourceConfig, resolve
from agents.robot.behaviours import BehaviourConfig, Behaviours, TrackView, predict_track_xy
from agents.robot.commands import BehaviourExecutor, CommandConfig, CommandHandler, ReplyState, SiteBounds
from agents.robot.drive import DriveConfig
from agents.robot.head.pipeline import HeadConfig
from agents.robot.interface import RobotIO
from agents.robot.planner import PathPlanner, PlannerConfig
from agents.robot.pose import PoseConfig, PoseEstimator
from agents.robot.recognition import (ColourBackground, RecognitionConfig, closeup_jpeg, encode_jpeg,
                                      people_exclusion_mask, recognise, upright_crop)
from agents.robot.voice import VoiceConfig, VoiceVerifier
from common.config import load_config
from common.messages import (Detection, Event, GroundTruth, Image, Measurement, Pose2D, RobotCommand, RobotReply,
                             Track)
from common.node import Node, NodeConfig

log = logging.getLogger("dps.robot")


class RobotSourceConfig(PluginSourceConfig):
    """The ``source:`` section: ``type`` names the plugin serving the drive and senses (``agents/plugins.py``;
    default ``sim``, the simulator: ``scenario``, ``seed``, ``t0_unix``, ``speed``, ``sensor`` = robot camera id,
    ``await_start``); its other fields are validated by that plugin at start."""

    type: str = Field("sim", min_length=1, description="source plugin of the robot (agents/plugins.py)")


class InputConfig(BaseModel):
    """Bounds on what the robot accepts from the bus (fused tracks) and how much it queues."""

    model_config = ConfigDict(extra="forbid")
    track_margin_m: float = Field(5.0, ge=0, le=1000.0, description="a fused track farther than this outside the "
                                  "site map is refused (track_refused:x)")
    max_track_speed_mps: float = Field(20.0, gt=0, le=1000.0, description="a faster fused track is refused")
    max_track_sigma_m: float = Field(100.0, gt=0, le=1e6, description="a track with a position std beyond this "
                                     "is refused (track_refused:P)")
    max_colours: int = Field(8, ge=1, le=64, description="colours of a track kept at most (more: ignored)")
    inbox_tracks: int = Field(2000, ge=10, le=1_000_000, description="fused tracks queued for the control loop at most")
    inbox_commands: int = Field(200, ge=10, le=100_000, description="commands queued for the control loop at most")


def track_problem(tr: Track, bounds: SiteBounds, cfg: InputConfig) -> str | None:
    """``"<field>: reason"`` when a fused track is unusable (None when it is fine): comparisons before arithmetic,
    so a position at 1e308 or a covariance of 1e300 never reaches the planner or the pose filter."""
    if isinstance(tr.id, bool) or not isinstance(tr.id, int) or not 0 <= tr.id < 2 ** 53:
        return f"id: {str(tr.id)[:30]} is not a track id"
    if not (isinstance(tr.t, (int, float)) and math.isfinite(tr.t)):
        return "t: not finite"
    x, P = np.asarray(tr.x), np.asarray(tr.P)
    if x.shape != (4,) or P.shape != (4, 4) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
        return "x: not a finite (4,) state with a (4, 4) covariance"
    m = cfg.track_margin_m
    if not (bounds.x_min_m - m <= x[0] <= bounds.x_max_m + m and bounds.y_min_m - m <= x[1] <= bounds.y_max_m + m):
        return f"x: position ({x[0]:.6g}, {x[1]:.6g}) is more than {m:g} m outside the site map"
    vmax = cfg.max_track_speed_mps
    if not (abs(x[2]) <= vmax and abs(x[3]) <= vmax and math.hypot(x[2], x[3]) <= vmax):
        return f"x: speed beyond {vmax:g} m/s"
    smax2 = cfg.max_track_sigma_m ** 2
    if not (0.0 < P[0, 0] <= smax2 and 0.0 < P[1, 1] <= smax2 and abs(P[0, 1]) <= smax2 and abs(P[1, 0]) <= smax2):
        return f"P: position variance outside (0, {smax2:g}] m^2"
    if tr.entity is not None and not isinstance(tr.entity, str):
        return "entity: not a string"
    return None


def track_colours(attrs: dict, max_colours: int) -> list | None:
    """The track's ``colours`` attribute when it is a list of RGB triples in [0, 255] (else None)."""
    c = attrs.get("colours") if isinstance(attrs, dict) else None
    if not isinstance(c, list) or not 1 <= len(c) <= max_colours:
        return None
    for rgb in c:
        if not (isinstance(rgb, list) and len(rgb) == 3 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 255 for v in rgb)):
            return None
    return c


class RobotConfig(NodeConfig):
    """Configuration of one robot agent (``agent_id`` is also the robot id of the command keys)."""

    source: RobotSourceConfig = Field(description="where the drive and senses come from (sim: the simulated world "
                                      "the robot lives in, sensor = robot camera id)")
    drive: DriveConfig = Field(default_factory=DriveConfig)
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    behaviour: BehaviourConfig = Field(default_factory=BehaviourConfig)
    pose: PoseConfig = Field(default_factory=PoseConfig)
    commands: CommandConfig = Field(default_factory=CommandConfig)
    recognition: RecognitionConfig = Field(default_factory=RecognitionConfig)
    voice: VoiceConfig = Field(default_factory=VoiceConfig)
    inputs: InputConfig = Field(default_factory=InputConfig)
    control_rate_hz: float = Field(20.0, ge=2, le=200, description="control loop rate")
    publish_rate_hz: float = Field(10.0, gt=0, le=100, description="pose measurement and truth rate")
    robot_entity: str = Field("robot", min_length=1, description="entity of this robot's own fused track")
    camera_period_s: float = Field(1.0, gt=0, description="robot camera frame period for recognition")
    recognition_range_m: float = Field(3.5, gt=0, description="recognise only when the target is this close")
    background_frames: int = Field(3, ge=1, le=50, description="frames of the site for the colour model")
    learn_delay_s: float = Field(2.0, ge=0, description="learn the colours only after fused data has arrived for "
                                 "this long (so the people on site have tracks to exclude)")
    map_check_period_s: float = Field(1.0, gt=0, description="how often the site map is checked for moved boxes")
    closeup_period_s: float = Field(3.0, gt=0, description="at most one close-up per track per this period")
    head: HeadConfig | None = Field(None, description="the robot's pan head with two ears and a forward camera "
                                    "(issue 23); None: no head")



def pose_coverage(radius_m: float) -> dict:
    """Coverage of the robot's pose Measurement: it detects only the robot itself (one ``position`` detection,
    entity robot), so it covers the robot's body - a disc of the body radius around its pose - and no intruder
    track nearby ever counts a miss from it (common/messages.py COVERAGE_KINDS)."""
    return {"kind": "sector", "range_m": round(float(radius_m), 2), "fov_rad": 2.0 * math.pi}


def robot_camera_coverage(cam, recognition: RecognitionConfig) -> dict:
    """Coverage of the robot's omnidirectional camera at its pose (heading = robot heading): all bearings, out
    to the floor radius at which its camera model still resolves a standing person as a blob of the
    recognition's smallest area (agents/vision/coverage.py)."""
    from agents.vision.coverage import floor_range_m, sector_coverage

    return sector_coverage(floor_range_m(cam, recognition.blobs.min_area_px), 2.0 * math.pi)


class ControlRate:
    """Achieved control-loop rate over the last ``window_s`` and the ready/degraded verdict with hysteresis:
    degraded below ``min_fraction`` of the configured rate for ``enter_s``, ready again above
    ``min_fraction / 0.8`` of it for ``exit_s``."""

    def __init__(self, rate_hz: float, min_fraction: float = 0.5, window_s: float = 3.0,
                 enter_s: float = 2.0, exit_s: float = 3.0):
        self.target_hz, self.min_fraction, self.window_s = rate_hz, min_fraction, window_s
        self.enter_s, self.exit_s = enter_s, exit_s
        self._steps: list[float] = []
        self._lock = threading.Lock()
        self.degraded = False
        self._since: float | None = None

    def step(self, t_mono: float) -> None:
        with self._lock:
            self._steps.append(t_mono)
            while self._steps and self._steps[0] < t_mono - self.window_s:
                self._steps.pop(0)

    def rate_hz(self, t_mono: float) -> float:
        with self._lock:
            steps = [t for t in self._steps if t >= t_mono - self.window_s]
        return (len(steps) - 1) / max(t_mono - steps[0], 1e-3) if len(steps) >= 2 else 0.0

    def assess(self, t_mono: float) -> tuple[bool, str]:
        hz = self.rate_hz(t_mono)
        bad = hz < self.min_fraction * self.target_hz
        good = hz > min(1.0, self.min_fraction / 0.8) * self.target_hz
        flip = bad if not self.degraded else good
        if flip:
            self._since = t_mono if self._since is None else self._since
            if t_mono - self._since >= (self.enter_s if not self.degraded else self.exit_s):
                self.degraded, self._since = not self.degraded, None
        else:
            self._since = None
        why = (f"control loop at {hz:.0f} of {self.target_hz:.0f} steps/s: the robot reacts late"
               if self.degraded else "")
        return self.degraded, why


class HeadLoad:
    """The head's verdict, told to the guard in words like the control loop's: degraded while more than
    ``enter_share`` of the hops of the last ``window_s`` were skipped (their audio never localized: the worker fell
    more than ``max_lag_s`` behind), ready again once the share is below ``exit_share``. ``hop`` is called by the
    head worker, ``assess`` by the control loop."""

    def __init__(self, window_s: float = 5.0, enter_share: float = 0.25, exit_share: float = 0.1):
        self.window_s, self.enter_share, self.exit_share = window_s, enter_share, exit_share
        self._hops: collections.deque = collections.deque()  # (monotonic s, hops skipped before this one)
        self._lock = threading.Lock()
        self.degraded = False

    def hop(self, t_mono: float, skipped: int = 0) -> None:
        with self._lock:
            self._hops.append((t_mono, int(skipped)))
            while self._hops and self._hops[0][0] < t_mono - self.window_s:
                self._hops.popleft()

    def skipped_share(self, t_mono: float) -> float:
        """Skipped / (skipped + taken) hops of the last ``window_s`` (0 without hops)."""
        with self._lock:
            recent = [n for t, n in self._hops if t >= t_mono - self.window_s]
        skipped = sum(recent)
        return skipped / (skipped + len(recent)) if recent else 0.0

    def assess(self, t_mono: float) -> tuple[bool, str]:
        share = self.skipped_share(t_mono)
        if not self.degraded and share > self.enter_share:
            self.degraded = True
        elif self.degraded and share < self.exit_share:
            self.degraded = False
        why = (f"the head cannot keep up with real time: {100 * share:.0f} % of its audio skipped in the last "
               f"{self.window_s:.0f} s (who speaks is reported late or not at all)" if self.degraded else "")
        return self.degraded, why


def track_view(tr: Track, received_s: float) -> TrackView:
    """The behaviour's view of a fused track; its data time is the last measurement update when given."""
    t_upd = tr.attrs.get("t_last_update") if isinstance(tr.attrs, dict) else None
    data_s = float(t_upd) if isinstance(t_upd, (int, float)) and math.isfinite(t_upd) else float(tr.t)
    return TrackView(id=int(tr.id), t_s=float(tr.t), x=np.asarray(tr.x, dtype=float), status=tr.status,
                     received_s=received_s, entity=tr.entity, attrs=dict(tr.attrs), data_s=data_s)


def _ema(old: float, new: float, first: bool, keep: float = 0.8) -> float:
    """Exponential mean of the recent hops: ``keep`` of the old, the new value alone at the first."""
    return new if first else keep * old + (1.0 - keep) * new


def _frame_times(t0_s: float, t1_s: float, fps: float) -> np.ndarray:
    """The head camera's frame times in ``(t0_s, t1_s]`` at ``fps`` (on its grid ``k / fps``), at least the newest
    (``t1_s`` itself when no grid time falls in a short hop)."""
    k0, k1 = math.floor(t0_s * fps) + 1, math.floor(t1_s * fps + 1e-9)
    ft = np.arange(k0, k1 + 1) / fps
    return ft if len(ft) else np.array([t1_s])


class RobotAgent:
    """All robot state, owned by the control loop thread (see the module docstring)."""

    def __init__(self, cfg: RobotConfig, node: Node, io: RobotIO):
        self.cfg, self.node, self.io = cfg, node, io
        self.clock, self.senses, self.drive = io.clock, io.senses, io.drive
        start = np.array(io.home_pose, dtype=float)
        now = node.clock.now()
        t_s = self.clock.time_s(now) if self.clock.started else 0.0  # before the start: the site at t = 0
        self._site_version = self.senses.site_version(t_s)
        self.pose = PoseEstimator(start, now, cfg.pose)
        self.beh = Behaviours(PathPlanner(self.senses.site_map(t_s), cfg.planner), cfg.behaviour,
                              home_xy=(float(start[0]), float(start[1])))
        self.voice = VoiceVerifier(cfg.voice)
        self.head = io.head if cfg.head is not None else None
        self.head_load = HeadLoad() if self.head is not None else None
        self.executor = BehaviourExecutor(self.beh, lambda: tuple(self.pose.pose()[:2]), self._start_voice,
                                          self._start_look if self.head is not None else None)
        self.handler = CommandHandler(self.executor, cfg.commands)
        self.inbox: queue.Queue = queue.Queue(maxsize=cfg.inputs.inbox_tracks)  # fused tracks
        self.cmd_inbox: queue.Queue = queue.Queue(maxsize=cfg.inputs.inbox_commands)  # commands (own queue: a
        # flood of tracks never delays or drops an operator's command)
        self.jobs: queue.Queue = queue.Queue()
        self.results: queue.Queue = queue.Queue()
        self.background = ColourBackground(cfg.recognition)
        self.seq = 0
        self._seq_lock = threading.Lock()  # the pose and the head's measurements share the sequence
        # a simulator running at speed k: the robot's physics advance k scenario seconds per wall second, like
        # the people; speeds and limits are per scenario second, message times and timeouts wall-clock
        self.time_scale = float(io.time_scale)
        self._camera_busy = False
        self._last_camera_s = -math.inf
        self._last_map_s = now
        self._target_colours: dict[int, list] = {}
        self._last_recognition: dict[int, tuple[float, bool | None]] = {}
        self._first_fused_s: float | None = None
        self.coverage = pose_coverage(io.radius_m)
        self.camera_coverage = robot_camera_coverage(self.senses.cam, cfg.recognition)
        self.control = ControlRate(cfg.control_rate_hz)
        if self.head is not None:
            self._init_head(now)

    # ------------------------------------------------------------------ bus callbacks (other threads)
    def on_track(self, tr: Track) -> None:
        self._enqueue(self.inbox, ("track", tr, self.node.clock.now()))

    def on_command(self, cmd: RobotCommand) -> None:
        self._enqueue(self.cmd_inbox, ("cmd", cmd, self.node.clock.now()))

    def _enqueue(self, q: queue.Queue, item: tuple) -> None:
        try:
            q.put_nowait(item)
        except queue.Full:  # the control loop is behind (or flooded): drop and count, never block the bus
            self.node.count(f"inbox_full:{item[0]}")

    # ------------------------------------------------------------------ control loop
    def _is_self(self, tr: Track) -> bool:
        return tr.entity in (self.cfg.robot_entity, self.cfg.agent_id)

    def _drain_inbox(self, now: float) -> None:
        # commands first (an operator's stop is not queued behind a flood of tracks), then the tracks queued now
        for q in (self.cmd_inbox, self.inbox):
            for _ in range(q.qsize()):
                try:
                    kind, msg, rx = q.get_nowait()
                except queue.Empty:
                    break
                try:
                    if kind == "track":
                        self._on_track(msg, rx)
                    else:
                        self._command(msg, now)
                except Exception as e:  # a bug some message reaches: count it, keep the robot running
                    self.node.count(f"inbox_error:{type(e).__name__}")
                    log.exception("processing a %s failed (counted as inbox_error:%s)", kind, type(e).__name__)

    def _on_track(self, msg: Track, rx: float) -> None:
        why = track_problem(msg, self.executor.site_bounds(), self.cfg.inputs)
        if why is not None:
            self.node.count(f"track_refused:{why.split(':', 1)[0]}")
            return
        if self._is_self(msg):
            if msg.status != "deleted" and not self.pose.on_fused_position(msg.t, msg.x[:2], msg.P[:2, :2]):
                self.node.count("pose_correction_rejected")
            self.beh.on_track(track_view(msg, rx))  # refreshes the fused-data clock; never a target
        else:
            self.beh.on_track(track_view(msg, rx))
            if "colours" in msg.attrs:
                colours = track_colours(msg.attrs, self.cfg.inputs.max_colours)
                if colours is None:
                    self.node.count("track_refused:colours")
                else:
                    self._target_colours[int(msg.id)] = colours
            if len(self._target_colours) > 2 * self.cfg.behaviour.max_tracks:  # forget the forgotten tracks'
                self._target_colours = {k: v for k, v in self._target_colours.items() if k in self.beh.tracks}
                self._last_recognition = {k: v for k, v in self._last_recognition.items() if k in self.beh.tracks}

    def _command(self, cmd: RobotCommand, now: float) -> None:
        dups = self.handler.duplicates
        replies = self.handler.handle(cmd.request_id, cmd.sender, cmd.action, cmd.args)
        for r in replies:
            self._send(r, now)
        first = replies[0]
        if self.handler.duplicates == dups:  # a repeated request id is answered, not announced again
            tid = cmd.args.get("track_id") if isinstance(cmd.args, dict) else None
            action, sender = str(cmd.action)[:40], str(cmd.sender)[:64]  # a sender's text, bounded
            self.node.publish(self.node.keys.events, Event(
                t=now, kind="robot_command",
                track_id=tid if isinstance(tid, int) and not isinstance(tid, bool) and 0 <= tid < 2 ** 53 else None,
                text=f"{action} from {sender}: {first.state} ({first.detail})",
                attrs={"request_id": str(cmd.request_id)[:200], "action": action, "state": first.state},
                source=self.cfg.agent_id))

    def _send(self, r: ReplyState, now: float) -> None:
        self.node.publish(self.node.keys.robot_reply(self.cfg.agent_id), RobotReply(
            request_id=r.request_id, t=now, state=r.state, detail=r.detail, progress=r.progress,
            robot=self.cfg.agent_id))
        self.node.count(f"reply_{r.state}")

    def _check_map(self, now: float, t_s: float) -> None:
        if now - self._last_map_s < self.cfg.map_check_period_s:
            return
        self._last_map_s = now
        key = self.senses.site_version(t_s)
        if key != self._site_version:
            self._site_version = key
            self.beh.planner.set_site(self.senses.site_map(t_s))
            self.node.count("map_updates")

    def step(self, now: float, dt_s: float) -> None:
        """One control step at local NTP time ``now``."""
        t_s = self.clock.time_s(now)
        self._drain_inbox(now)
        self._drain_results(now)
        self._check_map(now, t_s)
        self.pose.on_odometry(now, self.drive.odometry())
        speed = float(np.hypot(*self.drive.velocity()[:2]))
        cmd, estop = self.beh.step(now, self.pose.pose(), speed)
        if estop:
            self.drive.emergency_stop()
        elif self.drive.estopped:
            self.drive.release()
        self.drive.command_velocity(*cmd)
        self.drive.step(dt_s * self.time_scale)
        st = self.beh.status
        r = self.handler.poll_mission(st.mission, st.state, st.progress, st.detail, now)
        if r is not None:
            self._send(r, now)
        if self.head is not None:
            self._step_head(now, dt_s)
        self._maybe_camera(now, t_s)

    def publish_pose(self, now: float) -> None:
        """Pose measurement (entity robot) and, in the simulator (``RobotIO.truth``), the true pose as ground truth."""
        x = self.pose.pose()
        with self._seq_lock:
            self.seq += 1
        det = Detection("position", x[:2].copy(), self.pose.position_cov(),
                        {"distance_since_fix_m": round(self.pose.distance_since_fix_m, 3),
                         "heading_rad": float(x[2])}, entity=self.cfg.robot_entity)
        self.node.publish(self.node.keys.measurement(self.cfg.agent_id), Measurement(
            agent=self.cfg.agent_id, seq=self.seq, t=now, sensor=Pose2D(float(x[0]), float(x[1]), float(x[2])),
            detections=[det], attrs={"role": "robot", "mode": self.beh.status.mode, "coverage": self.coverage},
            sensor_cov=self.pose.pose_cov()))
        self.node.latency.observe(self.node.clock.now() - now)
        if self.io.truth is not None:
            self.node.publish(self.node.keys.truth, GroundTruth(t=now, objects=[self.io.truth()],
                                                                source=self.cfg.agent_id))

    # ------------------------------------------------------------------ perception (worker thread)
    def _maybe_camera(self, now: float, t_s: float) -> None:
        if self._camera_busy or now - self._last_camera_s < self.cfg.camera_period_s:
            return
        intruders = [tv for tv in self.beh.tracks.values() if tv.entity is None]
        target = None
        if self.beh.status.mode == "goto_track" and self.beh.target_track_id in self.beh.tracks:
            tv = self.beh.tracks[self.beh.target_track_id]
            d = float(np.hypot(*(tv.x[:2] - self.pose.pose()[:2])))
            colours = self._target_colours.get(tv.id)
            if d <= self.cfg.recognition_range_m and colours is not None:
                target = (tv.id, colours)
        if self._first_fused_s is None and self.beh.last_fused_s is not None:
            self._first_fused_s = now
        learn = (self.background.frames < self.cfg.background_frames and self._first_fused_s is not None
                 and now - self._first_fused_s >= self.cfg.learn_delay_s)
        if target is None and not learn:
            return
        self._last_camera_s = now
        self._camera_busy = True
        people = [tuple(predict_track_xy(tv, now, 1.0)) for tv in intruders]
        self.jobs.put(("camera", t_s, now, target, learn, people))

    def _start_voice(self, args, request_id: str) -> None:
        tv = self.beh.tracks[args.track_id]
        now = self.node.clock.now()
        recorder = self.senses.reply_recorder(tv.x[:2].copy(), self.clock.time_s(now))
        self.jobs.put(("voice", request_id, args.track_id, args.prompt, recorder))

    def worker(self) -> None:
        """Perception jobs: camera frames (learn / recognise) and voice verifications."""
        while not self.node.stop_event.is_set():
            try:
                job = self.jobs.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                if job[0] == "camera":
                    self._camera_job(*job[1:])
                else:
                    self._voice_job(*job[1:])
            except Exception as e:  # a perception failure must not stop the robot
                log.exception("perception job %s failed", job[0])
                self.results.put(("error", job, repr(e)))
            finally:
                if job[0] == "camera":
                    self._camera_busy = False

    def _camera_job(self, t_s, now, target, learn, people) -> None:
        from agents.vision.omnicam import valid_pixel_mask
        t_pick = self.node.clock.now()
        if t_pick - now > self.cfg.camera_period_s:
            # newest first: a frame requested more than a camera period ago (the worker was busy with a voice
            # job) is not rendered - its target and people are old too; the control loop asks again
            self.node.count("dropped_frames")
            return
        # the frame of the moment the worker takes the job (not of the request): the senses' time (and pose) now
        now, t_s = t_pick, self.clock.time_s(t_pick)
        frame = self.senses.frame(t_s)
        cam = self.senses.cam
        valid = valid_pixel_mask(cam)
        if learn:
            # learn the site's colours outside the regions where the known people may be (estimated pose)
            est = self.pose.pose()
            keep = valid & ~people_exclusion_mask(cam.with_pose(est[0], est[1], est[2]), people)
            if keep.mean() > 0.3:
                self.background.learn(frame, keep)
            if target is None:
                return
        if self.background.frames == 0:
            return
        tid, colours = target
        rec = recognise(frame, self.background, (cam.cx, cam.cy), np.asarray(colours), valid, self.cfg.recognition)
        self.results.put(("recognition", now, tid, rec, frame))

    def _voice_job(self, request_id, track_id, prompt, recorder) -> None:
        wav = self.voice.prompt(prompt)
        heard = recorder(self.voice)  # the senses' recording of the reply (RobotSenses.reply_recorder)
        res = self.voice.identify(heard.audio, self.voice.cfg.rate_hz)
        res.attrs.update(heard.attrs)
        res.attrs["prompt_wav"] = str(wav) if wav else ""
        self.results.put(("voice", request_id, track_id, res))

    def _drain_results(self, now: float) -> None:
        while True:
            try:
                item = self.results.get_nowait()
            except queue.Empty:
                return
            kind = item[0]
            if kind == "recognition":
                _, t_cap, tid, rec, frame = item
                self._publish_recognition(t_cap, tid, rec, frame)
            elif kind == "voice":
                _, rid, tid, res = item
                self.node.publish(self.node.keys.events, Event(
                    t=now, kind="voice_verification", track_id=tid, text=res.verdict,
                    attrs={"speaker": res.speaker, "best": res.best, "score": res.score,
                           "threshold": res.threshold, **res.attrs}, source=self.cfg.agent_id))
                r = self.handler.report(rid, "done", res.verdict, 1.0, now)
                if r is not None:
                    self._send(r, now)
            elif kind == "head":
                self._on_head_result(now, *item[1:])
            elif kind == "error":
                job = item[1]
                self.node.count(f"{job[0]}_errors")
                if job[0] == "voice":
                    r = self.handler.report(job[1], "failed", f"voice verification failed: {item[2]}", 0.0, now)
                    if r is not None:
                        self._send(r, now)

    def _publish_recognition(self, t_cap: float, tid: int, rec, frame) -> None:
        last_t, last_ok = self._last_recognition.get(tid, (-math.inf, None))
        ok = rec.best is not None
        if ok == last_ok and t_cap - last_t < self.cfg.closeup_period_s:
            return  # same outcome as a moment ago: do not flood the monitor
        self._last_recognition[tid] = (t_cap, ok)
        if not ok:
            self.node.publish(self.node.keys.events, Event(
                t=t_cap, kind="recognition", track_id=tid, text=f"track {tid} not recognised by the robot",
                attrs={"score": 0.0, "candidates": len(rec.candidates),
                       "distances_de": [round(d, 1) for d in rec.distances_de]}, source=self.cfg.agent_id))
            return
        blob = rec.candidates[rec.best]
        cam = self.senses.cam
        try:
            jpeg, w, h = encode_jpeg(upright_crop(frame, blob, (cam.cx, cam.cy),
                                                  self.cfg.recognition.closeup_margin_px), self.cfg.recognition)
        except ValueError:
            jpeg, w, h = closeup_jpeg(frame, blob.bbox_px, self.cfg.recognition)
        attrs = {"score": round(rec.score, 3), "track_id": tid, "delta_e": round(rec.distances_de[rec.best], 2),
                 "colours": blob.colours_rgb.tolist(), "candidates": len(rec.candidates)}
        self.node.publish(self.node.keys.image(self.cfg.agent_id), Image(
            agent=self.cfg.agent_id, t=t_cap, kind="closeup", jpeg=jpeg, width=w, height=h, attrs=attrs))
        self.node.publish(self.node.keys.events, Event(
            t=t_cap, kind="recognition", track_id=tid, text=f"track {tid} recognised (score {rec.score:.2f})",
            attrs=attrs, source=self.cfg.agent_id))

    # ------------------------------------------------------------------ head (issue 23; only with head:)
    def _init_head(self, now: float) -> None:
        from agents.robot.head.attention import Attention
        from agents.robot.head.pipeline import HeadPipeline

        hc = self.cfg.head
        self.head_pipe = HeadPipeline(hc)
        self.attention = Attention(hc.attention)
        self._head_snapshot = (np.array(self.io.home_pose, dtype=float), self.head.pan.pan_deg(),
                               self.pose.pose_cov())  # (pose, pan, pose covariance) for the head worker
        self._head_look: tuple[str, float] | None = None  # (request id of the running look_at, started)
        self._head_counts = {"blocks": 0, "dropped_blocks": 0, "measurements": 0, "errors": 0, "closeups": 0}
        self._head_proc_s = 0.0  # HeadPipeline per hop, s (wall; the data in hand -> its result)
        self._head_cpu = {"sense": 0.0, "proc": 0.0}  # the same two, CPU s of the head worker thread per hop (the
        # wall time over it is the waiting for a core or the GIL)
        self._head_lock = threading.Lock()  # _head_latencies: appended by the worker, read by the status
        self._head_drops: collections.deque = collections.deque(maxlen=1000)  # (monotonic s, blocks skipped)
        self._head_latency_s: float | None = None  # hop end (capture) -> published, s (mean of the recent)
        self._head_latencies: collections.deque = collections.deque(maxlen=100)  # the last hops' of it, s
        self._head_sense_s = 0.0  # reading the ears and frames of a block, s (a device: ~0; the simulator renders)
        self._head_after_sense_s: float | None = None  # data in hand -> published, s (what a real head would see)
        self._head_last: dict = {"speaking": [], "faces": 0, "level_db": None, "goal": None}
        self._head_closeup_t: dict[int, float] = {}
        self._goto_done_mission: int | None = None
        self.head_coverage = {"kind": "audible"}  # a silent person is never missed by ears; the camera's misses
        # are not claimed either (faces turn away, the head pans)

    def _start_look(self, args, request_id: str) -> None:
        """``look_at`` (a job): the attention's top goal; done when the pan has reached it (commands.py rules)."""
        now = self.node.clock.now()
        if self._head_look is not None:
            r = self.handler.report(self._head_look[0], "failed", f"preempted by {request_id}", 0.0, now)
            if r is not None:
                self._send(r, now)
        self.attention.look_at(now, request_id, args.bearing_deg, args.track_id)
        self._head_look = (request_id, now)

    def _goal_azimuth_deg(self, now: float) -> float | None:
        g = self.attention.goal
        if g is None:
            return None
        if g.track_id is not None:
            tv = self.beh.tracks.get(g.track_id)
            if tv is None:
                self.attention.forget_track(g.track_id)
                return None
            xy, p = predict_track_xy(tv, now, 1.0), self.pose.pose()
            return math.degrees(math.atan2(xy[1] - p[1], xy[0] - p[0]))
        return g.azimuth_deg

    def _step_head(self, now: float, dt_s: float) -> None:
        from agents.robot.head.streams import wrap_deg

        st = self.beh.status
        if st.mode == "goto_track" and st.state == "done" and self._goto_done_mission != st.mission:
            self._goto_done_mission = st.mission
            self.attention.goto_done(now)
        pan = self.head.pan
        if self.attention.goal is not None and now >= self.attention.goal.until_s:
            self.attention.goal = None
        az = self._goal_azimuth_deg(now)
        heading_deg = math.degrees(float(self.pose.pose()[2]))
        if az is not None:
            pan.command_pan(wrap_deg(az - heading_deg))
        pan.step(dt_s * self.time_scale)
        self._head_snapshot = (self.pose.pose().copy(), pan.pan_deg(), self.pose.pose_cov())
        if self._head_look is not None:
            rid, _ = self._head_look
            g = self.attention.goal
            if g is None or g.request_id != rid:
                r = self.handler.report(rid, "failed", "look_at ended before the head got there", 0.0, now)
                self._head_look = None
            elif not pan.moving and az is not None:
                want = wrap_deg(az - heading_deg)
                at_limit = abs(pan.cfg.clamp(want) - want) > 1e-6
                r = self.handler.report(rid, "done", f"pan {pan.pan_deg():.1f} deg" +
                                        (" (at the pan limit)" if at_limit else ""), 1.0, now)
                self._head_look = None
            else:
                r = self.handler.report(rid, "running", f"pan {pan.pan_deg():.1f} deg", 0.5, now)
            if r is not None:
                self._send(r, now)

    def head_worker(self) -> None:
        """The head's hops: every ``block_s`` the ears and frames that came in since the last hop ->
        ``HeadPipeline`` -> the measurement published from here (capture -> published does not wait for the
        control loop), the result to the control loop (attention, close-ups). A worker late by less than
        ``max_lag_s`` catches up in one longer hop; audio older than that is skipped (counted), the localizer
        starts afresh."""
        from agents.robot.head.pipeline import HeadPose

        hc = self.cfg.head
        senses = self.head.senses
        scale = max(self.time_scale, 1e-6)
        hop_wall_s = hc.block_s / scale
        t0 = time.monotonic()
        k_done = 0  # hops taken so far (their end: t0 + k_done hop_wall_s)
        t_prev_s: float | None = None  # scenario time the last hop's audio ended
        try:
            while not self.node.stop_event.is_set():
                wait = t0 + (k_done + 1) * hop_wall_s - time.monotonic()
                if wait > 0 and self.node.stop_event.wait(wait):
                    return
                k_newest = max(k_done + 1, int((time.monotonic() - t0) // hop_wall_s))
                now = self.node.clock.now()
                t_s = self.clock.time_s(now)
                span_s = hc.block_s if t_prev_s is None else t_s - t_prev_s
                if span_s > hc.max_lag_s * scale or span_s <= 0:  # too far behind (or a clock step): skip
                    skipped = max(0, k_newest - k_done - 1)
                    if skipped:
                        self._head_counts["dropped_blocks"] += skipped
                        self._head_drops.append((time.monotonic(), skipped))
                        self.node.count("head_dropped_blocks", skipped)
                    self.head_pipe.reset_audio()
                    span_s = hc.block_s
                    self.head_load.hop(time.monotonic(), skipped)
                else:
                    self.head_load.hop(time.monotonic())
                k_done = k_newest
                pose, pan_deg, pose_cov = self._head_snapshot
                try:
                    c0 = time.thread_time()
                    left, right = senses.ears(t_s, span_s)
                    ft = _frame_times(t_s - span_s, t_s, hc.camera.fps)
                    frames = [senses.frame(float(t)) for t in ft]
                    t_in_hand = self.node.clock.now()
                    tp, c1 = time.perf_counter(), time.thread_time()
                    t_prev_s = t_s
                    hp = HeadPose(float(pose[0]), float(pose[1]), float(pose[2]), float(pan_deg))
                    res = self.head_pipe.process(now, left, right, frames, now - (t_s - ft) / scale, hp)
                    first = not self._head_counts["blocks"]
                    self._head_sense_s = _ema(self._head_sense_s, t_in_hand - now, first)
                    self._head_proc_s = _ema(self._head_proc_s, time.perf_counter() - tp, first)
                    self._head_cpu["sense"] = _ema(self._head_cpu["sense"], c1 - c0, first)
                    self._head_cpu["proc"] = _ema(self._head_cpu["proc"], time.thread_time() - c1, first)
                    self._head_counts["blocks"] += 1
                    self._publish_head(res, hp, pose_cov, now, t_in_hand)
                    self.results.put(("head", res, hp, now))
                except Exception as e:  # a bad hop must not stop the head
                    self._head_counts["errors"] += 1
                    self.node.count(f"head_error:{type(e).__name__}")
                    log.exception("head block failed")
        finally:
            self.head_pipe.close()

    def _publish_head(self, res, hp, pose_cov, t_cap: float, t_in_hand: float) -> None:
        """(head worker) The hop's bearings as one Measurement, sensor pose = robot pose + pan; its latencies."""
        if not res.detections:
            return
        with self._seq_lock:
            self.seq += 1
            seq = self.seq
        self.node.publish(self.node.keys.measurement(self.cfg.agent_id), Measurement(
            agent=self.cfg.agent_id, seq=seq, t=t_cap,
            sensor=Pose2D(hp.x_m, hp.y_m, math.radians(hp.heading_deg)), detections=res.detections,
            attrs={"role": "robot_head", "pan_deg": round(hp.pan_deg, 2), "coverage": self.head_coverage,
                   "method": self.cfg.head.binaural.method},
            sensor_cov=pose_cov))
        self._head_counts["measurements"] += 1
        t_pub = self.node.clock.now()
        lat, la = t_pub - t_cap, t_pub - t_in_hand
        self.node.latency.observe(lat)
        with self._head_lock:
            self._head_latencies.append(lat)
        self._head_latency_s = lat if self._head_latency_s is None else 0.8 * self._head_latency_s + 0.2 * lat
        self._head_after_sense_s = la if self._head_after_sense_s is None else 0.8 * self._head_after_sense_s + 0.2 * la

    def _on_head_result(self, now: float, res, hp, t_cap: float) -> None:
        """(control loop) A hop's result, its measurement already published: steer the attention, send close-ups."""
        goal = self.attention.on_result(now, res)
        self._head_last = {"speaking": [round(a, 1) for _, a, _ in res.speaking_streams], "faces": len(res.faces),
                           "level_db": round(res.level_db, 1), "goal": None if goal is None else goal.why}
        if goal is not None and goal.why == "speaker" and res.frame is not None:
            self._head_closeup(res, goal, t_cap)

    def _head_closeup(self, res, goal, t_cap: float) -> None:
        """The close-up of the speaking face (the face of the goal's associated stream, if in view)."""
        vid = next((v for s, _, v in res.speaking_streams if s == goal.stream_id), None)
        face = next((f for f in res.faces if f.stream_id == vid), None) if vid is not None else None
        if face is None:
            return
        if self.head.pan.moving:
            return  # the frame's boxes lag a turning head
        from agents.robot.head.pipeline import face_closeup, skin_fraction
        from agents.robot.head.streams import wrap_deg
        crop = face_closeup(res.frame, face.box, self.cfg.head.attention.closeup_margin)
        if crop is None:
            return  # a held box moved to the frame's edge by the head's turn: part of the face is out of view
        last = self._head_closeup_t.get(face.stream_id, -math.inf)
        if t_cap - last < self.cfg.head.attention.closeup_period_s:
            return
        self._head_closeup_t[face.stream_id] = t_cap
        if skin_fraction(res.frame, face.box) < self.cfg.head.camera.min_skin_fraction:
            return  # a box held from an earlier frame while the head turns: not on the face any more
        jpeg, jw, jh = encode_jpeg(crop, self.cfg.recognition)
        target = self.beh.target_track_id if self.beh.status.mode == "goto_track" else None
        attrs = {"source": "head", "speaking": True, "stream": int(goal.stream_id), "visual_stream": int(vid),
                 "azimuth_site_deg": round(float(wrap_deg(face.azimuth_deg + res.head_site_deg)), 2),
                 "goal_azimuth_site_deg": round(float(goal.azimuth_deg), 2), "pan_deg": round(self.head.pan.pan_deg(), 2)}
        if target is not None:
            attrs["track_id"] = int(target)
        self.node.publish(self.node.keys.image(self.cfg.agent_id), Image(
            agent=self.cfg.agent_id, t=t_cap, kind="closeup", jpeg=jpeg, width=jw, height=jh, attrs=attrs))
        self._head_counts["closeups"] += 1

    def head_status(self) -> dict:
        """``extra["head"]``: what the monitor draws (direction, field of view, who speaks) and the head's health."""
        pan = self.head.pan
        hc = self.cfg.head
        heading = math.degrees(float(self.pose.pose()[2]))
        g = self.attention.goal
        with self._head_lock:
            lats = list(self._head_latencies)
        return {"pan_deg": round(pan.pan_deg(), 2), "target_deg": round(pan.target_deg(), 2),
                "heading_site_deg": round(heading + pan.pan_deg(), 2), "hfov_deg": hc.camera.hfov_deg,
                "range_deg": [pan.cfg.pan_min_deg, pan.cfg.pan_max_deg], "method": hc.binaural.method,
                "goal": None if g is None else {"why": g.why, "azimuth_deg": g.azimuth_deg, "track_id": g.track_id},
                "speaking_site_deg": self._head_last["speaking"], "faces": self._head_last["faces"],
                "level_db": self._head_last["level_db"], "block_s": hc.block_s,
                "proc_s_per_block": round(self._head_proc_s, 4),
                "dropped_last_10s": sum(n for t, n in list(self._head_drops) if t >= time.monotonic() - 10.0),
                "latency_s": None if self._head_latency_s is None else round(self._head_latency_s, 3),
                "latency_p95_s": None if not lats else round(float(np.percentile(lats, 95)), 3),
                "sense_s_per_block": round(self._head_sense_s, 4),
                "sense_cpu_s_per_block": round(self._head_cpu["sense"], 4),
                "proc_cpu_s_per_block": round(self._head_cpu["proc"], 4),
                "face_thread_cpu_s": None if self.head_pipe.background is None
                else round(self.head_pipe.background.cpu_s, 3),
                "latency_after_sense_s": None if self._head_after_sense_s is None else round(self._head_after_sense_s, 3),
                **self._head_counts}

    def status_extra(self) -> dict:
        st = self.beh.status
        x = self.pose.pose()
        return {"mode": st.mode, "state": st.state, "progress": round(st.progress, 3), "detail": st.detail,
                "pose": [round(float(v), 3) for v in x], "estop": self.beh.estopped,
                "pose_corrections": self.pose.corrections, "pose_rejected": self.pose.rejected,
                "background_frames": self.background.frames, "coverage": self.coverage,
                "camera": {"coverage": self.camera_coverage, "period_s": self.cfg.camera_period_s},
                "control_hz": round(self.control.rate_hz(time.monotonic()), 2),
                "tracks": sorted(int(k) for k, v in list(self.beh.tracks.items()) if v.entity is None),
                "commands": {"refused": dict(self.handler.refusals), "duplicates": self.handler.duplicates},
                "planner": {"last_expanded": self.beh.planner.last.expanded, "budget": self.cfg.planner.max_expansions,
                            "over_budget": self.beh.planner.over_budget},
                **({"head": self.head_status()} if self.head is not None else {})}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dps robot run", description="Run the mobile robot agent.")
    p.add_argument("--config", required=True, help="robot agent config (YAML/TOML, RobotConfig)")
    args = p.parse_args(argv)
    return run(load_config(args.config, RobotConfig))


def run(cfg: RobotConfig) -> int:
    """The agent process: states ``starting`` (opening the source - the simulator's world -, building the planner
    and the camera) -> ``ready`` (``waiting for the scenario to start`` with ``source.await_start``, until the
    simulator's ScenarioStart) -> ``degraded`` while the control loop runs below half its rate or the head skips
    more than a quarter of its hops -> ``ready``; ``failed`` with the reason when the source cannot be opened (exit 2)."""
    try:
        plugin, source_cfg = resolve("robot", cfg.source)
    except PluginError as e:
        print(f"error: {e}", file=sys.stderr)
        return _report_failed(cfg, str(e))
    with Node(cfg, role="robot") as node:
        node.set_state("starting", "loading the site map and the camera")
        try:
            io = plugin.open(source_cfg, node, cfg.drive)
            if cfg.head is not None:
                open_head = getattr(plugin, "open_head", None)
                if open_head is None:
                    raise ValueError(f"head: the source plugin {cfg.source.type!r} serves no head")
                io.head = open_head(cfg.head, io, node)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            node.set_state("failed", str(e))
            node.wait(0.2)  # let the status leave before the session closes
            return 2
        start = io.clock
        agent = RobotAgent(cfg, node, io)
        node.status_extra = agent.status_extra
        node.subscribe(node.keys.tracks, agent.on_track, Track)
        node.subscribe(node.keys.robot_cmd(cfg.agent_id), agent.on_command, RobotCommand)
        agent.senses.frame(0.0)  # open the camera now (the simulator builds its renderer), not at the first job
        if start.awaits_start:
            node.set_state("ready", start.waiting_reason())
            print("ready", flush=True)
            if not start.wait(node.stop_event):
                return 0
        node.set_state("ready")
        if not start.awaits_start:
            print("ready", flush=True)
        worker = threading.Thread(target=agent.worker, name="perception", daemon=True)
        worker.start()
        head_worker = None
        if agent.head is not None:
            head_worker = threading.Thread(target=agent.head_worker, name="head", daemon=True)
            head_worker.start()
        period = 1.0 / cfg.control_rate_hz
        pub_period = 1.0 / cfg.publish_rate_hz
        t_prev = time.monotonic()
        next_pub = t_prev
        next_assess = t_prev + 1.0
        while not node.stop_event.is_set():
            t_mono = time.monotonic()
            dt = min(max(t_mono - t_prev, 1e-3), 5 * period)
            t_prev = t_mono
            now = node.clock.now()
            agent.step(now, dt)
            agent.control.step(t_mono)
            if t_mono >= next_pub:
                agent.publish_pose(now)
                next_pub += pub_period
                if next_pub < t_mono:
                    next_pub = t_mono + pub_period
            if t_mono >= next_assess:
                next_assess = t_mono + 0.5
                degraded, why = agent.control.assess(t_mono)
                if agent.head_load is not None:
                    head_degraded, head_why = agent.head_load.assess(t_mono)
                    degraded, why = degraded or head_degraded, "; ".join(w for w in (why, head_why) if w)
                node.set_state("degraded" if degraded else "ready", why)
            node.wait(max(0.0, period - (time.monotonic() - t_mono)))
        worker.join(timeout=5)
        if head_worker is not None:
            head_worker.join(timeout=5)
    return 0


def _report_failed(cfg: RobotConfig, reason: str) -> int:
    """State "failed" with the reason on the bus (others see why the robot is missing); exit code 2."""
    try:
        with Node(cfg, role="robot") as node:
            node.set_state("failed", reason)
            node.wait(0.2)  # let the status leave before the session closes
    except Exception as e:  # the bus itself may be the problem: the terminal has the reason already
        log.warning("could not report the failure on the bus: %r", e)
    return 2


if __name__ == "__main__":
    sys.exit(main())
