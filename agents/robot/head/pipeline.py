"""The head's processing per hop (issue 23, items 5-7): ears -> localizer -> faces -> Algorithm I/II -> streams.

One :class:`HeadPipeline` per robot, fed by the robot agent's head worker every hop (``block_s``, default 0.1 s)
with the ear signals that arrived since the last hop and the head camera frames of it, together with where the
head was (``HeadPose``: the robot's estimated pose and the measured pan). The hop is short so that a measurement
goes out 0.1 s after its audio (001's 200 ms from capture to the published direction); what needs seed 000's
0.5 s segments looks back over the past hops instead (state carried across hops):

1. the binaural localizer (``binaural.method``: ``bob`` seed 000, ``sig`` seed 001; its filter state runs on
   across hops, :meth:`HeadPipeline.reset_audio` after a gap) turns the ears into azimuth curves (head frame,
   + left); Algorithm II's audio curve (``audio_curve``) is the localizer's window curve of the last
   ``binaural.integration_s`` (0.5 s: seed 000's segment; each frame compressed, ``frame_compress``) or the plain
   sum of the last ``window_s`` of frame curves; the ears quieter than ``min_level_db`` over the window have no
   sound;
2. the Haar face detector (``faces.py``) on every ``detect_every``-th frame, by default in a thread of its own
   (``detect_background``: its boxes serve the frames after it, the cascade is never on a hop's path), the mouths
   measured on every frame with the newest boxes; each face is a visual event (site position from its azimuth
   and distance) of the stream tracker, whose visual stream id is the face's identity across hops;
3. Algorithm I (``av.speaker_activity``, 000 Eq. 7) per face over the last ``history_s``, its segments ending at
   the newest audio frame: the audio extracted toward the face (000 Eq. 6, ``binaural_bob.extract_speaker``;
   with ``sig``: its curve at the face) against its mouth's dark-pixel fraction, with the faces' azimuths and the
   audio of the directions the ears hear (the history's audio-only peaks) for its unseen-source leakage test;
4. Algorithm II (``av.fuse``, 000 Eq. 8-10) of the window's audio curve with the faces in view: the speakers,
   at a face's azimuth when one is there, else at the audio peak (occluded, out of view);
5. each speaker is an auditory event (001 Sec. 3.3), in the SITE frame (robot heading + pan + azimuth), so a
   stream keeps its direction while the head turns; ``StreamTracker.records`` are the detections to publish.

The output (:class:`HeadResult`) holds the ``bearing`` detections (``z`` relative to the head's heading in the
site frame, i.e. the sensor pose robot pose + pan; variance tight for video, loose for audio; ``attrs``:
``speaking``, ``stream``, ``stream_kind``, ``kind`` audio | video | av, ``level`` the speaker's strength) and what
active perception needs (faces with their boxes, the speakers out of view).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.robot.head.av import ActivityConfig, FaceInView, audio_only, fuse, speaker_activity
from agents.robot.head.binaural import AZIMUTH_GRID_DEG, BinauralConfig
from agents.robot.head.camera import HeadCameraModel
from agents.robot.head.drive import PanConfig
from agents.robot.head.streams import AuditoryEvent, StreamConfig, StreamTracker, VisualEvent, wrap_deg
from common.messages import Detection

P_REF_PA = 20e-6
KIND_OF_STREAM = {"auditory": "audio", "visual": "video", "associated": "av"}


class HeadCameraConfig(BaseModel):
    """The head camera (``head.camera:``): pinhole size and horizontal field of view (issue: 43-60 deg)."""

    model_config = ConfigDict(extra="forbid")
    width_px: int = Field(640, ge=64, le=4096)
    height_px: int = Field(480, ge=48, le=4096)
    hfov_deg: float = Field(50.0, ge=43.0, le=60.0, description="horizontal field of view (deg)")
    fps: float = Field(10.0, ge=2.0, le=60.0, description="frames taken per second of audio")
    detect_every: int = Field(3, ge=1, le=100, description="run the face cascade on every n-th frame (the mouths "
                              "are measured in every frame; a face the cascade misses once is held)")
    detect_background: bool = Field(True, description="the cascade runs in a thread beside the hops (its boxes "
                                    "serve the frames that come after it); False: in the hop (deterministic, "
                                    "offline runs)")
    detect_scale: float = Field(0.7, ge=0.25, le=1.0, description="the cascade runs on the frame scaled by this "
                                "(0.7: half the time of full size; at 0.5 the simulator's drawn faces are missed)")
    min_skin_fraction: float = Field(0.3, ge=0.0, le=1.0, description="a face box whose centre has less skin "
                                     "colour (YCrCb, Chai and Ngan 1999) than this is not a face")
    min_face_px: int = Field(40, ge=16, le=1000, description="smallest face box side (px)")
    min_neighbors: int = Field(4, ge=1, le=50, description="Haar cascade detections that must agree (OpenCV's "
                               "minNeighbors)")

    def model(self) -> HeadCameraModel:
        return HeadCameraModel(self.width_px, self.height_px, self.hfov_deg)


class AttentionConfig(BaseModel):
    """Active perception (issue 23 item 7): where the head looks."""

    model_config = ConfigDict(extra="forbid")
    turn_to_new_voice: bool = Field(True, description="turn toward the loudest new voice outside the camera's view")
    look_hold_s: float = Field(10.0, gt=0.0, le=600.0, description="a look_at holds this long (track: while it "
                               "lasts), then the head is free again")
    speaker_after_goto_s: float = Field(15.0, gt=0.0, le=600.0, description="after goto_track is done, look for "
                                        "whoever speaks for this long and send the close-up of that face")
    follow_deg: float = Field(15.0, gt=0.0, le=90.0, description="a voice looked at is followed to the speaking "
                              "stream within this of it")
    follow_face_deg: float = Field(25.0, gt=0.0, le=90.0, description="... and to a speaking stream with a face "
                                   "within this of it (half the camera's view: the face it turned to see, "
                                   "whatever the first audio-only direction's error)")
    voice_hold_s: float = Field(3.0, gt=0.0, le=60.0, description="after turning to a voice, stay at least this long")
    closeup_period_s: float = Field(3.0, gt=0.0, le=600.0, description="one head close-up per stream per period")
    closeup_margin: float = Field(0.6, ge=0.0, le=3.0, description="margin around the face box (box sizes)")


class HeadConfig(BaseModel):
    """The robot config's ``head:`` section (absent: the robot has no head and behaves as before)."""

    model_config = ConfigDict(extra="forbid")
    pan: PanConfig = Field(default_factory=PanConfig)
    camera: HeadCameraConfig = Field(default_factory=HeadCameraConfig)
    binaural: BinauralConfig = Field(default_factory=BinauralConfig)
    streams: StreamConfig = Field(default_factory=StreamConfig)
    attention: AttentionConfig = Field(default_factory=AttentionConfig)
    height_m: float = Field(1.55, gt=0.2, le=2.5, description="head centre above the floor (m); at 1.55 m a "
                            "standing adult's whole face stays in the camera's view from 0.8 m")
    block_s: float = Field(0.1, ge=0.05, le=2.0, description="the hop (s): the head worker takes the audio and "
                           "frames that arrived in it and publishes one measurement per hop")
    audio_curve: Literal["window", "sum"] = Field("window", description="Algorithm II's audio curve: the "
                                                  "localizer's window curve (its integration_s, frames compressed) "
                                                  "or the plain sum of the frame curves of the last window_s")
    window_s: float = Field(0.5, ge=0.05, le=5.0, description="audio_curve sum: the frames of this past (s), "
                            "seed 000's segment; also the span of the level gate min_level_db")
    history_s: float = Field(2.0, ge=0.5, le=10.0, description="Algorithm I looks at this much past (s): its "
                             "newest segment gets the 1.5 s of context each side that av.ActivityConfig "
                             "correlates over on its past side")
    min_level_db: float = Field(40.0, ge=0.0, le=120.0, description="ears quieter than this over window_s "
                                "(dB SPL) have no sound to localize")
    extract_range_deg: float = Field(8.0, gt=0.0, le=45.0, description="000 Eq. 6 Range_A (deg)")
    fusion_sigma_deg: float = Field(5.0, gt=0.0, le=30.0, description="000 Eq. 9 sigma (deg)")
    speaker_min_rel: float = Field(0.7, gt=0.0, lt=1.0, description="Algorithm II: a speaker's peak reaches this "
                                   "share of the curve's highest (000 uses 0.3; in the simulator the floor and "
                                   "ceiling reflections of one talker 50 deg aside reach 0.5-0.6 of its peak at "
                                   "lateral 15-25 deg over 0.5 s)")
    max_speakers: int = Field(2, ge=1, le=4, description="Algorithm II: speakers per hop at most")
    min_auditory_s: float = Field(0.5, ge=0.0, le=10.0, description="a voice without a face is published (and "
                                  "turned to) once its stream has had events for this long: a talker talks for "
                                  "more than a second, a reflection's peak comes and goes")
    max_lag_s: float = Field(1.0, ge=0.1, le=20.0, description="audio older than this when the worker gets to it "
                             "is skipped (counted as dropped hops; the localizer starts afresh); a shorter lag is "
                             "caught up in one longer hop")
    coverage_range_m: float = Field(4.0, gt=0.0, le=50.0, description="the head camera sees faces this far")


