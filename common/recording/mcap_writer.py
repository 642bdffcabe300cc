"""The MCAP recorder: DPS messages in, rolling MCAP files out (official ``mcap`` package, zstd chunks).

One MCAP channel per bus key (the topic is the Zenoh key, ``dps/<site>/meas/cam1``), message encoding
``json`` (the message's JSON Lines form: the same fields as on the bus, bytes base64), schema ``dps.<Type>``
(:mod:`common.recording.schemas`), channel metadata ``dps.type``. Each message carries

- ``log_time``: when it reached the recorder (UNIX ns, the recorder's clock);
- ``publish_time``: the message's own time field ``t`` (UNIX ns; capture time for measurements).

Derived channels (metadata ``dps.derived_from`` = the raw topic; ``dps play`` skips them): tracks as
``foxglove.SceneUpdate`` on ``<key>/scene``, images as ``foxglove.CompressedImage`` on ``<key>/compressed``.

Bounded: messages are encoded on the caller's thread and queued up to ``queue_max_bytes``; beyond that they are
dropped and counted (``dropped_queue_full``), never buffered without limit. One writer thread owns the files:
a file is finished (summary and index written) and a new one started when it reaches ``split_bytes`` or
``split_s``; after each roll the oldest files of this recorder's pattern are deleted while more than
``keep_files`` remain or their total exceeds ``retention_bytes``.
"""

from __future__ import annotations

import json
import logging
import queue
import re
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from common.codec import to_dict
from common.recording import schemas as S

log = logging.getLogger("dps.record")

PROFILE = ""  # no ROS profile: self-described JSON channels
LIBRARY = "dps"
SCENE_SUFFIX = "/scene"
IMAGE_SUFFIX = "/compressed"


@dataclass(frozen=True)
class _Item:
    topic: str
    type_name: str  # DPS type, or a Foxglove schema name for a derived channel
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    derived_from: str = ""


_STOP = object()


def _publish_ns(msg: Any, fallback_ns: int) -> int:
    t = getattr(msg, "t", None)
    if isinstance(t, (int, float)) and t == t and 0 <= t < 1e11:
        return int(round(t * 1e9))
    return fallback_ns


