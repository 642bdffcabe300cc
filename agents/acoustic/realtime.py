"""Real-time bookkeeping of the acoustic agent (issue 18): is it keeping up, and does it hear anything.

- :class:`LoadMonitor`: per block, the CPU seconds of work the agent's loop spent on it (its thread's CPU
  time: rendering a simulated block included, waiting for audio excluded) against the seconds of audio it
  holds, and the blocks the source skipped because the agent was late (newest data first,
  agents/acoustic/interface.py). Over the last ``window_s``::

      load = sum(work_s) / sum(audio_s)          (CPU-s per audio-s; above 1.0 even a whole core is too slow)
      dropped = skipped / (delivered + skipped)  (fraction of the audio never processed)

  CPU time, not wall time: on a busy machine the wall time of the same work grows with the other processes
  (measured: 0.8-1.0x wall against 0.4 CPU-s per audio-s), and an agent that still processes every block is
  keeping up; it is behind when audio is skipped (``dropped``), or when its own demand exceeds real time.

  ``behind`` turns on when ``dropped > enter_dropped`` or ``load > enter_load`` (the load only once the
  window holds ``min_audio_s`` of audio: the first blocks pay one-off costs) and turns off only after
  ``recover_s`` without a skipped block and with ``load < leave_load`` (hysteresis: no flapping).
- :class:`Shedding`: while behind, the beams toward tracks (speaker listening) go first, then the
  localizer is reduced.
- :func:`reduced_localizer`: the cheaper localization used while behind (8 microphone pairs of 002
  Table 1 instead of all 120, no emitter-height scan of the echo range cue).
- :class:`Hearing`: the capture time of the last block with sound above the noise floor, for the
  status (``extra["hearing"]``, ``extra["last_sound_age_s"]``): an acoustic array's silence is never a
  miss (coverage ``{"kind": "audible"}``), so a monitor needs to be told when it hears nothing.
"""

from __future__ import annotations

import math
from collections import deque

from agents.acoustic.settings import LocalizerConfig

#: 002 Table 1 configuration used while behind real time (8 pairs of the 16 facing microphones)
REDUCED_PAIR_CONFIG = 1


def reduced_localizer(cfg: LocalizerConfig) -> LocalizerConfig:
    """The cheaper localization of an agent behind real time: 8 pairs (002 Table 1 config 1) instead of
    all pairs, emitter height assumed instead of scanned (range_cues.height_scan)."""
    return cfg.model_copy(update={"pair_config": cfg.pair_config or REDUCED_PAIR_CONFIG,
                                  "echo_height_search_sigmas": 0.0})


