"""Where the head looks: active perception (issue 23, item 7). Pure logic with explicit times.

Priorities, highest first:

1. ``look_at`` (the operator's command): a site-frame bearing, or a track (its predicted position each step),
   held for ``look_hold_s`` (a track: while the robot knows it, at most that long);
2. after ``goto_track`` is done (the robot reached the group): whoever is speaking (the newest speaking stream,
   a face when one is associated with it) for ``speaker_after_goto_s``; the agent sends that face's close-up;
3. the loudest NEW voice outside the camera's view (an auditory stream the head has not turned to yet), held at
   least ``voice_hold_s``;
4. otherwise the head stays where it is.

Angles: site-frame azimuths in degrees (counter-clockwise from +x); the pan command is the azimuth minus the
robot's heading, clamped by the pan axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agents.robot.head.pipeline import AttentionConfig, HeadResult
from agents.robot.head.streams import wrap_deg


@dataclass
class Goal:
    """What the head looks at: ``why`` (look_at | speaker | voice), a site azimuth or a track, until ``until_s``."""

    why: str
    azimuth_deg: float | None = None
    track_id: int | None = None
    until_s: float = math.inf
    request_id: str | None = None
    stream_id: int | None = None


class Attention:
    """State: the current goal, the voices already turned to, the speaker-search window after a goto_track."""

    def __init__(self, cfg: AttentionConfig | None = None):
        self.cfg = cfg or AttentionConfig()
        self.goal: Goal | None = None
        self._visited: set[int] = set()
        self._speaker_until_s = -math.inf

    def look_at(self, now_s: float, request_id: str, azimuth_deg: float | None = None,
                track_id: int | None = None) -> Goal:
        """The operator's ``look_at``: a site bearing or a track (exactly one)."""
        if (azimuth_deg is None) == (track_id is None):
            raise ValueError("look_at: give bearing_deg or track_id")
        self.goal = Goal("look_at", None if azimuth_deg is None else wrap_deg(azimuth_deg), track_id,
                         now_s + self.cfg.look_hold_s, request_id)
        return self.goal

    def goto_done(self, now_s: float) -> None:
        """The robot reached its goto_track target: look for whoever speaks."""
        self._speaker_until_s = now_s + self.cfg.speaker_after_goto_s

    @property
    def seeking_speaker(self) -> bool:
        return self._speaker_until_s > -math.inf

    def on_result(self, now_s: float, res: HeadResult) -> Goal | None:
        """Update the goal from a block's result; returns the goal (None: no change wanted)."""
        g = self.goal
        if g is not None and now_s >= g.until_s:
            self.goal = g = None
        if g is not None and g.why == "look_at":
            return g
        if now_s < self._speaker_until_s and res.speaking_streams:
            # prefer a speaking stream that has a face (associated), else the newest voice
            sid, az, vid = max(res.speaking_streams, key=lambda s: (s[2] is not None, s[0]))
            self.goal = Goal("speaker", az, None, now_s + self.cfg.voice_hold_s, stream_id=sid)
            return self.goal
        if now_s >= self._speaker_until_s:
            self._speaker_until_s = -math.inf
        if g is not None and g.why in ("voice", "speaker"):
            self._follow(g, res)
            return g
        if self.cfg.turn_to_new_voice:
            new = [v for v in res.voices_out_of_view if v[0] not in self._visited]
            if new:
                sid, az, _ = max(new, key=lambda v: v[2])
                self._visited.add(sid)
                self.goal = Goal("voice", az, None, now_s + self.cfg.voice_hold_s, stream_id=sid)
                return self.goal
        return None

    def _follow(self, g: Goal, res: HeadResult) -> None:
        """Keep a voice centred: the goal moves to the speaking stream nearest to it (within ``follow_deg``, or
        ``follow_face_deg`` for a stream with a face), preferring one with a face (an associated stream: video
        accuracy). A turn toward a voice out of view goes where the ears said, which reverberation can pull
        20 degrees aside; once the speaker's face is in view, the head centres on it."""
        cfg = self.cfg
        near = [s for s in res.speaking_streams
                if abs(wrap_deg(s[1] - g.azimuth_deg)) <= (cfg.follow_deg if s[2] is None else cfg.follow_face_deg)]
        if near:
            sid, az, _ = min(near, key=lambda s: (s[2] is None, abs(wrap_deg(s[1] - g.azimuth_deg))))
            g.azimuth_deg, g.stream_id = az, sid

    def forget_track(self, track_id: int) -> None:
        if self.goal is not None and self.goal.track_id == track_id:
            self.goal = None
