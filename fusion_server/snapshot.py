"""Snapshots of the fusion server's state on disk, so that a restarted server continues its tracks.

Two files per server, in ``snapshot_dir`` (default ``$DPS_STATE_DIR/fusion``, else
``$XDG_STATE_HOME/dps/fusion``, else ``~/.local/state/dps/fusion``), named ``<site>.<agent_id>.*``:

- ``.snapshot``: written every ``snapshot_period_s`` (and once more on a clean stop). It holds the
  out-of-order window (:meth:`fusion_server.fuser.Fuser.export_state`: a base tracker state and the
  measurements after it), the track-id registry and the published-event bookkeeping.
  A restart re-runs those measurements from the base state, so the restored tracker state, its ids and its
  handling of late measurements are those of the server that died. Restored when younger than
  ``snapshot_max_age_s``; refused with one clear log line (and the server starts empty) when it is too
  old, of another site or server, of another motion model, of an unknown format or version, or corrupt
  (checksum, content).
- ``.ids``: the id high-water mark, a tiny JSON file. Ids are reserved in blocks of ``id_block``: the
  block's end is written (atomically, fsync) *before* the first id of the block is given, so a restarted
  server starts at or above every id given before, even without a snapshot, with a refused one or after
  kill -9. (Track ids stay small ints, as in ``common.messages.Track``; each restart skips at most one
  block.)

Both are written atomically: a temporary file in the same directory, fsync, ``os.replace``, fsync of the
directory; a killed server leaves the previous complete file.

Format of ``.snapshot`` (msgpack): ``{"format": "dps-fusion-snapshot", "version": 1, "site", "agent_id",
"motion", "t_written" (server clock, UNIX s), "crc32", "body"}``, ``body`` the msgpack of the content with
three extension types: 1 tuple, 2 frozenset, 3 ndarray (dtype, shape, little-endian bytes).
Bounded: at most ``snapshot_max_window_items`` measurements and ``snapshot_max_tracks`` tracks (beyond
them: :meth:`~fusion_server.fuser.Fuser.export_state`), and never more than ``snapshot_max_bytes`` (a larger
snapshot is not written, counted ``snapshot_too_big``; a larger file is not read).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import re
import threading
import time
import zlib
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from common.files import atomic_write, temporary_files
from common.messages import Detection, Measurement, Pose2D
from fusion_server.fuser import Fuser
from fusion_server.track_state import LostTrack, TrackerState, TrackMeta
from fusion_server.triangulation import Pending

log = logging.getLogger("dps.fusion.snapshot")

FORMAT = "dps-fusion-snapshot"
IDS_FORMAT = "dps-fusion-ids"
VERSION = 1
_EXT_TUPLE, _EXT_FROZENSET, _EXT_NDARRAY = 1, 2, 3
_DTYPES = {"<f8", "<i8", "|b1"}


class SnapshotError(Exception):
    """A snapshot file that is refused; ``reason`` is one word (counted), the message says why."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


def default_state_dir() -> Path:
    """``$DPS_STATE_DIR/fusion``, else ``$XDG_STATE_HOME/dps/fusion``, else ``~/.local/state/dps/fusion``."""
    base = os.environ.get("DPS_STATE_DIR")
    if base:
        return Path(base) / "fusion"
    xdg = os.environ.get("XDG_STATE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".local" / "state") / "dps" / "fusion"


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "_"


# ------------------------------------------------------------------------------------------- atomic files
write_atomic = atomic_write  # (common/files.py: the old or the new complete content, never half of one)


# ------------------------------------------------------------------------------------------ msgpack codec
def _default(obj: Any) -> Any:
    if isinstance(obj, tuple):
        return msgpack.ExtType(_EXT_TUPLE, _pack(list(obj)))
    if isinstance(obj, (frozenset, set)):
        return msgpack.ExtType(_EXT_FROZENSET, _pack(sorted(obj, key=repr)))
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
        a = a.astype(dt, copy=False)
        if dt.str not in _DTYPES:
            raise TypeError(f"array of dtype {a.dtype} in a snapshot")
        return msgpack.ExtType(_EXT_NDARRAY, _pack([dt.str, list(a.shape), a.tobytes()]))
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} in a snapshot")


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_default, use_bin_type=True, strict_types=True)


