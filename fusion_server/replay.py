"""Offline fusion: ``dps fusion replay MEAS.jsonl|RECORDING.mcap --out TRACKS.jsonl``.

The input is JSON Lines of measurements or an MCAP recording (``dps record``, the simulator's ``--record``:
its measurement channels, recognised by the MCAP magic bytes, whatever the file name). Messages are read in
file order, which is taken as the arrival order (in an MCAP file: the order they reached the recorder).
Every published track state is written: on change (right after the measurement that updated it, deletions
included) and, on the measurement clock, every live track at each tick of ``publish_rate_hz``. The clock is the newest measurement time, never wall
time, so the same input gives the same output bytes.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from common.codec import MessageError, from_json_line, to_json_line
from common.messages import Measurement
from fusion_server.fuser import Fuser
from fusion_server.tracker_config import TrackerConfig


def replay(
    measurements: Iterable[Measurement], cfg: TrackerConfig | None = None, publish_rate_hz: float = 10.0
) -> Iterator[Any]:
    """Yield Track and Event messages in publication order for measurements in arrival order.

    The finished :class:`Fuser` is available afterwards as the generator's return value (StopIteration.value).
    """
    f = Fuser(cfg or TrackerConfig())
    period = 1.0 / publish_rate_hz if publish_rate_hz > 0 else math.inf
    next_tick = None
    for m in measurements:
        r = f.ingest(m)
        if r.status in ("rejected", "too_late", "duplicate"):
            continue
        yield from r.events
        written = set(r.changed)
        yield from f.track_messages(r.changed)
        yield from r.deleted
        if next_tick is None:
            next_tick = math.floor(f.t / period) * period + period if period < math.inf else math.inf
        if f.t >= next_tick:
            yield from (t for t in f.track_messages() if t.id not in written)
            next_tick = math.floor(f.t / period) * period + period
    return f


def read_measurements(path: str | Path, counts: Counter) -> Iterator[Measurement]:
    """Measurements of a JSON Lines or MCAP file in file order; bad lines (payloads) and, in JSON Lines, other
    message types are counted by reason in ``counts`` and skipped (an MCAP file holds every kind of message
    on its own channels: only the measurement channels are read)."""
    from common.recording.mcap_reader import is_mcap, read_recording

    if is_mcap(path):
        for rec in read_recording(path, counts, expected=Measurement):
            yield rec.msg
        return
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if not line.strip():
                continue
            try:
                msg = from_json_line(line)
            except MessageError as e:
                counts[e.reason] += 1
                continue
            if isinstance(msg, Measurement):
                yield msg
            else:
                counts["unexpected_type"] += 1


def replay_file(
    meas_path: str | Path, out_path: str | Path, events_path: str | Path | None = None,
    cfg: TrackerConfig | None = None, publish_rate_hz: float = 10.0,
) -> dict:
    """Replay a measurement file; writes tracks (and events) as JSON Lines. Returns a summary dict."""
    file_counts: Counter = Counter()
    n_tracks = n_events = 0
    gen = replay(read_measurements(meas_path, file_counts), cfg, publish_rate_hz)
    ev_fh = open(events_path, "w", encoding="utf-8") if events_path else None
    try:
        with open(out_path, "w", encoding="utf-8") as out:
            while True:
                try:
                    msg = next(gen)
                except StopIteration as stop:
                    fuser = stop.value
                    break
                if type(msg).TYPE == "Track":
                    out.write(to_json_line(msg) + "\n")
                    n_tracks += 1
                elif ev_fh is not None:
                    ev_fh.write(to_json_line(msg) + "\n")
                    n_events += 1
                else:
                    n_events += 1
    finally:
        if ev_fh is not None:
            ev_fh.close()
    rejected = dict(file_counts + fuser.rejected)
    return {
        "track_states_written": n_tracks, "events": n_events, "measurements_accepted": fuser.accepted,
        "too_late": fuser.too_late, "rejected": dict(sorted(rejected.items())), "window": fuser.counters(),
    }


def summary_json(summary: dict) -> str:
    return json.dumps(summary, sort_keys=True)
