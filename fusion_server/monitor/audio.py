"""Per-track beamformed audio in the monitor: validation, recent-audio rings, WAV export, browser frames.

The acoustic agent publishes :class:`~common.messages.AudioChunk` (int16 little-endian mono PCM, ``t`` = capture
time of the first sample, ``rate_hz``) on ``dps/<site>/audio/<agent>``. After the codec has validated the wire
format (``common.node.Node.subscribe``), :meth:`AudioStore.on_chunk` applies the audio rules (reasons counted by
the caller, never raised):

- ``audio_no_track``    ``track_id`` is None (nothing to attach the audio to)
- ``audio_bad_rate``    ``rate_hz`` outside [``MIN_RATE_HZ``, ``MAX_RATE_HZ``]
- ``audio_empty``       no samples
- ``audio_odd_length``  ``pcm`` is not a whole number of int16 samples
- ``audio_too_long``    one chunk longer than ``max_chunk_s``

Each (track, agent) stream keeps a ring of the last ``ring_s`` seconds (:class:`AudioRing`); a gap between
chunks larger than half a chunk (by capture time) is filled with silence so the WAV keeps the time axis, a
change of ``rate_hz`` restarts the ring. :func:`wav_bytes` writes a ring as a RIFF/WAVE 16-bit mono file.

Browser frames (:func:`audio_frame`) are binary WebSocket messages, sent only to the clients that asked for the
track: ``uint32 LE header length`` + ``header JSON`` (UTF-8, padded with spaces so the PCM starts at a multiple
of 4 bytes) + the chunk's PCM bytes unchanged. Header: ``type="audio"``, ``track_id``, ``agent``, ``t``,
``rate_hz``, ``n`` (samples), ``seq`` (per stream).
"""

from __future__ import annotations

import io
import json
import math
import struct
import time
import wave
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

MIN_RATE_HZ = 3000  # the Web Audio API (AudioBuffer) supports 3 kHz .. 768 kHz in Chromium, 8 .. 96 kHz everywhere
MAX_RATE_HZ = 192_000


def level_dbfs(pcm: bytes) -> float:
    """RMS level of int16 LE PCM in dB full scale (full-scale sine = -3.0 dBFS; silence floored at -120)."""
    x = np.frombuffer(pcm, dtype="<i2").astype(np.float64) / 32768.0
    if x.size == 0:
        return -120.0
    rms = math.sqrt(float(np.mean(x * x)))
    return max(-120.0, 20.0 * math.log10(rms)) if rms > 0 else -120.0


def check_chunk(msg: Any, max_chunk_s: float) -> tuple[str | None, tuple]:
    """``(reason, ())`` for a chunk the monitor refuses, else ``(None, (track_id, agent, t, rate_hz, pcm))``."""
    try:
        tid = msg.track_id
        agent = str(msg.agent)
        t = float(msg.t)
        rate = int(msg.rate_hz)
        pcm = bytes(msg.pcm)
    except (AttributeError, TypeError, ValueError):
        return "audio_malformed", ()
    if tid is None:
        return "audio_no_track", ()
    try:
        tid = int(tid)
    except (TypeError, ValueError):
        return "audio_malformed", ()
    if not math.isfinite(t):
        return "audio_malformed", ()
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        return "audio_bad_rate", ()
    if not pcm:
        return "audio_empty", ()
    if len(pcm) % 2:
        return "audio_odd_length", ()
    if len(pcm) / 2 / rate > max_chunk_s:
        return "audio_too_long", ()
    return None, (tid, agent, t, rate, pcm)


class AudioRing:
    """The last ``ring_s`` seconds of one (track, agent) stream at one sample rate.

    Args:
        rate_hz: sample rate of every chunk kept.
        ring_s: seconds kept (silence fills included).
    """

    def __init__(self, rate_hz: int, ring_s: float) -> None:
        self.rate_hz = rate_hz
        self.max_samples = max(1, round(ring_s * rate_hz))
        self.parts: deque[tuple[float, bytes]] = deque()  # (capture time of first sample, pcm), silence included
        self.samples = 0
        self.filled_s = 0.0   # silence inserted for gaps, over the ring's life
        self.next_t: float | None = None  # expected capture time of the next sample

    def add(self, t: float, pcm: bytes) -> None:
        """Append a chunk captured from ``t``; a gap of more than half a chunk becomes silence."""
        n = len(pcm) // 2
        if self.next_t is not None:
            gap_s = t - self.next_t
            if gap_s > 0.5 * n / self.rate_hz:
                gap_n = min(round(gap_s * self.rate_hz), self.max_samples)
                self.parts.append((self.next_t, bytes(2 * gap_n)))
                self.samples += gap_n
                self.filled_s += gap_n / self.rate_hz
        self.parts.append((t, pcm))
        self.samples += n
        self.next_t = t + n / self.rate_hz
        while self.samples > self.max_samples and self.parts:
            t0, p = self.parts[0]
            excess = self.samples - self.max_samples
            k = len(p) // 2
            if k <= excess:
                self.parts.popleft()
                self.samples -= k
            else:  # trim the head of the oldest part
                self.parts[0] = (t0 + excess / self.rate_hz, p[2 * excess:])
                self.samples -= excess

    @property
    def t0(self) -> float | None:
        """Capture time of the first sample kept."""
        return self.parts[0][0] if self.parts else None

    @property
    def duration_s(self) -> float:
        return self.samples / self.rate_hz

    def pcm(self, last_s: float | None = None) -> tuple[float | None, bytes]:
        """``(t0, pcm)`` of the ring (or its last ``last_s`` seconds)."""
        data = b"".join(p for _, p in self.parts)
        t0 = self.t0
        if last_s is not None and t0 is not None:
            keep = max(0, min(self.samples, round(last_s * self.rate_hz)))
            drop = self.samples - keep
            data = data[2 * drop:]
            t0 += drop / self.rate_hz
        return t0, data


