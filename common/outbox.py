"""The outage buffer of one process (issue 22): what it measured while its link was down, sent when it returns.

While the link is up every measurement is published at once and also remembered for ``tail_s`` (the *tail*):
a cut cable goes unnoticed for up to the bus lease, and whatever was published meanwhile may have died with
the link. When the link goes down the tail joins the buffer (the fusion server drops a measurement it already
has as a duplicate), and every new measurement is kept, up to ``max_messages`` (the oldest are dropped first,
counted as ``overflow``). Images and audio chunks are newest-only: one per key is kept, the one it replaces is
counted as ``replaced``.

When the link returns, :meth:`Outbox.take` hands back, oldest first (by capture time ``t``), what is still
inside the fusion server's out-of-sequence window (``window_s``: older measurements would be refused as too
late) and counts the rest as ``expired``. One owner (the Node) calls every method under its own lock.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field

#: message kinds the outbox knows: measurements are kept in order, the others newest-only per key
MEASUREMENT, LATEST = "measurement", "latest"


class OutboxConfig(BaseModel):
    """What a process keeps while its link to the bus is down."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(True, description="keep measurements during an outage (false: they are dropped, counted)")
    window_s: float = Field(
        3.0, gt=0, le=3600, description="the fusion server's out-of-sequence window, s (its tracker.window_s, same "
        "default): a measurement older than this when the link returns is counted as expired, not sent")
    max_messages: int = Field(2000, ge=1, le=1_000_000, description="measurements kept during an outage, at most")
    max_bytes: int = Field(32 * 1024 * 1024, ge=1024, description="bytes of measurements kept, at most")


@dataclass
class _Item:
    key: str
    t: float  # capture time (bus clock, s)
    payload: bytes
    sent_at: float  # monotonic s of the first publication (tail), or of the hold
    unconfirmed: bool = False  # published once before the outage was noticed (it may have arrived)


class Outbox:
    """Bounded buffer of encoded messages for one process (see the module docstring)."""

    def __init__(self, cfg: OutboxConfig, tail_s: float):
        self.cfg = cfg
        self.tail_s = float(tail_s)
        self._tail: deque[_Item] = deque()
        self._held: deque[_Item] = deque()
        self._held_bytes = 0
        self._latest: dict[str, _Item] = {}
        self.counts: Counter[str] = Counter()

    # -- link up ---------------------------------------------------------------------------------------------
    def sent(self, key: str, t: float, payload: bytes, now_mono: float) -> None:
        """A measurement was just published with the link up: remember it for ``tail_s``."""
        if not self.cfg.enabled:
            return
        self._tail.append(_Item(key, t, payload, now_mono))
        self._prune_tail(now_mono)

    def _prune_tail(self, now_mono: float) -> None:
        while self._tail and (now_mono - self._tail[0].sent_at > self.tail_s or len(self._tail) > self.cfg.max_messages):
            self._tail.popleft()

    # -- link down -------------------------------------------------------------------------------------------
    def link_down(self, now_mono: float) -> int:
        """The link was noticed down: the measurements of the last ``tail_s`` may be lost, keep them to send
        again. Returns how many."""
        self._prune_tail(now_mono)
        n = len(self._tail)
        tail, self._tail = list(self._tail), deque()
        for it in tail:
            it.unconfirmed = True
            self._keep(it)
        self.counts["unconfirmed"] += n
        return n

    def hold(self, kind: str, key: str, t: float, payload: bytes, now_mono: float) -> None:
        """Keep a message published while the link is down."""
        it = _Item(key, t, payload, now_mono)
        if kind == LATEST:
            if key in self._latest:
                self.counts["replaced"] += 1
            self._latest[key] = it
            return
        if not self.cfg.enabled:
            self.counts["dropped"] += 1
            return
        self.counts["held"] += 1
        self._keep(it)

    def _keep(self, it: _Item) -> None:
        self._held.append(it)
        self._held_bytes += len(it.payload)
        while len(self._held) > self.cfg.max_messages or self._held_bytes > self.cfg.max_bytes:
            old = self._held.popleft()
            self._held_bytes -= len(old.payload)
            self.counts["overflow"] += 1

    # -- link back -------------------------------------------------------------------------------------------
    def take(self, now_t: float) -> list[tuple[str, bytes]]:
        """The link is back: ``(key, payload)`` of the kept messages still inside the window at bus time
        ``now_t``, oldest capture time first (measurements, then the newest image/audio of each key); the
        older ones are counted as ``expired`` (measurements published during the known outage: never sent),
        ``unconfirmed_expired`` (published before the outage was noticed: they may have arrived) or ``stale``
        (images, audio). Empties the buffer."""
        horizon = now_t - self.cfg.window_s
        keep = sorted((it for it in self._held if it.t >= horizon), key=lambda it: it.t)  # stable: seq order kept
        old = [it for it in self._held if it.t < horizon]
        self.counts["unconfirmed_expired"] += sum(it.unconfirmed for it in old)
        self.counts["expired"] += sum(not it.unconfirmed for it in old)
        latest = [it for it in self._latest.values() if it.t >= horizon]
        self.counts["stale"] += len(self._latest) - len(latest)
        self._held.clear()
        self._held_bytes = 0
        self._latest.clear()
        self.counts["sent"] += len(keep)
        self.counts["sent_latest"] += len(latest)
        return [(it.key, it.payload) for it in keep] + [(it.key, it.payload) for it in latest]

    def __len__(self) -> int:
        return len(self._held) + len(self._latest)

    def summary(self) -> dict[str, int]:
        """Counters for the status: ``held``, ``unconfirmed``, ``sent``, ``expired``, ``unconfirmed_expired``,
        ``overflow``, ``replaced``, ``stale``, ``sent_latest``, ``dropped`` (all since start) and ``queued`` (in the
        buffer now)."""
        out = {k: int(self.counts.get(k, 0)) for k in
               ("held", "unconfirmed", "sent", "expired", "unconfirmed_expired", "overflow", "replaced", "stale",
                "sent_latest", "dropped")}
        out["queued"] = len(self)
        return out