@dataclass
class HeadPose:
    """Where the head was for a block: robot pose (site, estimated) and the measured pan (deg, + left)."""

    x_m: float
    y_m: float
    heading_rad: float
    pan_deg: float

    @property
    def heading_deg(self) -> float:
        """The head's heading in the site frame (deg): robot heading + pan."""
        return math.degrees(self.heading_rad) + self.pan_deg


@dataclass
class FaceSeen:
    """A face of the block: visual stream id, head-frame azimuth (deg), box in the last frame, distance, active."""

    stream_id: int
    azimuth_deg: float
    box: tuple[int, int, int, int]
    distance_m: float
    active: bool | None


@dataclass
class HeadResult:
    """One block's output: detections to publish, the faces, speakers out of view (site azimuth, strength)."""

    t_s: float
    detections: list[Detection]
    faces: list[FaceSeen]
    voices_out_of_view: list[tuple[int, float, float]]  # (auditory stream id, site azimuth deg, strength)
    speaking_streams: list[tuple[int, float, int | None]]  # (record stream id, site azimuth deg, visual id)
    level_db: float
    frame: np.ndarray | None = None
    timing_s: dict = field(default_factory=dict)
    head_site_deg: float = math.nan  # the head's heading in the site frame during the block (robot + pan), deg


