"""Per-agent health of the measurement stream, as the fusion server sees it (for its status).

Per agent: measurements received, refused as too late, refused as ``future`` (stamped ahead of the server's
clock: that agent's clock is ahead), rejected (malformed, duplicate, out of range, inbox full), the lag = arrival time on the server's corrected clock minus the measurement's capture ``t``
(p50/p95 over the last ``window_s``, ms) and the age of the last arrival (s). A large lag with a growing
``too_late`` reads as "cam1 is 12 s behind: its detections are being discarded".

Owned by the fusion server's owner thread (no locking).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

OTHER = "(other)"  # agents beyond ``max_agents`` share this entry (bounded memory under junk agent ids)


@dataclass
class _Agent:
    measurements: int = 0
    too_late: int = 0
    future: int = 0
    rejected: int = 0
    last_arrival_mono: float = -math.inf
    lags: deque = field(default_factory=lambda: deque(maxlen=4096))  # (arrival monotonic s, lag s)


class AgentHealth:
    """Counters and lag window per agent id. ``observe`` per measurement, ``summary`` for the status."""

    def __init__(self, window_s: float = 10.0, max_agents: int = 256):
        self.window_s = float(window_s)
        self.max_agents = int(max_agents)
        self._agents: dict[str, _Agent] = {}
        self.last_arrival_mono = -math.inf  # any agent

    def _entry(self, agent: object) -> _Agent:
        name = agent if isinstance(agent, str) and agent else OTHER
        a = self._agents.get(name)
        if a is None:
            if len(self._agents) >= self.max_agents:
                name = OTHER
                a = self._agents.get(name)
            if a is None:
                a = self._agents[name] = _Agent()
        return a

    def observe(self, agent: object, t_capture: object, arrival_mono: float, arrival_clock: float, kind: str) -> None:
        """One measurement of ``agent`` captured at ``t_capture`` (UNIX s), arrived at ``arrival_mono``
        (monotonic s) = ``arrival_clock`` (server's corrected UNIX s); ``kind``: its class in the fuser
        (in_order, late, too_late, duplicate, rejected)."""
        a = self._entry(agent)
        a.measurements += 1
        if kind == "too_late":
            a.too_late += 1
        elif kind == "future":
            a.future += 1
        elif kind in ("rejected", "duplicate"):
            a.rejected += 1
        a.last_arrival_mono = max(a.last_arrival_mono, arrival_mono)
        self.last_arrival_mono = max(self.last_arrival_mono, arrival_mono)
        if not isinstance(t_capture, bool) and isinstance(t_capture, (int, float)):
            lag = arrival_clock - float(t_capture)
            if math.isfinite(lag):
                a.lags.append((arrival_mono, lag))

    def last_measurement_age_s(self, now_mono: float) -> float | None:
        """Seconds since the last measurement of any agent (None before the first)."""
        return now_mono - self.last_arrival_mono if math.isfinite(self.last_arrival_mono) else None

    def summary(self, now_mono: float) -> dict[str, dict]:
        """``{agent: {"measurements", "too_late", "future", "rejected", "lag_ms_p50", "lag_ms_p95",
        "last_arrival_age_s"}}``; lag percentiles over the last ``window_s`` (None without arrivals then)."""
        out = {}
        horizon = now_mono - self.window_s
        for name, a in self._agents.items():
            while a.lags and a.lags[0][0] < horizon:
                a.lags.popleft()
            p50 = p95 = None
            if a.lags:
                p50, p95 = (float(v) * 1e3 for v in np.percentile([lag for _, lag in a.lags], [50, 95]))
            out[name] = {
                "measurements": a.measurements, "too_late": a.too_late, "future": a.future, "rejected": a.rejected,
                "lag_ms_p50": p50, "lag_ms_p95": p95,
                "last_arrival_age_s": now_mono - a.last_arrival_mono if math.isfinite(a.last_arrival_mono) else None,
            }
        return out
