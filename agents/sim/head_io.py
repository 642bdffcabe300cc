"""The simulated robot head (issue 23): the pan axis, the two ear signals and the head camera in the scenario's world.

``SimRobotPlugin.open_head`` (``agents/sim/robot_io.py``) builds a :class:`agents.robot.interface.HeadIO` from the
robot config's ``head:`` section (``agents.robot.head.pipeline.HeadConfig``):

- the pan axis: ``agents.robot.head.drive.SimPanHead`` (range, speed and acceleration limits);
- :class:`SimHeadSenses`: the ears and the face camera at the head's TRUE pose (the simulated drive's true pose
  + the pan), ``head.height_m`` above the floor. Every person of the scenario with a ``talking`` schedule has a
  seeded speech-like signal (``agents.sim.binaural.talk_signal``, which the static arrays hear too) during each stretch of it; a
  ``lips_only`` stretch moves the lips without a sound. The ears hear the talkers where they are at the block's
  time through the room (the bounding box of the room polygon as a shoebox, RT60 of the scenario, image sources
  up to ``rir_max_order`` so a pan costs milliseconds) and the rigid-sphere head (``agents.sim.binaural``);
  the camera draws every person present as a face whose mouth follows their talking
  (``agents.sim.face_camera``), mouths at ``height_m - 0.15``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from agents.robot.head.drive import SimPanHead
from agents.robot.interface import HeadIO
from agents.sim.binaural import BinauralScene, HeadPose, RoomSpec, Talker, render_binaural, talk_signal
from agents.sim.world import World

MOUTH_BELOW_TOP_M = 0.15
RIR_MAX_ORDER = 3
MAX_RIR_S = 0.25


class SimHeadSenses:
    """Ears and head camera of the simulated head. State: the talkers' dry signals, the face renderer, counts."""

    def __init__(self, world: World, true_pose: Callable[[], np.ndarray], pan_deg: Callable[[], float], head_cfg,
                 fs_hz: int = 16000, rir_max_order: int = RIR_MAX_ORDER):
        sc = world.scenario
        self.world, self.cfg, self.fs_hz = world, head_cfg, int(fs_hz)
        self._true_pose, self._pan = true_pose, pan_deg
        P = np.asarray(sc.room.polygon_m, dtype=float)
        self.origin = P.min(axis=0)
        dims = P.max(axis=0) - self.origin
        self.room = RoomSpec((float(dims[0]), float(dims[1]), float(sc.room.wall_height_m)), float(sc.room.rt60_s),
                             rir_max_order)
        n = int(math.ceil(sc.duration_s * self.fs_hz)) + 1
        self.sound: dict[str, np.ndarray] = {}
        self.lips: dict[str, np.ndarray] = {}
        self.mouth_z: dict[str, float] = {}
        for p in sc.intruders:
            self.mouth_z[p.id] = float(p.height_m) - MOUTH_BELOW_TOP_M
            if not p.talking:
                continue
            snd, lip = np.zeros(n), np.zeros(n)
            for k, span in enumerate(p.talking):
                i0, i1 = int(span.start_s * self.fs_hz), min(n, int(span.end_s * self.fs_hz))
                if i1 - i0 < 16:
                    continue
                sig = talk_signal(world.seed, p.id, k, (i1 - i0) / self.fs_hz, span.level_db, self.fs_hz)
                (lip if span.lips_only else snd)[i0:i0 + len(sig)] += sig
                lip[i0:i0 + len(sig)] += 0.0 if span.lips_only else sig
            snd.flags.writeable = lip.flags.writeable = False  # fixed for the run: checked finite once per frame
            self.sound[p.id], self.lips[p.id] = snd, lip
        self._renderer = None
        self.frames = 0
        self.blocks = 0

    def head_pose(self) -> HeadPose:
        """The head's true pose in the shoebox frame (room corner at the origin)."""
        tp = self._true_pose()
        return HeadPose(float(tp[0] - self.origin[0]), float(tp[1] - self.origin[1]), float(self.cfg.height_m),
                        math.degrees(float(tp[2])), float(self._pan()))

    def _inside(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        d = self.room.dims_m
        e = 0.05
        return (min(max(x, e), d[0] - e), min(max(y, e), d[1] - e), min(max(z, e), d[2] - e))

    def _talkers(self, t_s: float, i0: int | None = None, i1: int | None = None) -> list[Talker]:
        """The people present at ``t_s`` as talkers; with ``i0:i1`` their sound in that sample range (audio), else
        their whole lips signal (camera)."""
        out = []
        for p in self.world.people_at(t_s):
            if not p.visible:
                continue
            pos = self._inside(p.x_m - self.origin[0], p.y_m - self.origin[1], self.mouth_z.get(p.id, 1.6))
            if i0 is None:
                sig = self.lips.get(p.id)
                out.append(Talker(p.id, pos, sig, speaking=False))
                continue
            snd = self.sound.get(p.id)
            if snd is None:
                continue
            seg = np.zeros(i1 - i0)
            a, b = max(i0, 0), min(i1, len(snd))
            if b > a:
                seg[a - i0:b - i0] = snd[a:b]
            if np.any(seg):
                out.append(Talker(p.id, pos, seg))
        return out

    def ears(self, t_s: float, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Left and right ear signals (Pa) of the ``duration_s`` ending at scenario time ``t_s`` (the room's
        reverberation of the ``MAX_RIR_S`` before included), at the head's pose now."""
        fs = self.fs_hz
        n = int(round(duration_s * fs))
        pre = int(MAX_RIR_S * fs)
        i1 = int(round(t_s * fs))
        i0 = i1 - n - pre
        head = self.head_pose()
        head = HeadPose(*self._inside(head.x_m, head.y_m, head.z_m), head.heading_deg, head.pan_deg)
        scene = BinauralScene(self.room, head, tuple(self._talkers(t_s, i0, i1)), fs)
        self.blocks += 1
        r = render_binaural(scene, duration_s=(n + pre) / fs, seed=self.world.seed * 100003 + self.blocks)
        return r.left[-n:], r.right[-n:]

    def frame(self, t_s: float) -> np.ndarray:
        """The head camera's image (BGR) at scenario time ``t_s``, at the head's pose now."""
        from agents.sim.face_camera import FaceCameraRenderer

        head = self.head_pose()
        scene = BinauralScene(self.room, HeadPose(*self._inside(head.x_m, head.y_m, head.z_m), head.heading_deg,
                                                  head.pan_deg), tuple(self._talkers(t_s)), self.fs_hz,
                              noise_spl_db=None)
        if self._renderer is None:
            self._renderer = FaceCameraRenderer(scene, self.cfg.camera.model(), seed=self.world.seed)
        self._renderer.scene = scene
        img, _ = self._renderer.render(t_s, self.frames)
        self.frames += 1
        return img

    def truth_azimuths(self, t_s: float) -> dict[str, float]:
        """Site-frame azimuth (deg) of every person present from the head's true position (for tests)."""
        tp = self._true_pose()
        return {p.id: math.degrees(math.atan2(p.y_m - tp[1], p.x_m - tp[0])) for p in self.world.people_at(t_s)}


def open_head(world: World, true_pose: Callable[[], np.ndarray], head_cfg) -> HeadIO:
    """The simulated head of ``world``'s robot for the ``head:`` config section."""
    pan = SimPanHead(head_cfg.pan)
    senses = SimHeadSenses(world, true_pose, pan.pan_deg, head_cfg, int(head_cfg.binaural.fs_hz))
    return HeadIO(pan=pan, senses=senses)
