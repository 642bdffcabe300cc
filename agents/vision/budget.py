"""Real-time budget of a camera agent: is it keeping up with its source, and how to say so when it is not.

A newest-first source (``sources.py``) never queues: an agent slower than its camera simply processes
fewer frames (its frame stride grows by itself) and the source counts the rest as dropped. What the
guard must be told is when that stops being harmless::

    processed_fps < min_fps_fraction * source_fps   ->  "processing 3 of 15 frames/s; the rest are dropped"
    p95(capture -> result) > max_latency_s          ->  "measurements are 1.2 s old when published"

both over the last ``window_s``. ``source_fps`` is measured (processed + dropped frames per second), so a
camera slower than its nominal rate is not the agent's fault. Hysteresis: the state turns ``degraded``
once a condition has held for ``enter_s``, and back to ``ready`` once both are better than
``recover_margin`` times their limits for ``exit_s``.
"""
from __future__ import annotations

from collections import deque

from pydantic import BaseModel, ConfigDict, Field


class BudgetConfig(BaseModel):
    """Limits of the real-time budget (module docstring)."""

    model_config = ConfigDict(extra="forbid")

    min_fps_fraction: float = Field(0.34, gt=0, le=1, description="degraded below this share of the source's "
                                                                "frames processed")
    max_latency_s: float = Field(1.0, gt=0, description="degraded when capture->result p95 exceeds this, s")
    window_s: float = Field(3.0, gt=0.2, le=60, description="rates and latencies over this window, s")
    enter_s: float = Field(2.0, ge=0, description="a condition must hold this long to degrade, s")
    exit_s: float = Field(3.0, ge=0, description="recovered this long before ready again, s")
    recover_margin: float = Field(0.8, gt=0, lt=1, description="recovered = latency < margin x limit and "
                                                              "processed share > limit / margin")


class RealTimeBudget:
    """Frames processed / dropped and their latencies over a sliding window; the ready/degraded verdict.

    Feed it ``frame(t_mono, n_dropped, latency_s)`` once per processed frame (``n_dropped``: frames the source
    skipped since the previous one) and ask ``assess(t_mono)``. Times are monotonic seconds.
    """

    def __init__(self, config: BudgetConfig | None = None):
        self.config = config or BudgetConfig()
        self._frames: deque[tuple[float, int, float]] = deque()  # (t_mono, dropped before it, latency_s)
        self.degraded = False
        self.reason = ""
        self._bad_since: float | None = None
        self._good_since: float | None = None

    def frame(self, t_mono: float, n_dropped: int, latency_s: float) -> None:
        self._frames.append((float(t_mono), int(n_dropped), float(latency_s)))

    def _trim(self, t_mono: float) -> None:
        horizon = t_mono - self.config.window_s
        while self._frames and self._frames[0][0] < horizon:
            self._frames.popleft()

    def rates(self, t_mono: float) -> tuple[float, float]:
        """(processed fps, source fps) over the window (0, 0 before two frames)."""
        self._trim(t_mono)
        if len(self._frames) < 2:
            return 0.0, 0.0
        span = max(t_mono - self._frames[0][0], 1e-3)
        n = len(self._frames) - 1  # frames after the first one, and the drops before them
        dropped = sum(d for _, d, _ in list(self._frames)[1:])
        return n / span, (n + dropped) / span

    def latency_p95_s(self, t_mono: float) -> float | None:
        self._trim(t_mono)
        if not self._frames:
            return None
        lat = sorted(x for _, _, x in self._frames)
        return lat[min(len(lat) - 1, int(0.95 * len(lat)))]

    def assess(self, t_mono: float) -> tuple[bool, str]:
        """(degraded, reason in words) with hysteresis; the reason is "" when ready."""
        cfg = self.config
        proc, src = self.rates(t_mono)
        p95 = self.latency_p95_s(t_mono)
        share = proc / src if src > 0 else 1.0
        reasons = []
        if src > 0 and share < cfg.min_fps_fraction:
            reasons.append(f"processing {proc:.0f} of {src:.0f} frames/s; the rest are dropped")
        if p95 is not None and p95 > cfg.max_latency_s:
            reasons.append(f"measurements are {p95:.1f} s old when published" if p95 >= 1.0 else
                           f"measurements are {p95:.2f} s old when published")
        good = (share > min(1.0, cfg.min_fps_fraction / cfg.recover_margin) or src == 0) and \
               (p95 is None or p95 < cfg.recover_margin * cfg.max_latency_s)
        if reasons:
            self._good_since = None
            self._bad_since = t_mono if self._bad_since is None else self._bad_since
            if self.degraded or t_mono - self._bad_since >= cfg.enter_s:
                self.degraded, self.reason = True, "; ".join(reasons)
        else:
            self._bad_since = None
            if self.degraded:
                if good:
                    self._good_since = t_mono if self._good_since is None else self._good_since
                    if t_mono - self._good_since >= cfg.exit_s:
                        self.degraded, self.reason = False, ""
                else:
                    self._good_since = None
        return self.degraded, self.reason