def _ext_hook(code: int, data: bytes) -> Any:
    v = _unpack(data)
    if code == _EXT_TUPLE:
        return tuple(v)
    if code == _EXT_FROZENSET:
        return frozenset(v)
    if code == _EXT_NDARRAY:
        dt, shape, raw = v
        if dt not in _DTYPES:
            raise ValueError(f"array dtype {dt!r}")
        return np.frombuffer(raw, dtype=np.dtype(dt)).reshape(shape).copy()
    raise ValueError(f"unknown extension type {code}")


def _unpack(data: bytes) -> Any:
    return msgpack.unpackb(data, ext_hook=_ext_hook, raw=False, strict_map_key=False)


# ---------------------------------------------------------------------------------- tracker state <-> map
_META_FIELDS = [f.name for f in dataclasses.fields(TrackMeta)]
_PENDING_FIELDS = [f.name for f in dataclasses.fields(Pending)]


def state_to_map(st: TrackerState) -> dict:
    """The persistent fields of a tracker state (the per-step outputs log/changed/deleted are left out)."""
    return {
        "t": st.t, "t_prev": st.t_prev, "X": st.X, "P": st.P,
        "meta": [{k: getattr(m, k) for k in _META_FIELDS} for m in st.meta],
        "Xm": st.Xm, "Pm": st.Pm, "mu": st.mu,
        "pool": [{k: getattr(p, k) for k in _PENDING_FIELDS} for p in st.pool],
        "site_opps": st.site_opps, "lost": [lt._asdict() for lt in st.lost],
    }


def _array(d: dict, name: str, shape: tuple) -> np.ndarray:
    a = d[name]
    if not isinstance(a, np.ndarray) or a.dtype != np.float64 or a.shape != shape or not np.isfinite(a).all():
        raise ValueError(f"state field {name!r}: expected finite float64 of shape {shape}")
    return a


def state_from_map(d: dict, motion: str) -> TrackerState:
    """Rebuild a :class:`TrackerState`, checking shapes (N tracks) and the model's arrays."""
    meta = [TrackMeta(**m) for m in d["meta"]]
    n = len(meta)
    st = TrackerState(t=float(d["t"]), t_prev=float(d["t_prev"]), X=_array(d, "X", (n, 4)),
                      P=_array(d, "P", (n, 4, 4)), meta=meta)
    if motion == "imm" and (n or d["mu"] is not None):
        r = d["mu"].shape[1] if isinstance(d["mu"], np.ndarray) and d["mu"].ndim == 2 else -1
        st.mu, st.Xm, st.Pm = _array(d, "mu", (n, r)), _array(d, "Xm", (n, r, 4)), _array(d, "Pm", (n, r, 4, 4))
    elif motion != "imm" and d["mu"] is not None:
        raise ValueError("IMM arrays in a constant-velocity state")
    st.pool = tuple(Pending(**p) for p in d["pool"])
    st.site_opps = tuple(float(t) for t in d["site_opps"])
    st.lost = tuple(LostTrack(**lt) for lt in d["lost"])
    for m in meta:
        if not isinstance(m.id, int) or isinstance(m.id, bool) or not isinstance(m.birth, tuple):
            raise ValueError(f"track meta {m.id!r}: bad id or birth")
    return st


_MEAS_FIELDS = [f.name for f in dataclasses.fields(Measurement)]
_DET_FIELDS = [f.name for f in dataclasses.fields(Detection)]
_POSE_FIELDS = [f.name for f in dataclasses.fields(Pose2D)]