def wav_bytes(pcm: bytes, rate_hz: int) -> bytes:
    """A RIFF/WAVE file: 16-bit signed little-endian mono PCM at ``rate_hz``."""
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(int(rate_hz))
        w.writeframes(pcm)
    return buf.getvalue()


def audio_frame(header: dict, pcm: bytes) -> bytes:
    """Binary WebSocket frame of one chunk (layout in the module docstring)."""
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((-(4 + len(h))) % 4)
    return struct.pack("<I", len(h)) + h + pcm


def parse_frame(frame: bytes) -> tuple[dict, bytes]:
    """Inverse of :func:`audio_frame` (for tests and tools)."""
    (n,) = struct.unpack_from("<I", frame, 0)
    return json.loads(frame[4:4 + n]), frame[4 + n:]


class AudioStore:
    """Audio streams per ``"<track_id>/<agent>"``: ring, counters and the JSON row shown on the page.

    Args:
        ring_s: recent audio kept per stream for the WAV download (s).
        max_streams: streams kept; the one heard least recently is dropped first.
        max_chunk_s: longest chunk accepted (s).
        update_period_s: at most one ``audio`` view update per stream per period (level meter rate).
    """

    def __init__(self, ring_s: float = 30.0, max_streams: int = 64, max_chunk_s: float = 5.0,
                 update_period_s: float = 0.25) -> None:
        self.ring_s = ring_s
        self.max_streams = max_streams
        self.max_chunk_s = max_chunk_s
        self.update_period_s = update_period_s
        self.rings: dict[str, AudioRing] = {}
        self.rows: dict[str, dict] = {}       # every stream (also of lost tracks)
        self.shown: set[str] = set()          # streams on the page (their track not deleted)
        self._sent_t: dict[str, float] = {}
        self._peak_db: dict[str, float] = {}
        self.seq: dict[str, int] = {}

    def add(self, tid: int, agent: str, t: float, rate: int, pcm: bytes, rx_t: float, attrs: Any,
            show: bool) -> tuple[str, dict, dict | None]:
        """Store a checked chunk. Returns ``(key, frame_header, view_update_or_None)``."""
        key = f"{tid}/{agent}"
        ring = self.rings.get(key)
        if ring is None or ring.rate_hz != rate:
            ring = self.rings[key] = AudioRing(rate, self.ring_s)
        ring.add(t, pcm)
        n = len(pcm) // 2
        seq = self.seq[key] = self.seq.get(key, 0) + 1
        lvl = level_dbfs(pcm)
        self._peak_db[key] = max(self._peak_db.get(key, -120.0), lvl)
        row = self.rows.get(key)
        if row is None:
            row = self.rows[key] = {"key": key, "track_id": tid, "agent": agent, "chunks": 0, "first_rx_t": rx_t}
        speaker = attrs.get("speaker") if isinstance(attrs, dict) else None
        row.update(rate_hz=rate, t=t, rx_t=rx_t, chunks=row["chunks"] + 1, buffered_s=round(ring.duration_s, 3),
                   speaker=speaker if isinstance(speaker, str) else row.get("speaker"))
        header = {"type": "audio", "track_id": tid, "agent": agent, "t": t, "rate_hz": rate, "n": n, "seq": seq}
        self._evict()
        if not show:
            self.shown.discard(key)
            return key, header, None
        new = key not in self.shown
        self.shown.add(key)
        if new or rx_t - self._sent_t.get(key, -1e18) >= self.update_period_s:
            self._sent_t[key] = rx_t
            row["level_dbfs"] = round(self._peak_db.pop(key), 1)
            return key, header, {"type": "audio", "data": dict(row)}
        return key, header, None

    def _evict(self) -> None:
        while len(self.rows) > self.max_streams:
            key = min(self.rows, key=lambda k: self.rows[k]["rx_t"])
            for d in (self.rows, self.rings, self._sent_t, self._peak_db, self.seq):
                d.pop(key, None)
            self.shown.discard(key)

    def hide_track(self, tid: int) -> list[str]:
        """The track was deleted: its streams leave the page (their rings stay for the WAV). Returns the keys."""
        keys = [k for k in self.shown if self.rows[k]["track_id"] == tid]
        for k in keys:
            self.shown.discard(k)
        return keys

    def latest_key(self, tid: int, agent: str | None = None) -> str | None:
        """The stream of ``tid`` (from ``agent``, else the one heard last)."""
        cands = [k for k, r in self.rows.items() if r["track_id"] == tid and (agent is None or r["agent"] == agent)]
        return max(cands, key=lambda k: self.rows[k]["rx_t"]) if cands else None

    def view(self) -> dict:
        """Rows of the streams on the page, by key."""
        return {k: dict(self.rows[k]) for k in self.shown}

    def counters(self) -> dict:
        return {"streams": len(self.rows), "shown": len(self.shown),
                "chunks": sum(r["chunks"] for r in self.rows.values())}