class LoadMonitor:
    """Whether the agent keeps up with its audio (see the module docstring), with hysteresis.

    ``observe(t_s, audio_s, work_s, skipped)`` after each block (``t_s`` a monotonic clock, s;
    ``audio_s`` the block's duration; ``work_s`` the CPU seconds spent on it; ``skipped`` blocks the source
    dropped before it); ``behind`` and :meth:`reason` then describe the last ``window_s``."""

    def __init__(self, window_s: float = 2.0, enter_dropped: float = 0.05, enter_load: float = 1.2,
                 leave_load: float = 0.8, recover_s: float = 5.0, min_audio_s: float = 1.0):
        self.window_s = window_s
        self.min_audio_s = min_audio_s
        self.enter_dropped = enter_dropped
        self.enter_load = enter_load
        self.leave_load = leave_load
        self.recover_s = recover_s
        self.behind = False
        self._items: deque[tuple[float, float, float, int]] = deque()  # (t_s, audio_s, work_s, skipped)
        self._last_trouble = -math.inf  # t_s of the last block that was skipped or over budget
        self._t = -math.inf  # t_s of the last block

    def observe(self, t_s: float, audio_s: float, work_s: float, skipped: int = 0) -> bool:
        """Record one block; returns ``behind`` after it."""
        self._t = t_s
        self._items.append((t_s, audio_s, work_s, skipped))
        while self._items and self._items[0][0] < t_s - self.window_s:
            self._items.popleft()
        judged = sum(a for _, a, _, _ in self._items) >= self.min_audio_s
        load, dropped = (self.load if judged else 0.0), self.dropped
        if skipped > 0 or load >= self.leave_load:
            self._last_trouble = t_s
        if not self.behind and (dropped > self.enter_dropped or load > self.enter_load):
            self.behind = True
        elif self.behind and t_s - self._last_trouble >= self.recover_s:
            self.behind = False
        return self.behind

    @property
    def load(self) -> float:
        """Work seconds per audio second over the window (0 before any block)."""
        audio = sum(a for _, a, _, _ in self._items)
        return sum(w for _, _, w, _ in self._items) / audio if audio > 0 else 0.0

    @property
    def dropped(self) -> float:
        """Fraction of the blocks over the window that the source skipped."""
        skipped = sum(s for _, _, _, s in self._items)
        n = len(self._items) + skipped
        return skipped / n if n else 0.0

    def reason(self, shed: str = "localizing with less work") -> str:
        """Why the agent is behind, in words (empty when it is not); ``shed``: what it does about it."""
        if not self.behind:
            return ""
        if self._t - self._last_trouble >= 1.0:
            return f"recovering: behind real time until {self._t - self._last_trouble:.0f} s ago; {shed}"
        return (f"cannot keep up with real time: {100 * self.dropped:.0f} % of the audio skipped in the last "
                f"{self.window_s:g} s (processing needs {self.load:.1f} CPU-s per audio-s); {shed}")


#: what an agent behind real time sheds, least important first (Shedding.level -> words for the guard)
SHED_LEVELS = {0: "full", 1: "listening to tracks paused (no track audio or speaker labels)",
               2: "listening to tracks paused and localizing with less work"}


class Shedding:
    """Which work an agent behind real time sheds, least important first (issue 18).

    Level 0: everything. Level 1 (on entering ``behind``): no beams toward the tracks (no AudioChunks, no
    speaker identification); localization, the agent's measurements, stays whole. Level 2: also the
    reduced localizer (:func:`reduced_localizer`), once level 1 has lasted ``escalate_s`` and the
    monitor still sees trouble (load at least ``leave_load`` or skipped audio). Back to 0 when the
    LoadMonitor recovers. Without beams (``has_beams`` False) level 1 is skipped."""

    def __init__(self, has_beams: bool, escalate_s: float = 2.0):
        self.has_beams = has_beams
        self.escalate_s = escalate_s
        self.level = 0
        self._t = -math.inf

    @property
    def beams(self) -> bool:
        return self.level == 0

    @property
    def reduced_localizer(self) -> bool:
        return self.level >= 2

    def update(self, t_s: float, load: LoadMonitor) -> bool:
        """After ``load.observe``; returns whether the level changed."""
        new = self.level
        if not load.behind:
            new = 0
        elif self.level == 0:
            new = 1 if self.has_beams else 2
        elif (self.level == 1 and t_s - self._t >= self.escalate_s
              and (load.load >= load.leave_load or load.dropped > 0)):
            new = 2
        if new == self.level:
            return False
        self.level, self._t = new, t_s
        return True

    def describe(self) -> str:
        return SHED_LEVELS[self.level]


class Hearing:
    """The last time the array heard a sound (a frame above the noise floor), from the localizer's
    ``frames_active`` counter after each block."""

    def __init__(self, window_s: float = 5.0):
        self.window_s = window_s
        self.t_last_sound: float | None = None  # capture time (UNIX s) of the end of the last block with sound
        self._active = 0

    def update(self, frames_active: int, t_block_end: float) -> None:
        if frames_active > self._active:
            self.t_last_sound = t_block_end
        self._active = frames_active

    def status(self, now: float) -> dict:
        """{"hearing": bool (a sound within window_s), "last_sound_age_s": float | None}."""
        age = None if self.t_last_sound is None else max(0.0, now - self.t_last_sound)
        return {"hearing": age is not None and age <= self.window_s,
                "last_sound_age_s": None if age is None else round(age, 2)}