def measurement_bytes(m: Measurement) -> bytes:
    """A window measurement, every field (arrays exact). Not the wire codec: its validation (SPD checks of every
    covariance) would make a restart re-validate thousands of detections that were validated on arrival; a
    restored measurement still goes through the fuser's own validation (``scan_from_measurement``)."""
    d = {k: getattr(m, k) for k in _MEAS_FIELDS}
    d["sensor"] = {k: getattr(m.sensor, k) for k in _POSE_FIELDS}
    dets = d["detections"] = [{k: getattr(x, k) for k in _DET_FIELDS} for x in m.detections]
    for x in dets:  # (plain float lists pack 5x faster than an array extension each)
        x["z"], x["R"] = np.asarray(x["z"], float).tolist(), np.asarray(x["R"], float).tolist()
    return _pack(d)


def measurement_from_bytes(b: bytes) -> Measurement:
    d = _unpack(b)
    d["sensor"] = Pose2D(**d["sensor"])
    dets = d["detections"] = [Detection(**x) for x in d["detections"]]
    for x in dets:
        x.z, x.R = np.array(x.z, dtype=float), np.array(x.R, dtype=float)
    return Measurement(**d)


def encode_snapshot(fuser: Fuser, *, site: str, agent_id: str, t_written: float, max_window_items: int,
                    max_tracks: int, wire_cache: dict | None = None) -> tuple[bytes, dict]:
    """The snapshot file's bytes and a summary (tracks, window items, dropped tracks). ``wire_cache``: window
    key -> bytes of its measurement (:func:`measurement_bytes`), kept between calls (a key names one
    measurement: duplicates are refused), so each measurement is encoded once however many snapshots hold it."""
    return encode_export(fuser.export_state(max_window_items, max_tracks), motion=fuser.cfg.motion, site=site,
                         agent_id=agent_id, t_written=t_written, wire_cache=wire_cache)


def encode_export(ex: dict, *, motion: str, site: str, agent_id: str, t_written: float,
                  wire_cache: dict | None = None) -> tuple[bytes, dict]:
    """:func:`encode_snapshot` of a :meth:`Fuser.export_state` (independent copies and read-only measurements:
    this may run on another thread than the fuser's owner)."""
    content = dict(ex)
    content["base_state"] = state_to_map(ex["base_state"])
    old = wire_cache if wire_cache is not None else {}
    new = {k: old[k] if k in old else measurement_bytes(m) for k, m in ex["items"]}
    if wire_cache is not None:
        wire_cache.clear()
        wire_cache.update(new)
    # (flat keys as plain lists: an extension type per tuple costs ~20 us; restore_state makes them tuples again)
    content["items"] = [[list(k), b] for k, b in new.items()]
    content["ids"] = [[list(b), i] for b, i in ex["ids"]]
    content["base_key"] = list(ex["base_key"])
    body = _pack(content)
    outer = {"format": FORMAT, "version": VERSION, "site": site, "agent_id": agent_id,
             "motion": motion, "t_written": float(t_written), "crc32": zlib.crc32(body), "body": body}
    data = msgpack.packb(outer, use_bin_type=True)
    return data, {"tracks": len(ex["live_ids"]), "window_items": len(ex["items"]),
                  "dropped_tracks": ex["dropped_tracks"], "bytes": len(data)}


