"""The monitor's event history on disk (issue 22 item 4): every timeline event (the fusion server's, the agents',
and the robot commands with their outcome) in one SQLite file, so a reloaded page or a restarted monitor still
shows what happened; queried by kind and time; each event linked to the recording that covers its time.

``EventHistory`` is used from the monitor's asyncio loop thread only (one connection, short statements, WAL
journal). The table is bounded (``max_rows``: the oldest rows go first). ``RecordingIndex`` finds the MCAP file of
``dps record`` (``<prefix>-<UTC yyyymmdd-HHMMSS>-<n>.mcap``) that was being written at a time.
"""

from __future__ import annotations

import calendar
import json
import logging
import math
import re
import sqlite3
import time
from pathlib import Path
from typing import Any

log = logging.getLogger("dps.monitor")

SCHEMA_VERSION = 1
_COLUMNS = ("seq", "t", "kind", "track_id", "text", "source", "attrs")


class EventHistory:
    """Events in SQLite: ``add(event)``, ``query(kind, since, until, limit)``, ``kinds()``, ``last(n)``."""

    def __init__(self, path: str | Path, max_rows: int = 200_000):
        self.path = Path(path)
        self.max_rows = int(max_rows)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        version = self.db.execute("PRAGMA user_version").fetchone()[0]
        if version not in (0, SCHEMA_VERSION):
            raise ValueError(f"{self.path}: event history of schema version {version}, this monitor reads "
                             f"{SCHEMA_VERSION}: move it away to start a new one")
        self.db.execute("CREATE TABLE IF NOT EXISTS events (id INTEGER PRIMARY KEY, seq INTEGER, t REAL NOT NULL, "
                        "kind TEXT NOT NULL, track_id INTEGER, text TEXT, source TEXT, attrs TEXT)")
        self.db.execute("CREATE INDEX IF NOT EXISTS events_t ON events (t)")
        self.db.execute("CREATE INDEX IF NOT EXISTS events_kind_t ON events (kind, t)")
        self.db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        self._added = 0
        self.errors = 0

    def add(self, ev: dict) -> None:
        """Store one timeline event (the monitor's view of it: seq, t, kind, track_id, text, source, attrs)."""
        try:
            t = float(ev.get("t"))
            if not math.isfinite(t):
                return
            tid = ev.get("track_id")
            self.db.execute("INSERT INTO events (seq, t, kind, track_id, text, source, attrs) VALUES (?,?,?,?,?,?,?)",
                            (int(ev.get("seq") or 0), t, str(ev.get("kind", ""))[:64],
                             int(tid) if isinstance(tid, (int, float)) and math.isfinite(tid) else None,
                             str(ev.get("text", ""))[:2000], str(ev.get("source", ""))[:128],
                             json.dumps(ev.get("attrs") or {}, default=str)[:20_000]))
            self._added += 1
            if self._added % 1000 == 0:
                self._trim()
        except (sqlite3.Error, TypeError, ValueError) as e:  # the disk full or locked: the live page goes on
            self.errors += 1
            if self.errors in (1, 10, 100) or self.errors % 1000 == 0:
                log.warning("event history %s: %s (%d events not stored)", self.path, e, self.errors)

    def _trim(self) -> None:
        n = self.db.execute("SELECT COUNT(*) FROM events").fetchone()[0]
        if n > self.max_rows:
            self.db.execute("DELETE FROM events WHERE id IN (SELECT id FROM events ORDER BY id LIMIT ?)",
                            (n - self.max_rows,))

    @staticmethod
    def _row(r: tuple) -> dict:
        ev = dict(zip(("id", *_COLUMNS), r))
        try:
            ev["attrs"] = json.loads(ev["attrs"] or "{}")
        except ValueError:
            ev["attrs"] = {}
        return ev

    def query(self, kind: str | None = None, since: float | None = None, until: float | None = None,
              limit: int = 100) -> list[dict]:
        """The newest ``limit`` events matching, oldest first."""
        where, args = [], []
        if kind:
            where.append("kind = ?")
            args.append(kind)
        if since is not None:
            where.append("t >= ?")
            args.append(float(since))
        if until is not None:
            where.append("t <= ?")
            args.append(float(until))
        sql = ("SELECT id, " + ", ".join(_COLUMNS) + " FROM events" + (" WHERE " + " AND ".join(where) if where else "")
               + " ORDER BY t DESC, id DESC LIMIT ?")
        rows = self.db.execute(sql, (*args, max(1, min(int(limit), 5000)))).fetchall()
        return [self._row(r) for r in reversed(rows)]

    def last(self, n: int) -> list[dict]:
        return self.query(limit=n)

    def kinds(self) -> list[str]:
        return [r[0] for r in self.db.execute("SELECT DISTINCT kind FROM events ORDER BY kind").fetchall()]

    def close(self) -> None:
        try:
            self.db.close()
        except sqlite3.Error:
            pass