def join_faces(frames: list[list], gate_deg: float = 4.0) -> list[list]:
    """The faces of a block's frames joined into one list per person (nearest azimuth within ``gate_deg`` of the
    person's last one, as ``faces.track_faces``), each ``len(frames)`` long with None where not seen."""
    people: list[list] = []
    last: list[float] = []
    for i, faces in enumerate(frames):
        taken: set[int] = set()
        for f in sorted(faces, key=lambda f: f.azimuth_deg):
            cands = [(abs(f.azimuth_deg - az), k) for k, az in enumerate(last) if k not in taken
                     and abs(f.azimuth_deg - az) <= gate_deg]
            if cands:
                k = min(cands)[1]
            else:
                people.append([None] * len(frames))
                last.append(f.azimuth_deg)
                k = len(people) - 1
            taken.add(k)
            last[k] = f.azimuth_deg
            people[k][i] = f
    return people


def skin_fraction(img: np.ndarray, box: tuple[int, int, int, int]) -> float:
    """Share of skin-coloured pixels in the middle half of a face box of a BGR image: Cr in [133, 173] and Cb in
    [77, 127] (Chai and Ngan 1999's YCrCb skin range); rejects the cascade's false faces on walls."""
    import cv2

    x, y, w, h = box
    H, W = img.shape[:2]
    x0, y0, x1, y1 = max(0, x + w // 4), max(0, y + h // 4), min(W, x + 3 * w // 4), min(H, y + 3 * h // 4)
    if x1 <= x0 or y1 <= y0 or img.ndim != 3:
        return 0.0
    ycc = cv2.cvtColor(np.ascontiguousarray(img[y0:y1, x0:x1]), cv2.COLOR_BGR2YCrCb)
    cr, cb = ycc[..., 1], ycc[..., 2]
    return float(np.mean((cr >= 133) & (cr <= 173) & (cb >= 77) & (cb <= 127)))


def face_closeup(img: np.ndarray, box: tuple[int, int, int, int], margin: float) -> np.ndarray | None:
    """The close-up of a face: its box with ``margin`` box sizes around it, the face in the middle (black beyond
    the frame's edge). None when the box itself is not wholly inside the frame (a held box that the head's turn
    moved to the edge: part of the face is out of view) or is smaller than 4 px."""
    import cv2

    x, y, w, h = (int(v) for v in box)
    H, W = img.shape[:2]
    if x < 0 or y < 0 or x + w > W or y + h > H or w < 4 or h < 4:
        return None
    x0, y0, x1, y1 = int(x - margin * w), int(y - margin * h), int(x + w + margin * w), int(y + h + margin * h)
    pad = max(0, -x0, -y0, x1 - W, y1 - H)
    if pad:
        img = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=(0,) * (img.shape[2] if
                                                                                              img.ndim == 3 else 1))
    return img[y0 + pad:y1 + pad, x0 + pad:x1 + pad]


