"""One bounded FIFO per sender, drained round-robin (issue 20): a flood from one sender waits behind itself, never
in front of the others.

Used twice: by :meth:`common.node.Node.subscribe` (``fair_per_key``) for the raw payloads of a subscription, so the
decoding of one sender's junk cannot delay another sender's messages, and by the fusion server's owner inbox for
decoded measurements.
"""

from __future__ import annotations

import threading
from collections import deque

#: the queue shared by every sender beyond ``max_senders`` (junk sender names cannot grow memory)
OTHER = "(other)"


class FairQueue:
    """``put(sender, item, size=1)`` from producer threads: False when that sender's queue holds ``per_sender_max``
    items or the whole queue ``max_size`` units (e.g. bytes; the item is refused, the queued ones kept: they are
    older but already waiting their turn, and the sender's newest data wins its next turns anyway).
    ``get_batch(max_n, timeout_s)`` from the consumer: up to ``max_n`` items, one from each non-empty sender in turn
    (arrival order within a sender), or [] after ``timeout_s``.
    """

    def __init__(self, per_sender_max: int = 2000, max_senders: int = 256, max_size: float = float("inf")):
        self.per_sender_max = int(per_sender_max)
        self.max_senders = int(max_senders)
        self.max_size = max_size
        self._queues: dict[str, deque] = {}
        self._order: deque = deque()  # senders with something queued, in round-robin order
        self._n = 0
        self._size = 0.0
        self._cv = threading.Condition()

    def put(self, sender: str, item, size: float = 1.0) -> bool:
        with self._cv:
            if self._size + size > self.max_size:
                return False
            q = self._queues.get(sender)
            if q is None:
                if len(self._queues) >= self.max_senders:
                    sender = OTHER
                    q = self._queues.get(sender)
                if q is None:
                    q = self._queues[sender] = deque()
            if len(q) >= self.per_sender_max:
                return False
            if not q:
                self._order.append(sender)
            q.append((size, item))
            self._n += 1
            self._size += size
            self._cv.notify()
            return True

    def get_batch(self, max_n: int, timeout_s: float, per_sender: int | None = None) -> list:
        """Up to ``max_n`` items, one from each sender in turn, at most ``per_sender`` of one sender (default: no cap
        beyond ``max_n``; a small cap means more batches, and with late data more re-runs: measured slower)."""
        with self._cv:
            if not self._n and not self._cv.wait_for(lambda: self._n > 0, timeout_s):
                return []
            out: list = []
            taken: dict[str, int] = {}
            active, capped = self._order, []
            cap = max_n if per_sender is None else per_sender
            while active and len(out) < max_n:
                sender = active.popleft()
                q = self._queues[sender]
                size, item = q.popleft()
                self._size -= size
                out.append(item)
                taken[sender] = taken.get(sender, 0) + 1
                if not q:
                    del self._queues[sender]  # (bounded: only senders with something queued keep an entry)
                elif taken[sender] >= cap:
                    capped.append(sender)  # its turn again in the next batch
                else:
                    active.append(sender)
            active.extend(capped)
            self._n -= len(out)
            return out

    def qsize(self) -> int:
        return self._n