_MCAP_NAME = re.compile(r"^(?P<prefix>.+)-(?P<stamp>\d{8}-\d{6})-(?P<n>\d{4,})\.mcap$")


class RecordingIndex:
    """The MCAP files of ``dps record`` in ``directory``: which one covers time ``t`` (UNIX s).

    A file covers from the UTC time in its name to its last write (its modification time, so the file being
    written covers up to its last write). ``find(t)`` -> ``{"file": name, "offset_s": t - start}`` or None. The
    listing is re-read every ``rescan_s``, and after a miss when it is older than 1 s."""

    def __init__(self, directory: str | Path, rescan_s: float = 5.0):
        self.directory = Path(directory)
        self.rescan_s = rescan_s
        self._files: list[tuple[float, float, str]] = []  # (start, end, name), by start
        self._scanned = -1e18

    def files(self, max_age_s: float | None = None) -> list[tuple[float, float, str]]:
        now = time.monotonic()
        if now - self._scanned >= (self.rescan_s if max_age_s is None else max_age_s):
            self._scanned = now
            out = []
            try:
                entries = list(self.directory.iterdir())
            except OSError:
                entries = []
            for p in entries:
                m = _MCAP_NAME.match(p.name)
                if not m or not p.is_file():
                    continue
                try:
                    start = float(calendar.timegm(time.strptime(m.group("stamp"), "%Y%m%d-%H%M%S")))
                    end = p.stat().st_mtime
                except (ValueError, OSError):
                    continue
                out.append((start, max(start, end), p.name))
            self._files = sorted(out)
        return self._files

    def find(self, t: float, slack_s: float = 1.0) -> dict | None:
        for attempt in (0, 1):  # a miss looks again at a listing older than 1 s (a file grew or appeared)
            for start, end, name in reversed(self.files(None if attempt == 0 else 1.0)):
                if start - slack_s <= t <= end + slack_s:
                    return {"file": name, "offset_s": round(max(0.0, t - start), 1)}
        return None

    def path_of(self, name: str) -> Path | None:
        """The file called ``name`` if it is one of the recordings (never a path outside the directory)."""
        for _, _, n in self.files():
            if n == name:
                return self.directory / n
        return None


def with_recordings(events: list[dict], index: RecordingIndex | None) -> list[dict]:
    """Each event with ``recording`` (file and offset) when a recording covers its time."""
    if index is None:
        return events
    out = []
    for ev in events:
        rec = index.find(float(ev["t"]))
        out.append({**ev, "recording": rec} if rec else ev)
    return out


def history_kinds_and_items(history: EventHistory, index: RecordingIndex | None, kind: Any, since: Any, until: Any,
                            limit: Any) -> dict[str, Any]:
    """The answer of ``GET /api/events`` (arguments already validated)."""
    items = with_recordings(history.query(kind or None, since, until, limit), index)
    return {"items": items, "kinds": history.kinds()}