def decode_snapshot(data: bytes, *, site: str, agent_id: str, motion: str, now: float,
                    max_age_s: float) -> tuple[dict, float]:
    """Check a snapshot file's bytes and decode its content for :meth:`Fuser.restore_state`.
    Returns ``(content, age_s)``; raises :class:`SnapshotError` with the reason it is refused."""
    try:
        outer = msgpack.unpackb(data, raw=False)
    except Exception as e:
        raise SnapshotError("foreign", f"not a DPS fusion snapshot (not msgpack: {type(e).__name__})") from None
    if not isinstance(outer, dict) or outer.get("format") != FORMAT:
        got = outer.get("format") if isinstance(outer, dict) else type(outer).__name__
        raise SnapshotError("foreign", f"not a DPS fusion snapshot (format {str(got)[:40]!r})")
    if outer.get("version") != VERSION:
        raise SnapshotError("version", f"unknown snapshot version {str(outer.get('version'))[:20]!r} "
                                       f"(this server reads version {VERSION})")
    if (outer.get("site"), outer.get("agent_id")) != (site, agent_id):
        raise SnapshotError("foreign", f"snapshot of site {outer.get('site')!r} server {outer.get('agent_id')!r}, "
                                       f"not of site {site!r} server {agent_id!r}")
    if outer.get("motion") != motion:
        raise SnapshotError("motion", f"snapshot of motion model {outer.get('motion')!r}, the tracker runs {motion!r}")
    body, t_w = outer.get("body"), outer.get("t_written")
    if not isinstance(body, bytes) or not isinstance(t_w, (int, float)) or not math.isfinite(t_w):
        raise SnapshotError("corrupt", "snapshot without body or write time")
    if zlib.crc32(body) != outer.get("crc32"):
        raise SnapshotError("corrupt", "snapshot checksum mismatch (damaged file)")
    age_s = now - float(t_w)
    if age_s > max_age_s:
        raise SnapshotError("too_old", f"snapshot is {age_s:.1f} s old (snapshot_max_age_s {max_age_s:g})")
    if age_s < -max_age_s:
        raise SnapshotError("too_old", f"snapshot written {-age_s:.1f} s in the future (clock jump?)")
    try:
        content = _unpack(body)
        content["base_state"] = state_from_map(content["base_state"], motion)
        content["items"] = [(tuple(k), measurement_from_bytes(b)) for k, b in content["items"]]
    except Exception as e:
        raise SnapshotError("corrupt", f"snapshot content unreadable ({type(e).__name__}: {str(e)[:120]})") from None
    return content, age_s


