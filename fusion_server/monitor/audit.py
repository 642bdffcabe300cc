"""The audit log of robot commands: who, when, what, and the result, as JSON Lines on disk, the recent ones
kept in memory for the operators' page (``GET /api/audit``).

One line per fact, appended and flushed at once::

    {"t": 1766380000.1, "time": "2026-12-22T05:06:40.100Z", "operator": "alice", "role": "operator",
     "via": "password", "client": "127.0.0.1", "action": "goto_point", "args": {"x_m": 2.0, "y_m": 1.0},
     "request_id": "9f..", "result": "sent"}

``result`` is ``sent`` (published to the robot), ``refused`` (by the monitor: ``refused`` says why, e.g. "not
logged in", "viewer", "csrf", "bad arguments: ..."), or the robot's outcome reported by its replies (``done``,
``failed``, ``refused`` with the robot's ``detail``) in a later line with the same ``request_id``.

Refusals cost an anonymous sender nothing, so their lines are budgeted (a burst of ``refusal_burst``, then
``refusal_rate_hz``): beyond it they are counted, and the next refusal line written says how many were left
out (``suppressed_before``). Commands that were sent are always written.
"""

from __future__ import annotations

import json
import logging
import time
from collections import deque
from pathlib import Path
from typing import Any

log = logging.getLogger("dps.monitor")


def iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int((t % 1) * 1000):03d}Z"


class AuditLog:
    def __init__(self, path: str | Path | None, keep: int = 500, refusal_burst: float = 60.0,
                 refusal_rate_hz: float = 1.0) -> None:
        self.path = Path(path) if path else None
        self.refusal_burst = refusal_burst
        self.refusal_rate_hz = refusal_rate_hz
        self._tokens = refusal_burst
        self._tokens_t = time.monotonic()
        self.suppressed = 0  # refusal lines left out since the last one written
        self.suppressed_total = 0
        self.recent: deque[dict] = deque(maxlen=keep)
        self.write_errors = 0
        if self.path is not None and self.path.exists():
            try:  # the page shows the last ones from before a restart too
                with open(self.path, encoding="utf-8", errors="replace") as fh:
                    for line in deque(fh, maxlen=keep):
                        try:
                            rec = json.loads(line)
                        except ValueError:
                            continue
                        if isinstance(rec, dict):
                            self.recent.append(rec)
            except OSError as e:
                log.error("audit log %s: %s", self.path, e)

    def append(self, record: dict[str, Any]) -> dict:
        rec = {"t": record.get("t", time.time()), **record}
        rec["time"] = iso(float(rec["t"]))
        self.recent.append(rec)
        if self.path is not None:
            try:
                with open(self.path, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps(rec, default=str) + "\n")
            except OSError as e:
                self.write_errors += 1
                log.error("audit log %s: %s", self.path, e)
        return rec

    def refused(self, record: dict[str, Any]) -> dict | None:
        """Append a refusal within the budget; None when it was only counted."""
        now = time.monotonic()
        self._tokens = min(self.refusal_burst, self._tokens + (now - self._tokens_t) * self.refusal_rate_hz)
        self._tokens_t = now
        if self._tokens < 1.0:
            self.suppressed += 1
            self.suppressed_total += 1
            return None
        self._tokens -= 1.0
        if self.suppressed:
            record = dict(record, suppressed_before=self.suppressed)
            self.suppressed = 0
        return self.append(record)

    def last(self, n: int) -> list[dict]:
        return list(self.recent)[-n:]
