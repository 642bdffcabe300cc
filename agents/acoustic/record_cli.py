"""``dps acoustic record``: save the beamformed streams of tracks from the bus as WAV files.

The acoustic agent publishes each confirmed track's MVDR output as short ``AudioChunk`` messages on
``dps/<site>/audio/<agent>`` (issue 6). This process subscribes (through the validating codec of
:class:`common.node.Node`: bad chunks are counted by reason, never written), and writes one WAV per
(agent, track): ``OUT_DIR/<agent>_track<id>.wav``, 16-bit mono at the chunk rate.

The file follows the capture timeline: a chunk is placed at ``round((t - t_first) * rate)``; a gap of
up to ``--max-gap`` seconds is filled with silence (dropped chunks keep the rest in time), a chunk that
overlaps what is already written is trimmed, and after a longer gap the file simply continues. A
chunk whose rate differs from the file's is counted as ``rate_change`` and skipped.

    dps acoustic record --connect tcp/127.0.0.1:7447 --site lab --out evidence/ [--agent array1]
    dps acoustic record --pki /etc/dps/pki --agent-id guard1 --connect tls/10.0.0.1:7447 --site lab --out evidence/
                        [--track 3] [--duration 60]
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class _TrackFile:
    """One open WAV: its first capture time, rate and samples written so far (state across chunks)."""
    f: object
    rate_hz: int
    t0: float
    n_written: int = 0
    n_chunks: int = 0
    gap_samples: int = 0


class TrackRecorder:
    """Write AudioChunks into per-(agent, track) WAV files on their capture timeline."""

    def __init__(self, out_dir: Path, max_gap_s: float = 5.0, track: int | None = None):
        self.out_dir = Path(out_dir)
        self.max_gap_s = float(max_gap_s)
        self.track = track
        self.files: dict[tuple[str, int | None], _TrackFile] = {}
        self.counts: Counter[str] = Counter()

    def path(self, agent: str, track_id: int | None) -> Path:
        return self.out_dir / f"{agent}_track{'none' if track_id is None else track_id}.wav"

    def write(self, chunk) -> None:
        """Append one ``common.messages.AudioChunk`` (validated by the codec)."""
        import soundfile as sf

        if self.track is not None and chunk.track_id != self.track:
            self.counts["other_track"] += 1
            return
        pcm = np.frombuffer(chunk.pcm, dtype="<i2")
        key = (chunk.agent, chunk.track_id)
        tf = self.files.get(key)
        if tf is None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            f = sf.SoundFile(self.path(*key), "w", samplerate=int(chunk.rate_hz), channels=1, subtype="PCM_16")
            tf = self.files[key] = _TrackFile(f, int(chunk.rate_hz), float(chunk.t))
        if int(chunk.rate_hz) != tf.rate_hz:
            self.counts["rate_change"] += 1
            return
        start = int(round((chunk.t - tf.t0) * tf.rate_hz))
        gap = start - tf.n_written
        if 0 < gap <= self.max_gap_s * tf.rate_hz:
            tf.f.write(np.zeros(gap, dtype=np.int16))
            tf.n_written += gap
            tf.gap_samples += gap
        elif gap < 0:
            pcm = pcm[-gap:]          # overlaps what is written: keep only the new part
            if pcm.size == 0:
                self.counts["duplicate"] += 1
                return
        elif gap > 0:                 # a long silence: continue without it, keep later chunks aligned
            tf.t0 += gap / tf.rate_hz
        tf.f.write(pcm)
        tf.n_written += pcm.size
        tf.n_chunks += 1
        self.counts["chunks"] += 1

    def close(self) -> list[str]:
        """Close every file; one summary line per file."""
        lines = []
        for (agent, tid), tf in sorted(self.files.items(), key=lambda kv: (kv[0][0], kv[0][1] or -1)):
            tf.f.close()
            lines.append(f"{self.path(agent, tid)}: {tf.n_chunks} chunks, {tf.n_written / tf.rate_hz:.2f} s "
                         f"at {tf.rate_hz} Hz ({tf.gap_samples / tf.rate_hz:.2f} s of gaps filled)")
        self.files.clear()
        return lines


def cmd_record(args) -> int:
    import queue

    from common.bus_args import node_config
    from common.config import ConfigError
    from common.messages import AudioChunk
    from common.node import Node

    try:
        cfg = node_config(args, f"recorder-{os.getpid()}", log_level="WARNING")
    except ConfigError as exc:
        print(f"dps acoustic record: {exc}", file=sys.stderr)
        return 2
    rec = TrackRecorder(Path(args.out), args.max_gap, args.track)
    chunks: queue.Queue = queue.Queue(maxsize=10000)

    def on_chunk(msg) -> None:          # short: the writer is the main thread
        try:
            chunks.put_nowait(msg)
        except queue.Full:
            rec.counts["queue_full"] += 1

    with Node(cfg, role="recorder") as node:
        node.subscribe(node.keys.audio(args.agent or "*"), on_chunk, AudioChunk)
        print(f"recording {node.keys.audio(args.agent or '*')} into {args.out}"
              f"{'' if args.track is None else f' (track {args.track})'}; Ctrl-C to stop", file=sys.stderr, flush=True)
        import time
        t_end = None if args.duration is None else time.monotonic() + args.duration
        while not node.stop_event.is_set() and (t_end is None or time.monotonic() < t_end):
            try:
                rec.write(chunks.get(timeout=0.1))
            except queue.Empty:
                pass
        while not chunks.empty():
            rec.write(chunks.get_nowait())
        rejected = dict(node.rejected)
    for line in rec.close():
        print(line)
    skipped = {k: v for k, v in rec.counts.items() if k != "chunks" and v}
    print(f"{rec.counts['chunks']} chunks written; rejected by the codec: {rejected or 'none'}; "
          f"skipped: {skipped or 'none'}")
    return 0


def add_commands(sub) -> None:
    """``dps acoustic record`` (sub = the acoustic subparsers)."""
    p = sub.add_parser("record", help="save tracks' beamformed audio from the bus as WAV files",
                       description=__doc__.split("\n\n")[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    from common.bus_args import add_bus_arguments

    add_bus_arguments(p, default_id="recorder-<pid>")  # --site, --connect, --pki DIR --agent-id NAME (an operator)
    p.add_argument("--agent", default=None, help="only this acoustic agent (default: all)")
    p.add_argument("--track", type=int, default=None, help="only this track id (default: all)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory of the WAV files")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--max-gap", type=float, default=5.0, metavar="S", help="fill gaps up to S seconds with silence")
    p.add_argument("--id", dest="agent_id", help="the same as --agent-id")
    p.set_defaults(func=cmd_record)
