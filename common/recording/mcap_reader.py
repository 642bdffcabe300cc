"""The DPS messages of an MCAP recording, validated as when they were received.

Raw channels only (those with ``dps.type`` metadata; the derived Foxglove views are skipped), in file order,
which is the order they reached the recorder. Each payload goes through the validating codec with the file
limits (no time-skew check: a recording is old by nature); a payload that does not decode, or a channel whose
encoding is not JSON, is counted by reason in ``counts`` and skipped. A file cut short (the recorder was
killed) yields what it holds up to the cut and counts ``truncated``.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.reader import NonSeekingReader, make_reader

from common.codec import FILE_LIMITS, Limits, MessageError, from_dict

MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class Recorded:
    """One recorded message: the bus key it came on, the message, and the two MCAP times (UNIX ns)."""

    topic: str
    msg: Any
    log_time_ns: int
    publish_time_ns: int


def is_mcap(path: str | Path) -> bool:
    """Whether ``path`` starts with the MCAP magic bytes."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def _raw_messages(fh) -> Iterator[tuple[Any, Any]]:
    """(channel, message) in file order; falls back to a linear read when the summary is missing."""
    try:
        reader = make_reader(fh)
        summary = reader.get_summary()
    except Exception:  # (no footer or a damaged summary: a file cut short)
        summary = None
    if summary is not None:
        for _, channel, message in reader.iter_messages(log_time_order=False):
            yield channel, message
        return
    fh.seek(0)
    for _, channel, message in NonSeekingReader(fh).iter_messages(log_time_order=False):
        yield channel, message


def read_recording(path: str | Path, counts: Counter | None = None, expected: type | tuple[type, ...] | None = None,
                   topics: Iterable[str] | None = None, limits: Limits = FILE_LIMITS) -> Iterator[Recorded]:
    """Yield the raw DPS messages of MCAP file ``path`` (see the module docstring).

    ``expected``: only messages of these types (others are skipped silently: a file holds every kind).
    ``topics``: only these channels. ``counts``: reasons of skipped payloads (``truncated`` for a cut file).
    """
    counts = counts if counts is not None else Counter()
    want = set(topics) if topics is not None else None
    exp = expected if isinstance(expected, tuple) or expected is None else (expected,)
    names = {c.TYPE for c in exp} if exp is not None else None
    with open(path, "rb") as fh:
        it = _raw_messages(fh)
        while True:
            try:
                channel, message = next(it)
            except StopIteration:
                return
            except Exception:  # (the mcap reader raises several types at a cut: end of data, bad record)
                counts["truncated"] += 1
                return
            if "dps.type" not in channel.metadata:
                continue  # a derived view (or a foreign channel): not a DPS message
            if want is not None and channel.topic not in want:
                continue
            if names is not None and channel.metadata["dps.type"] not in names:
                continue  # (its channel says what it holds: not decoded at all)
            if channel.message_encoding != "json":
                counts["unknown_encoding"] += 1
                continue
            try:
                d = json.loads(message.data)
                msg = from_dict(d, None, limits, json_mode=True)
            except json.JSONDecodeError:
                counts["malformed"] += 1
                continue
            except MessageError as e:
                counts[e.reason] += 1
                continue
            except Exception:  # (a validation path a payload broke: refused, never a crash)
                counts["malformed"] += 1
                continue
            if exp is not None and not isinstance(msg, exp):
                continue
            yield Recorded(channel.topic, msg, message.log_time, message.publish_time)