def wav_download(store: AudioStore, tid: int, agent: str | None, seconds: float | None) -> tuple[bytes, dict]:
    """WAV bytes and HTTP headers of the recent audio of ``tid`` (stream of ``agent``, default the one heard last).

    Raises LookupError (no such stream) or ValueError (``seconds`` not a positive number).
    Headers: ``X-DPS-Agent``, ``X-DPS-T0`` (capture time of the first sample, UNIX s), ``X-DPS-Rate-Hz``,
    ``X-DPS-Silence-Filled-S`` (silence inserted for gaps over the stream's life).
    """
    key = store.latest_key(tid, agent)
    if key is None:
        raise LookupError(f"no audio of track {tid}" + (f" from {agent}" if agent else ""))
    if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
        raise ValueError("field 'seconds': must be a positive number")
    ring = store.rings[key]
    t0, pcm = ring.pcm(seconds)
    src = store.rows[key]["agent"]
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(t0 or 0))
    name = "".join(c if c.isalnum() or c in "-_" else "_" for c in f"track{tid}_{src}_{stamp}")
    return wav_bytes(pcm, ring.rate_hz), {
        "Content-Disposition": f'attachment; filename="{name}.wav"', "Cache-Control": "no-store",
        "X-DPS-Agent": src, "X-DPS-T0": repr(t0), "X-DPS-Rate-Hz": str(ring.rate_hz),
        "X-DPS-Silence-Filled-S": f"{ring.filled_s:.6f}"}


class Listeners:
    """Which browser listens to which (track, agent) stream; audio frames go to those browsers only.

    A client is any hashable handle (the server uses each WebSocket's outgoing queue); ``send(client, item)``
    queues a text (str) or binary (bytes) message to it. One stream per client: a new ``listen`` replaces the
    previous one. Runs on the server's event loop only.
    """

    def __init__(self, send: Callable[[Any, str | bytes], None]) -> None:
        self.send = send
        self.by_client: dict[Any, tuple[int, str | None]] = {}
        self.frames_sent = 0

    def forward(self, header: dict, pcm: bytes, connected: Any) -> None:
        """Send one accepted chunk to the clients (still in ``connected``) listening to its stream."""
        frame = None
        for client, (tid, agent) in list(self.by_client.items()):
            if tid != header["track_id"] or client not in connected:
                continue
            if agent is None:  # follow the first stream heard (two arrays on one track would interleave)
                agent = header["agent"]
                self.by_client[client] = (tid, agent)
            if agent != header["agent"]:
                continue
            if frame is None:
                frame = audio_frame(header, pcm)
            self.send(client, frame)
            self.frames_sent += 1

    def on_message(self, client: Any, text: str, store: AudioStore) -> bool:
        """A page's text message ``{"type": "listen", "track_id", "on", "agent"}``; False if not one."""
        try:
            msg = json.loads(text)
            if not isinstance(msg, dict) or msg.get("type") != "listen":
                raise ValueError("type")
            tid, on, agent = msg.get("track_id"), msg.get("on", True), msg.get("agent")
            if isinstance(tid, bool) or not isinstance(tid, int) or not isinstance(on, bool) \
                    or not (agent is None or isinstance(agent, str)):
                raise TypeError("track_id/on/agent")
        except (ValueError, TypeError):
            return False
        if on:
            if agent is None:
                key = store.latest_key(tid)
                agent = store.rows[key]["agent"] if key else None
            self.by_client[client] = (tid, agent)
            detail = "listening" if agent else "waiting for audio"
        else:
            if self.by_client.get(client, (None,))[0] == tid:
                self.by_client.pop(client, None)
            detail = "stopped"
        self.send(client, json.dumps({"type": "listen", "track_id": tid, "agent": agent, "on": on, "ok": True,
                                      "detail": detail}))
        return True

    def stop_deleted(self, updates: list[dict]) -> None:
        """Stop the clients listening to a track deleted in ``updates`` (and tell them)."""
        gone = {u["id"] for u in updates if u.get("type") == "track_del"}
        for client, (tid, agent) in list(self.by_client.items()):
            if tid in gone:
                self.by_client.pop(client, None)
                self.send(client, json.dumps({"type": "listen", "track_id": tid, "agent": agent, "on": False,
                                              "ok": True, "detail": "track deleted"}))
