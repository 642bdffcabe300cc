"""The fusion server's door (issue 20): who may speak, and how much, before anything reaches the tracker.

Per measurement, in the subscriber callback (cheap, no tracker state):

- **identity**: the ``agent`` field must be the agent named by the key it came on (``dps/<site>/meas/<agent>``):
  a process may not speak for another agent (reason ``agent_mismatch``);
- **size**: at most ``max_detections`` detections (reason ``too_many_detections``);
- **rate**: a token bucket per agent, ``rate_hz`` sustained with bursts of ``burst`` messages (reason
  ``rate_limited``): one sender cannot fill the inbox, starve the others or flood the track table.

Refusals are counted per agent and reason (:meth:`Admission.summary`, in the server status ``extra["admission"]``).
The number of agents tracked is bounded (later ones share one bucket), so junk agent ids cannot grow memory.
"""

from __future__ import annotations

import math
from collections import Counter

from pydantic import BaseModel, ConfigDict, Field

from common.fair_queue import OTHER as _OTHER, FairQueue


class AdmissionConfig(BaseModel):
    """Per-agent bounds at the fusion server's door."""

    model_config = ConfigDict(extra="forbid")

    max_detections: int = Field(64, ge=1, le=256, description="detections per measurement, at most")
    rate_hz: float = Field(40.0, gt=0, description="sustained measurements per second per agent")
    burst: int = Field(80, ge=1, description="measurements an agent may send at once above its rate")
    per_agent: dict[str, tuple[float, int]] = Field(
        default_factory=dict, description="agent id -> (rate_hz, burst) overriding the defaults")
    max_agents: int = Field(256, ge=1, description="agents with their own bucket (the others share one)")




class Admission:
    """Token buckets and refusal counters, owned by the subscriber thread(s) (a lock in the caller if several)."""

    def __init__(self, cfg: AdmissionConfig | None = None):
        self.cfg = cfg or AdmissionConfig()
        self._buckets: dict[str, list[float]] = {}  # agent -> [tokens, last time]
        self.refused: Counter = Counter()  # (agent, reason) -> count

    def check(self, key_agent: str, msg, now_s: float) -> str | None:
        """None when ``msg`` (a Measurement that arrived on ``key_agent``'s key at monotonic ``now_s``) may
        enter, else the reason it is refused (counted)."""
        agent = getattr(msg, "agent", None)
        if agent != key_agent:
            return self._refuse(key_agent, "agent_mismatch")
        dets = getattr(msg, "detections", None)
        if isinstance(dets, list) and len(dets) > self.cfg.max_detections:
            return self._refuse(key_agent, "too_many_detections")
        name = key_agent if key_agent in self._buckets or len(self._buckets) < self.cfg.max_agents else _OTHER
        rate, burst = self.cfg.per_agent.get(name, (self.cfg.rate_hz, self.cfg.burst))
        b = self._buckets.get(name)
        if b is None:
            b = self._buckets[name] = [float(burst), now_s]
        if math.isfinite(now_s) and now_s > b[1]:
            b[0] = min(float(burst), b[0] + (now_s - b[1]) * rate)  # refill
            b[1] = now_s
        if b[0] < 1.0:
            return self._refuse(name, "rate_limited")
        b[0] -= 1.0
        return None

    def _refuse(self, agent: str, reason: str) -> str:
        if len({a for a, _ in self.refused}) >= self.cfg.max_agents and (agent, reason) not in self.refused:
            agent = _OTHER
        self.refused[(agent, reason)] += 1
        return reason

    def summary(self) -> dict[str, dict[str, int]]:
        """``{agent: {reason: count}}`` of the refusals so far."""
        out: dict[str, dict[str, int]] = {}
        for (agent, reason), n in self.refused.items():
            out.setdefault(agent, {})[reason] = n
        return out


class FairInbox(FairQueue):
    """The owner thread's inbox, one bounded FIFO per agent, drained round-robin (:class:`common.fair_queue.FairQueue`):
    a flood from one agent (even one the rate limit lets through) waits behind itself, never in front of the others'
    measurements."""

    def __init__(self, per_agent_max: int = 2000, max_agents: int = 256):
        super().__init__(per_sender_max=per_agent_max, max_senders=max_agents)

    def get_batch(self, max_n: int, timeout_s: float, per_agent: int | None = None) -> list:
        """Up to ``max_n`` measurements, one from each agent in turn, at most ``per_agent`` of one agent."""
        return super().get_batch(max_n, timeout_s, per_sender=per_agent)