class McapRecorder:
    """Write DPS messages to MCAP files in ``out_dir`` from any thread (see the module docstring).

    ``name``: a fixed file name (no rolling: ``split_*`` must be unset); else files are
    ``<prefix>-<UTC yyyymmdd-HHMMSS>-<n>.mcap``. ``derived``: also write the Foxglove views.
    """

    def __init__(self, out_dir: str | Path, *, prefix: str = "dps", name: str | None = None,
                 split_bytes: int | None = None, split_s: float | None = None,
                 retention_bytes: int | None = None, keep_files: int | None = None,
                 queue_max_bytes: int = 64 * 1024 * 1024, chunk_bytes: int = 1024 * 1024,
                 derived: bool = True, metadata: dict[str, str] | None = None):
        if name is not None and (split_bytes or split_s):
            raise ValueError("a fixed file name cannot roll: drop split_bytes/split_s or the name")
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", prefix):
            raise ValueError(f"prefix '{prefix}' may only hold letters, digits, '_', '.' and '-'")
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.prefix, self.name = prefix, name
        self.split_bytes, self.split_s = split_bytes, split_s
        self.retention_bytes, self.keep_files = retention_bytes, keep_files
        self.chunk_bytes = min(chunk_bytes, max(16 * 1024, (split_bytes or chunk_bytes) // 8))
        self.derived = derived
        self.metadata = dict(metadata or {})
        self.queue_max_bytes = queue_max_bytes
        self.counts: Counter[str] = Counter()  # per topic messages written, and the drop/failure counters
        self.files: list[Path] = []  # every file this recorder started (deleted ones included)
        self.deleted: list[Path] = []
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._queued_bytes = 0
        self._closed = False
        self._lock = threading.Lock()
        self._fh: BinaryIO | None = None
        self._writer: Writer | None = None
        self._file_t0 = 0.0
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._seq = 0
        self._n_file = 0
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    # -- any thread ----------------------------------------------------------------------------------
    def put(self, key: str, msg: Any, log_time_ns: int | None = None) -> bool:
        """Queue one message received on bus key ``key`` (arrival ``log_time_ns``, default now). False when
        the queue is full (counted as ``dropped_queue_full``) or the recorder is closed."""
        log_ns = time.time_ns() if log_time_ns is None else int(log_time_ns)
        pub_ns = _publish_ns(msg, log_ns)
        type_name = type(msg).TYPE
        try:
            d = to_dict(msg, json_mode=True)
            items = [_Item(key, type_name, json.dumps(d, separators=(",", ":"), allow_nan=False).encode(),
                           log_ns, pub_ns)]
            if self.derived and type_name == "Track":
                items.append(_Item(key + SCENE_SUFFIX, S.FOXGLOVE_SCENE_UPDATE,
                                   json.dumps(S.track_view(msg), separators=(",", ":")).encode(), log_ns, pub_ns, key))
            elif self.derived and type_name == "Image":
                items.append(_Item(key + IMAGE_SUFFIX, S.FOXGLOVE_COMPRESSED_IMAGE,
                                   json.dumps(S.image_view(msg), separators=(",", ":")).encode(), log_ns, pub_ns, key))
        except (TypeError, ValueError) as e:  # a message that cannot be JSON (non-finite attrs): counted
            with self._lock:
                self.counts["unencodable"] += 1
            log.warning("message on %s not recorded: %s", key, e)
            return False
        size = sum(len(i.data) for i in items)
        with self._lock:
            if self._closed or self._queued_bytes + size > self.queue_max_bytes:
                self.counts["dropped_queue_full" if not self._closed else "dropped_closed"] += 1
                return False
            self._queued_bytes += size
        for i in items:
            self._q.put(i)
        return True

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what is queued, finish the current file (its summary and index) and stop the writer thread."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._q.put(_STOP)
        self._thread.join(timeout_s)

    def stats(self) -> dict[str, Any]:
        """Counters for a status message: messages per topic, drops, files, queued bytes."""
        with self._lock:
            return {"written": sum(v for k, v in self.counts.items() if k.startswith("topic:")),
                    "dropped_queue_full": self.counts["dropped_queue_full"], "unencodable": self.counts["unencodable"],
                    "write_errors": self.counts["write_errors"], "files": len(self.files),
                    "deleted_files": len(self.deleted), "queued_bytes": self._queued_bytes,
                    "current_file": str(self.files[-1]) if self.files else ""}

    # -- writer thread ---------------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is _STOP:
                break
            with self._lock:
                self._queued_bytes -= len(item.data)
            try:
                self._write(item)
            except Exception as e:  # a full disk must not kill the process: count and go on
                with self._lock:
                    self.counts["write_errors"] += 1
                log.error("mcap write failed (%s: %s)", type(e).__name__, e)
        try:
            self._finish()
        except Exception as e:
            log.error("mcap finish failed (%s: %s)", type(e).__name__, e)

    def _write(self, it: _Item) -> None:
        now = time.time()
        if self._writer is not None and self._should_roll(now):
            self._finish()
        if self._writer is None:
            self._open(now)
            self._apply_retention()  # (the new file counts: at most keep_files with it)
        assert self._writer is not None
        ch = self._channels.get(it.topic)
        if ch is None:
            ch = self._channel(it)
        self._seq += 1
        self._writer.add_message(channel_id=ch, log_time=it.log_time_ns, data=it.data,
                                 publish_time=it.publish_time_ns, sequence=self._seq)
        with self._lock:
            self.counts["topic:" + it.topic] += 1

    def _should_roll(self, now: float) -> bool:
        if self.split_s is not None and now - self._file_t0 >= self.split_s:
            return True
        return self.split_bytes is not None and self._fh is not None and self._fh.tell() >= self.split_bytes

    def _channel(self, it: _Item) -> int:
        assert self._writer is not None
        schema_name = it.type_name if it.derived_from else S.schema_name(it.type_name)
        sid = self._schemas.get(schema_name)
        if sid is None:
            schema = S.FOXGLOVE_SCHEMAS[it.type_name] if it.derived_from else S.MESSAGE_SCHEMAS[it.type_name]
            sid = self._writer.register_schema(name=schema_name, encoding=SchemaEncoding.JSONSchema,
                                               data=S.schema_bytes(schema))
            self._schemas[schema_name] = sid
        meta = {"dps.derived_from": it.derived_from} if it.derived_from else {"dps.type": it.type_name}
        ch = self._writer.register_channel(topic=it.topic, message_encoding=MessageEncoding.JSON, schema_id=sid,
                                           metadata=meta)
        self._channels[it.topic] = ch
        return ch

    def _next_path(self, now: float) -> Path:
        if self.name is not None:
            return self.out_dir / self.name
        self._n_file += 1
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(now))
        return self.out_dir / f"{self.prefix}-{stamp}-{self._n_file:04d}.mcap"

    def _open(self, now: float) -> None:
        path = self._next_path(now)
        self._fh = open(path, "wb")
        self._writer = Writer(self._fh, chunk_size=self.chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        if self.metadata:
            self._writer.add_metadata("dps", {k: str(v) for k, v in self.metadata.items()})
        self._file_t0 = now
        self._channels.clear()
        self._schemas.clear()
        with self._lock:
            self.files.append(path)
        log.info("recording to %s", path)

    def _finish(self) -> None:
        if self._writer is None:
            return
        with self._lock:
            counts = {k[len("topic:"):]: v for k, v in self.counts.items() if k.startswith("topic:")}
            drops = {k: v for k, v in self.counts.items() if not k.startswith("topic:") and v}
        self._writer.add_metadata("dps.recorder", {"counts_total": json.dumps(counts, sort_keys=True),
                                                   "dropped": json.dumps(drops, sort_keys=True),
                                                   **{k: v if isinstance(v, str) else json.dumps(v, sort_keys=True)
                                                      for k, v in self.extra_metadata().items()}})
        self._writer.finish()
        assert self._fh is not None
        self._fh.close()
        self._writer = None
        self._fh = None

    def extra_metadata(self) -> dict[str, Any]:
        """More key/values for the ``dps.recorder`` metadata record at the end of each file (override or
        replace, e.g. with the node's rejected-by-reason counters)."""
        return {}

    def _apply_retention(self) -> None:
        if self.name is not None or (self.retention_bytes is None and self.keep_files is None):
            return
        pattern = re.compile(rf"^{re.escape(self.prefix)}-\d{{8}}-\d{{6}}-\d{{4,}}\.mcap$")
        files = sorted((p for p in self.out_dir.iterdir() if pattern.match(p.name)), key=lambda p: p.name)
        current = self.files[-1] if self._writer is not None and self.files else None
        old = [p for p in files if p != current]

        def total() -> int:
            return sum(p.stat().st_size for p in old) + (current.stat().st_size if current else 0)

        while old and ((self.keep_files is not None and len(old) + (current is not None) > self.keep_files)
                       or (self.retention_bytes is not None and total() > self.retention_bytes)):
            victim = old.pop(0)
            try:
                victim.unlink()
                with self._lock:
                    self.deleted.append(victim)
                log.info("retention: deleted %s", victim)
            except OSError as e:
                log.warning("retention: cannot delete %s (%s)", victim, e)
                break
