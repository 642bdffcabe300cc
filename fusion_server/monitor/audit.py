"""The audit log of robot commands: who, when, what, and the result, as JSON Lines on disk, the recent ones
kept in memory for the operators' page (``GET /api/audit``).

One line per fact, appended and flushed at once::

    {"t": 1766380000.1, "time": "2026-12-22T05:06:40.100Z", "operator": "alice", "role": "operator",
     "via": "password", "client": "127.0.0.1", "action": "goto_point", "args": {"x_m": 2.0, "y_m": 1.0},
     "request_id": "9f..", "result": "sent"}

``result`` is ``sent`` (published to the robot), ``refused`` (by the monitor: ``refused`` says why, e.g. "not
logged in", "viewer", "csrf", "bad arguments: ..."), or the robot's outcome reported by its replies (``done``,
``failed``, ``refused`` with the robot's ``detail``) in a later line with the same ``request_id``.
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
    def __init__(self, path: str | Path | None, keep: int = 500) -> None:
        self.path = Path(path) if path else None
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

    def last(self, n: int) -> list[dict]:
        return list(self.recent)[-n:]