def _iou(a, b) -> float:
    ax0, ay0, aw, ah = a
    bx0, by0, bw, bh = b
    ix = max(0, min(ax0 + aw, bx0 + bw) - max(ax0, bx0))
    iy = max(0, min(ay0 + ah, by0 + bh) - max(ay0, by0))
    inter = ix * iy
    return inter / float(aw * ah + bw * bh - inter) if inter else 0.0


def ear_level_db(left: np.ndarray, right: np.ndarray) -> float:
    """RMS level of the two ear signals (Pa) in dB SPL."""
    p2 = 0.5 * (float(np.mean(np.square(left))) + float(np.mean(np.square(right))))
    return 10.0 * math.log10(max(p2, 1e-30) / P_REF_PA ** 2)


class BackgroundFaces:
    """The Haar cascade beside the hops: :meth:`submit` hands a frame to a thread of its own (a frame submitted while
    it works is not queued: the cascade runs on every ``detect_every``-th frame anyway), :meth:`take` returns the
    boxes of a detection that finished since the last call (None if none). ``detect(img) -> boxes`` is run in the
    thread; OpenCV releases the GIL while the cascade runs, so the hop's own work goes on meanwhile."""

    def __init__(self, detect):
        self._detect = detect
        self._cv = threading.Condition()
        self._job: np.ndarray | None = None
        self._done: list | None = None
        self._busy = False
        self._closed = False
        self._job_tag = self._done_tag = self.taken_tag = None
        self.errors = 0
        self.cpu_s = 0.0  # CPU s of the detections so far (this thread's)
        self._thread = threading.Thread(target=self._run, name="head-faces", daemon=True)
        self._thread.start()

    def submit(self, img: np.ndarray, tag=None) -> bool:
        """Detect the faces of ``img`` in the thread; False (nothing done) while an earlier frame is in work.
        ``tag`` (e.g. where the head looked when the frame was taken) comes back as :attr:`taken_tag`."""
        with self._cv:
            if self._busy or self._closed:
                return False
            self._job, self._busy, self._job_tag = img, True, tag
            self._cv.notify_all()
            return True

    def take(self) -> list | None:
        """The boxes of the detection finished since the last call, or None; :attr:`taken_tag` is its frame's
        ``tag``."""
        with self._cv:
            done, self._done = self._done, None
            if done is not None:
                self.taken_tag = self._done_tag
            return done

    def wait_idle(self, timeout_s: float = 5.0) -> bool:
        """Wait until the detection in work (if any) has finished (tests and offline runs)."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._busy, timeout_s)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._job is not None or self._closed)
                if self._closed:
                    return
                img, self._job, tag = self._job, None, self._job_tag
            c0 = time.thread_time()
            try:
                found = self._detect(img)
            except Exception:  # a failed detection keeps the old boxes; counted
                found = None
                self.errors += 1
            with self._cv:
                self.cpu_s += time.thread_time() - c0
                if found is not None:
                    self._done, self._done_tag = found, tag
                self._busy = False
                self._cv.notify_all()


class HeadPipeline:
    """Per-hop head processing (module docstring). State: the localizer (continuous audio), the window of frame
    curves and ear levels, the stream tracker, Algorithm I's history per visual stream, the auditory streams' last
    strengths, the face detector (and its thread with ``detect_background``)."""

    def __init__(self, cfg: HeadConfig):
        from agents.robot.head.faces import FaceDetector
        from agents.robot.head.localize import make_localizer

        self.cfg = cfg
        self.localizer = make_localizer(cfg.binaural)
        self.camera = cfg.camera.model()
        self.detector = FaceDetector(self.camera, min_face_px=cfg.camera.min_face_px,
                                     min_neighbors=cfg.camera.min_neighbors)
        self.small_detector = FaceDetector(self.camera, min_face_px=max(16, int(cfg.camera.min_face_px
                                                                                 * cfg.camera.detect_scale)),
                                           min_neighbors=cfg.camera.min_neighbors)
        self._kept: list = []  # (box, detection rounds missed), as seen from _kept_heading_deg
        self._kept_heading_deg: float | None = None  # site heading of the head camera the kept boxes are for
        self._frame_no = 0
        self.background = BackgroundFaces(self._detect_boxes) if cfg.camera.detect_background else None
        self.tracker = StreamTracker(cfg.streams)
        self.activity_cfg = ActivityConfig()
        self._audio_t: deque = deque()  # per hop: (times (F,), {visual id: power (F,)})
        self._extract: deque = deque()  # per hop, beside _audio_t: (times (F,), its Eq. 6 source, see _hop_source)
        self._video: deque = deque()  # per hop: (times (N,), {visual id: mouth (N,)})
        self._window: deque = deque()  # frame curves (181,) of the last window_s (audio_curve "sum")
        self._levels: deque = deque()  # per hop: (samples, sum of squares of both ears) of the last window_s
        self._fed_s = 0.0  # audio fed to the localizer since its (re)start, s
        self.strength: dict[int, float] = {}
        self.blocks = 0

    def close(self) -> None:
        """Stop the face thread (``detect_background``)."""
        if self.background is not None:
            self.background.close()

    def reset_audio(self) -> None:
        """Audio continuity is broken (skipped audio): the localizer and the window start afresh."""
        self.localizer.reset()
        self._fed_s = 0.0
        self._window.clear()
        self._levels.clear()

    def process(self, t_end_s: float, left: np.ndarray, right: np.ndarray, frames: list[np.ndarray],
                frame_times_s: np.ndarray, pose: HeadPose) -> HeadResult:
        """One hop: the ears' samples (any length, following the previous hop's) ending at ``t_end_s`` (the clock
        of the published messages, s), the frames taken in it at ``frame_times_s`` (same clock)."""
        cfg = self.cfg
        tm0 = time.perf_counter()
        left, right = np.asarray(left, float), np.asarray(right, float)
        if left.shape != right.shape or left.ndim != 1 or len(left) < 32 or not (
                np.all(np.isfinite(left)) and np.all(np.isfinite(right))):
            raise ValueError(f"ears: two finite 1-D signals of the same length expected, got {left.shape}, "
                             f"{right.shape}")
        self.blocks += 1
        fs = cfg.binaural.fs_hz
        level = self._window_level_db(left, right)
        fr = self.localizer.process(left, right)
        self._fed_s += len(left) / fs
        tm1 = time.perf_counter()
        n = fr.n_frames
        t_audio = t_end_s - (self._fed_s - np.asarray(fr.times_s, float))  # frame centres on the clock
        head_deg = pose.heading_deg
        # faces: cascade on every detect_every-th frame (in its thread), mouths on every frame
        faces_per_frame = self._faces(frames, head_deg)
        tm2 = time.perf_counter()
        faces: list[FaceSeen] = []
        mouths: dict[int, np.ndarray] = {}
        for obs in join_faces(faces_per_frame):
            seen = [(i, ob) for i, ob in enumerate(obs) if ob is not None]
            if len(seen) < max(1, len(obs) // 2):
                continue  # a face in fewer than half of the hop's frames: a flicker of the cascade
            az_head = float(np.mean([ob.azimuth_deg for _, ob in seen]))
            dist_m = float(np.median([ob.distance_m for _, ob in seen]))
            az_site = wrap_deg(az_head + head_deg)
            a = math.radians(az_site)
            t_seen = float(frame_times_s[seen[-1][0]])
            sid = self.tracker.add_visual(VisualEvent(t_seen, pose.x_m + dist_m * math.cos(a),
                                                      pose.y_m + dist_m * math.sin(a), az_site))
            if sid is None:
                continue
            mouths[sid] = np.array([np.nan if ob is None else ob.mouth_dark_frac for ob in obs])
            faces.append(FaceSeen(sid, az_head, seen[-1][1].box, dist_m, None))
        # Algorithm I over the history: extracted audio toward each face against its mouth
        if n:
            powers = {f.stream_id: self._power_toward(fr, f.azimuth_deg) for f in faces}
            self._audio_t.append((t_audio, powers))
            self._extract.append((t_audio, self._hop_source(fr)))
        if len(frames):
            self._video.append((np.asarray(frame_times_s, float), mouths))
        for q in (self._audio_t, self._video, self._extract):
            while q and q[0][0][-1] < t_end_s - cfg.history_s:
                q.popleft()
        active = self._activity(faces)
        for f in faces:
            f.active = active.get(f.stream_id)
        # Algorithm II on the window's curve, then auditory events in the site frame
        voices_out: list[tuple[int, float, float]] = []
        curve = self._audio_curve(fr)
        if level >= cfg.min_level_db and curve is not None:
            curve = np.clip(np.nan_to_num(curve), 0.0, None)
            if np.any(curve > 0):
                in_view = [FaceInView(str(f.stream_id), f.azimuth_deg, f.active) for f in faces]
                fusion = fuse(curve, in_view, sigma_deg=cfg.fusion_sigma_deg, min_rel=cfg.speaker_min_rel,
                              max_speakers=cfg.max_speakers)
                for sp in fusion.speakers:
                    az_head = sp.azimuth_deg
                    if sp.face_id is None and any(f.active is False and abs(f.azimuth_deg - az_head)
                                                  <= 2 * cfg.fusion_sigma_deg for f in faces):
                        continue  # the audio peak at a face Algorithm I found silent: leakage or a false lip
                    az_site = wrap_deg(az_head + head_deg)
                    sid = self.tracker.add_auditory(AuditoryEvent(t_end_s, az_site, None, 1.0))
                    if sid is None:
                        continue
                    self.strength[sid] = float(sp.strength)
                    if not self.camera.in_view(az_head):
                        voices_out.append((sid, az_site, float(sp.strength)))
        self.tracker.update(t_end_s)
        self.strength = {k: v for k, v in self.strength.items() if k in self.tracker.streams}
        voices_out = [v for v in voices_out if self._established(v[0])]
        dets, speaking = [], []
        for r in self.tracker.records():
            if r.kind == "auditory" and not self._established(r.stream_id):
                continue
            z = np.array([r.bearing_rad(head_deg)])
            attrs = {**r.detection_attrs(), "kind": KIND_OF_STREAM[r.kind],
                     "azimuth_site_deg": round(r.azimuth_deg, 2)}
            if r.auditory_id is not None and r.auditory_id in self.strength:
                attrs["level"] = round(self.strength[r.auditory_id], 4)
            if r.visual_id is not None:
                act = next((f.active for f in faces if f.stream_id == r.visual_id), None)
                if act is not None:
                    attrs["active"] = bool(act)
            dets.append(Detection("bearing", z, np.array([[r.var_rad2]]), attrs))
            if r.speaking:
                speaking.append((r.stream_id, r.azimuth_deg, r.visual_id))
        tm3 = time.perf_counter()
        return HeadResult(t_end_s, dets, faces, voices_out, speaking, level, frames[-1] if len(frames) else None,
                          {"localize": tm1 - tm0, "faces": tm2 - tm1, "rest": tm3 - tm2}, head_deg)

    def _window_level_db(self, left: np.ndarray, right: np.ndarray) -> float:
        """Ear level (dB SPL, :func:`ear_level_db`) over the last ``window_s`` of hops, this one included."""
        fs = self.cfg.binaural.fs_hz
        self._levels.append((len(left), 0.5 * (float(np.sum(np.square(left))) + float(np.sum(np.square(right))))))
        while len(self._levels) > 1 and sum(m for m, _ in list(self._levels)[1:]) >= self.cfg.window_s * fs:
            self._levels.popleft()
        p2 = sum(e for _, e in self._levels) / max(1, sum(m for m, _ in self._levels))
        return 10.0 * math.log10(max(p2, 1e-30) / P_REF_PA ** 2)

    def _audio_curve(self, fr) -> np.ndarray | None:
        """Algorithm II's audio curve (181,) now: the localizer's window curve (``audio_curve: window``) or the
        sum of the frame curves of the last ``window_s`` (``sum``); None before the first frame."""
        cfg = self.cfg
        if cfg.audio_curve == "window":
            if fr.n_frames:
                self._window.clear()
                self._window.append(np.asarray(fr.curve[-1], float))
            return self._window[-1] if self._window else None
        for c in np.asarray(fr.frame_curve, float):
            self._window.append(c)
        keep = max(1, int(round(cfg.window_s / cfg.binaural.frame_s)))
        while len(self._window) > keep:
            self._window.popleft()
        return np.sum(self._window, axis=0) if self._window else None

    def _detect_boxes(self, img: np.ndarray) -> list[tuple[int, int, int, int]]:
        """The cascade at ``detect_scale`` of the size, its boxes at full size, kept only where the box's centre
        is skin-coloured."""
        import cv2

        f = self.cfg.camera.detect_scale
        small = cv2.resize(img, (max(16, int(img.shape[1] * f)), max(16, int(img.shape[0] * f))),
                           interpolation=cv2.INTER_AREA)
        found = [tuple(int(round(v / f)) for v in ob.box) for ob in self.small_detector.detect(small)]
        return [b for b in found if skin_fraction(img, b) >= self.cfg.camera.min_skin_fraction]

    def _update_boxes(self, found: list) -> None:
        """A detection round: its boxes, and a box it missed held one more round."""
        self._kept = [(b, 0) for b in found] + [(b, m + 1) for b, m in self._kept
                                                if m < 1 and all(_iou(b, g) < 0.3 for g in found)]

    def _turn_boxes(self, to_heading_deg: float) -> None:
        """Move the kept boxes to where their faces are seen from the head camera's site heading
        ``to_heading_deg``: a face at azimuth a from the heading the boxes were found at is at a - (turn) now
        (the pinhole model's column of that azimuth); a face turned out of view is dropped. Boxes held across a
        turn (the cascade runs on every few frames, in its thread a little later) would otherwise put the face -
        and the head re-centring on it - where it was before the turn (at 90 deg/s, 0.3 s held is 27 deg)."""
        if self._kept_heading_deg is None:
            self._kept_heading_deg = to_heading_deg
            return
        turn = wrap_deg(to_heading_deg - self._kept_heading_deg)
        self._kept_heading_deg = to_heading_deg
        if abs(turn) < 0.1 or not self._kept:
            return
        cam = self.camera
        moved = []
        for (x, y, w, h), missed in self._kept:
            a = cam.azimuth_deg(x + w / 2.0) - turn
            if abs(a) >= 80.0:
                continue
            u = cam.cx - cam.focal_px * math.tan(math.radians(a))
            nx = int(round(u - w / 2.0))
            if nx + w <= 0 or nx >= cam.width_px:
                continue
            moved.append(((nx, y, w, h), missed))
        self._kept = moved

    def _faces(self, frames: list[np.ndarray], heading_deg: float = 0.0) -> list[list]:
        """Faces per frame: the Haar cascade (:meth:`_detect_boxes`) on every ``detect_every``-th frame (across
        hops), in the face thread with ``detect_background`` (its boxes are used from the frame after the one it
        finished on), the mouths measured on every frame at full size with the newest boxes, every box moved by
        the head's turn since its frame (:meth:`_turn_boxes`; ``heading_deg``: the head camera's site heading of
        this hop's frames)."""
        c = self.cfg.camera
        out = []
        for img in frames:
            if self.background is not None:
                done = self.background.take()
                if done is not None:
                    tag = self.background.taken_tag
                    self._turn_boxes(heading_deg if tag is None else float(tag))
                    self._update_boxes(done)
            self._turn_boxes(heading_deg)
            if self._frame_no % c.detect_every == 0:
                if self.background is None:
                    self._update_boxes(self._detect_boxes(img))
                elif not self.background.submit(img, heading_deg):
                    self._frame_no -= 1  # the thread is still at work: the next frame is the cascade's
            self._frame_no += 1
            out.append(self.detector.measure(img, sorted(b for b, _ in self._kept)))
        return out

    def _established(self, stream_id: int) -> bool:
        s = self.tracker.streams.get(stream_id)
        return s is not None and s.n_events >= 2 and s.t_last_s - s.t_start_s >= self.cfg.min_auditory_s - 1e-9

    def _power_toward(self, fr, azimuth_deg: float) -> np.ndarray:
        """000 Eq. 6 extracted power toward a face (seed 000's units), or the curve at the face (seed 001)."""
        if "unit_loc_deg" in fr.extra:
            from agents.robot.head.binaural_bob import extract_speaker
            return extract_speaker(fr, azimuth_deg, self.cfg.extract_range_deg)[0]
        i = int(np.argmin(np.abs(AZIMUTH_GRID_DEG - azimuth_deg)))
        return np.clip(np.nan_to_num(fr.frame_curve[:, i]), 0.0, None)

    def _hop_source(self, fr) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        """What Eq. 6 needs of a hop to extract any direction later: the units' location cues and their energies
        where the precedence filter kept them (seed 000; (channels, F) each), or None and the frame curve (F, 181)
        for seed 001 (whose "extraction" is its curve at the direction); with the frame curve (F, 181) last."""
        curve = np.clip(np.nan_to_num(np.asarray(fr.frame_curve, float)), 0.0, None)
        ex = fr.extra
        if "unit_loc_deg" in ex:
            return (np.asarray(ex["unit_loc_deg"], float), np.where(ex["unit_kept"], ex["unit_energy"], 0.0),
                    curve)
        return None, curve, curve

    def _sources(self, cut: int) -> dict[float, np.ndarray]:
        """Algorithm I's unseen-source leakage test needs the audio of the directions the ears hear
        (``av.speaker_activity``'s ``source_power``): the audio-only peaks of the history's summed frame curves
        (``av.audio_only``), each with its Eq. 6 power over the history (the first ``cut`` frames left out, as
        :meth:`_activity` cuts them)."""
        if not self._extract:
            return {}
        curve = np.sum([c.sum(axis=0) for _, (_, _, c) in self._extract], axis=0)
        if not np.any(curve > 0):
            return {}
        out = {}
        r = self.cfg.extract_range_deg
        for sp in audio_only(curve):
            az = float(sp.azimuth_deg)
            parts = []
            for _, (loc, energy, c) in self._extract:
                if loc is None:
                    parts.append(c[:, int(np.argmin(np.abs(AZIMUTH_GRID_DEG - az)))])
                else:
                    with np.errstate(invalid="ignore"):
                        parts.append(np.sum(np.where(np.abs(loc - az) < r, energy, 0.0), axis=0))
            out[az] = np.concatenate(parts)[cut:]
        return out

    def _activity(self, faces: list[FaceSeen]) -> dict[int, bool]:
        """Algorithm I's decision for the newest segment of each face seen now (None: not enough history). The
        history is cut at its start to whole segments, so that the last segment ends at the newest audio frame."""
        if not faces or len(self._audio_t) < 2 or len(self._video) < 2:
            return {}
        ids = [f.stream_id for f in faces]
        ta = np.concatenate([t for t, _ in self._audio_t])
        tv = np.concatenate([t for t, _ in self._video])
        if len(ta) < 4 or len(tv) < 4 or not (np.all(np.diff(ta) > 0) and np.all(np.diff(tv) > 0)):
            return {}
        powers, mouths = {}, {}
        for k in ids:
            powers[k] = np.concatenate([p.get(k, np.zeros(len(t))) for t, p in self._audio_t])
            mouths[k] = np.concatenate([m.get(k, np.full(len(t), np.nan)) for t, m in self._video])
        per_seg = max(2, int(round(self.activity_cfg.segment_s / float(np.median(np.diff(ta))))))
        cut = len(ta) % per_seg
        if len(ta) - cut < per_seg:
            return {}
        ta = ta[cut:]
        powers = {k: p[cut:] for k, p in powers.items()}
        sources = self._sources(cut)
        curve = np.concatenate([c for _, (_, _, c) in self._extract])[cut:]  # Eq. 5 per frame: which face is louder
        try:
            act = speaker_activity(ta, powers, tv, mouths, self.activity_cfg,
                                   {f.stream_id: f.azimuth_deg for f in faces}, sources,
                                   audio_curve=curve if len(curve) == len(ta) else None)
        except ValueError:
            return {}
        out = {}
        for k, a in act.items():
            if len(a.valid) and a.valid[-1]:
                out[k] = bool(a.active[-1])
        return out