# ------------------------------------------------------------------------------------------- the owner
class Snapshots:
    """The fusion server's snapshot files: restore at start, periodic writes, id reservation.

    ``load`` and ``reserve_ids`` run on the owner thread; ``offer`` takes independent copies of the state on the
    owner thread and hands them to a writer thread that encodes and writes them (neither the encoding nor the
    fsync stalls the tracker)."""

    def __init__(self, directory: Path | str | None, *, site: str, agent_id: str, period_s: float = 1.0,
                 max_age_s: float = 30.0, max_window_items: int = 5000, max_tracks: int = 1000,
                 max_bytes: int = 64 * 1024 * 1024, id_block: int = 100):
        self.dir = Path(directory) if directory else default_state_dir()
        stem = f"{_safe(site)}.{_safe(agent_id)}"
        self.path = self.dir / f"{stem}.snapshot"
        self.ids_path = self.dir / f"{stem}.ids"
        self.site, self.agent_id = site, agent_id
        self.period_s, self.max_age_s = period_s, max_age_s
        self.max_window_items, self.max_tracks, self.max_bytes = max_window_items, max_tracks, max_bytes
        self.id_block = id_block
        self.status: dict = {"path": str(self.path), "restored": None, "refused": None, "writes": 0,
                             "errors": 0, "last_write_ms": None, "last_export_ms": None, "last_encode_ms": None,
                             "last_bytes": None,
                             "id_floor": None}
        self.counters: dict[str, int] = {}
        self._next_due = time.monotonic() + period_s
        self._lock = threading.Condition()
        self._pending: tuple | None = None  # (export, motion, t) for the writer thread
        self._stop = False
        self._thread: threading.Thread | None = None
        self._logged: set[str] = set()
        self._wire: dict = {}  # window key -> wire bytes of its measurement (encode_snapshot)

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    # -- ids ------------------------------------------------------------------------------------------
    def read_id_floor(self) -> int:
        """Ids below this may have been given by an earlier run (1 when there is no ``.ids`` file)."""
        try:
            raw = self.ids_path.read_bytes()
        except FileNotFoundError:
            return 1
        except OSError as e:
            log.error("track ids: cannot read %s (%s): ids restart at 1 and may repeat earlier ones", self.ids_path, e)
            self._count("ids_unreadable")
            return 1
        try:
            d = json.loads(raw[:4096])
            if d.get("format") != IDS_FORMAT or d.get("version") != VERSION:
                raise ValueError("format")
            floor = d["next_id"]
            if isinstance(floor, bool) or not isinstance(floor, int) or not 1 <= floor < 2**53:
                raise ValueError("next_id")
        except Exception as e:
            log.error("track ids: %s is not a DPS id file (%s): ids restart at 1 and may repeat earlier ones",
                      self.ids_path, type(e).__name__)
            self._count("ids_unreadable")
            return 1
        return floor

    def reserve_ids(self, next_id: int) -> int:
        """Persist ``next_id + id_block`` (the tracker then gives ids up to it); returns that limit. A write
        failure is logged and counted, and tracking goes on (the ids of this block may repeat after a restart)."""
        limit = int(next_id) + self.id_block
        data = json.dumps({"format": IDS_FORMAT, "version": VERSION, "site": self.site, "agent_id": self.agent_id,
                           "next_id": limit}).encode()
        try:
            write_atomic(self.ids_path, data)
            self.status["id_floor"] = limit
        except OSError as e:
            self._count("ids_write_error")
            if "ids" not in self._logged:
                self._logged.add("ids")
                log.error("track ids: cannot write %s (%s): ids given now may repeat after a restart", self.ids_path, e)
        return limit

    # -- restore --------------------------------------------------------------------------------------
    def load(self, fuser: Fuser, now: float, restore: bool = True) -> Fuser:
        """The fuser to run: ``fuser`` (fresh) restored from the snapshot when one is usable, else a fresh one
        (one log line says why). Ids start above the persisted high-water mark either way (also with
        ``restore=False``: snapshots off)."""
        for stale in (*temporary_files(self.path), *temporary_files(self.ids_path)):
            stale.unlink(missing_ok=True)  # (a server killed while writing; the complete file is untouched)
        floor = self.read_id_floor()
        restored = self._restore(fuser, now) if restore else None
        f = restored if restored is not None else Fuser(fuser.cfg, fuser.max_future_s, fuser.clock_grace_s)
        f.core.start_ids_at(floor)
        f.core.id_limit = f.core.next_id  # nothing of this run reserved yet: the first new id writes .ids
        f.core.reserve_ids = self.reserve_ids
        self.status["id_floor"] = f.core.next_id
        return f

    def _restore(self, fuser: Fuser, now: float) -> Fuser | None:
        try:
            size = self.path.stat().st_size
        except FileNotFoundError:
            log.info("snapshot: none at %s: starting empty (new track ids from the id file)", self.path)
            return None
        except OSError as e:
            return self._refuse("unreadable", f"cannot read it ({e})")
        if size > self.max_bytes:
            return self._refuse("too_big", f"{size} bytes > snapshot_max_bytes {self.max_bytes}")
        try:
            data = self.path.read_bytes()
        except OSError as e:
            return self._refuse("unreadable", f"cannot read it ({e})")
        try:
            content, age_s = decode_snapshot(data, site=self.site, agent_id=self.agent_id, motion=fuser.cfg.motion,
                                             now=now, max_age_s=self.max_age_s)
        except SnapshotError as e:
            return self._refuse(e.reason, str(e))
        try:
            fuser.restore_state(content, now)
        except Exception as e:
            return self._refuse("corrupt", f"inconsistent content ({type(e).__name__}: {str(e)[:120]})")
        ids = fuser.live_ids()
        self.status["restored"] = {"tracks": len(ids), "ids": ids[:50], "age_s": round(age_s, 3),
                                   "window_items": len(content["items"])}
        log.info("snapshot: restored %d tracks (ids %s) and %d window measurements from %s (%.1f s old)",
                 len(ids), ids[:20], len(content["items"]), self.path, age_s)
        return fuser

    def _refuse(self, reason: str, detail: str) -> None:
        self.status["refused"] = reason
        self._count(f"snapshot_refused:{reason}")
        log.warning("snapshot %s refused: %s; starting empty (new track ids above every earlier one)",
                    self.path, detail)
        return None

    # -- periodic writes ------------------------------------------------------------------------------
    def due(self, now_m: float) -> bool:
        return self.period_s > 0 and now_m >= self._next_due

    def offer(self, fuser: Fuser, now: float, now_m: float | None = None, wait: bool = False) -> None:
        """Take the state of ``fuser`` now (owner thread: independent copies, ~1 ms) and encode and write it on
        the writer thread (``wait``: here)."""
        now_m = time.monotonic() if now_m is None else now_m
        self._next_due = now_m + self.period_s
        t0 = time.perf_counter()
        try:
            job = (fuser.export_state(self.max_window_items, self.max_tracks), fuser.cfg.motion, now)
        except Exception as e:  # a bug: the server goes on without this snapshot
            self._count(f"snapshot_error:{type(e).__name__}")
            self.status["errors"] += 1
            log.exception("snapshot: could not export the state (%s)", type(e).__name__)
            return
        self.status["last_export_ms"] = round((time.perf_counter() - t0) * 1e3, 3)
        if wait:
            self._encode_and_write(job)
            return
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._writer, name="fusion-snapshot", daemon=True)
                self._thread.start()
            self._pending = job  # (the newest wins: a slow disk never queues up old states)
            self._lock.notify()

    def _encode_and_write(self, job: tuple) -> None:
        ex, motion, now = job
        t0 = time.perf_counter()
        try:
            data, summary = encode_export(ex, motion=motion, site=self.site, agent_id=self.agent_id, t_written=now,
                                          wire_cache=self._wire)
        except Exception as e:  # a bug: the server goes on without this snapshot
            self._count(f"snapshot_error:{type(e).__name__}")
            self.status["errors"] += 1
            log.exception("snapshot: could not encode the state (%s)", type(e).__name__)
            return
        self.status["last_encode_ms"] = round((time.perf_counter() - t0) * 1e3, 3)
        if summary["dropped_tracks"]:
            self._count("snapshot_dropped_tracks")
            if "dropped" not in self._logged:
                self._logged.add("dropped")
                log.warning("snapshot: %d tracks beyond snapshot_max_tracks %d not saved", summary["dropped_tracks"],
                            self.max_tracks)
        if len(data) > self.max_bytes:
            self._count("snapshot_too_big")
            if "big" not in self._logged:
                self._logged.add("big")
                log.warning("snapshot: %d bytes > snapshot_max_bytes %d: not written", len(data), self.max_bytes)
            return
        self._write(data)

    def _write(self, data: bytes) -> None:
        t0 = time.perf_counter()
        try:
            write_atomic(self.path, data)
        except OSError as e:
            self._count("snapshot_write_error")
            self.status["errors"] += 1
            if "write" not in self._logged:
                self._logged.add("write")
                log.error("snapshot: cannot write %s (%s)", self.path, e)
            return
        self.status["writes"] += 1
        self.status["last_write_ms"] = round((time.perf_counter() - t0) * 1e3, 3)
        self.status["last_bytes"] = len(data)

    def _writer(self) -> None:
        while True:
            with self._lock:
                while self._pending is None and not self._stop:
                    self._lock.wait()
                job, self._pending = self._pending, None
                if job is None:
                    return
            self._encode_and_write(job)

    def close(self, fuser: Fuser | None = None, now: float | None = None) -> None:
        """Stop the writer; with ``fuser``, write a last snapshot (a clean stop loses nothing)."""
        with self._lock:
            self._stop = True
            self._lock.notify()
            th = self._thread
        if th is not None:
            th.join(10.0)
        if fuser is not None and self.period_s > 0:
            self.offer(fuser, time.time() if now is None else now, wait=True)
