"""``dps play``: republish a recording on the bus, keeping its timing (1x or faster).

::

    dps play recordings/dps-20261222-051800-0001.mcap                       # everything, at 1x
    dps play incident.mcap --key-prefix dps/lab/meas/ --speed 4 --restamp   # measurements only, into a live
                                                                            # fusion server, 4x faster

Only the raw DPS channels are played (not the derived Foxglove views), in the order they reached the recorder,
each at its recorded arrival time relative to the first (divided by ``--speed``). The messages keep their own
times unless ``--restamp``: then every message time is moved to when it is replayed
(``t' = start + (t - first arrival) / speed``), so that a live fusion server (which refuses measurements far from
its clock) accepts them. ``--site`` replays under another site (``dps/<recorded site>/...`` becomes
``dps/<site>/...``). A progress line every ``--progress-s`` seconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

from common.bus_args import add_bus_arguments, node_config

DEFAULT_ID = "player"


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("play", help="republish an MCAP recording on the bus (1x or faster)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="recording(s), played one after the other")
    add_bus_arguments(p, DEFAULT_ID)
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="X times real time (>= 1; default 1)")
    p.add_argument("--key-prefix", action="append", metavar="PREFIX",
                   help="play only the channels whose key starts with PREFIX (repeatable)")
    p.add_argument("--restamp", action="store_true", help="move every message time to when it is replayed")
    p.add_argument("--progress-s", type=float, default=2.0, metavar="S", help="a progress line every S s")
    p.add_argument("--settle-s", type=float, default=1.0, metavar="S",
                   help="wait S s after joining the bus before the first message, so that the subscribers are "
                        "known (a client on a secured router sends nothing before; default 1)")
    p.set_defaults(func=_play)


def recorded_site(path: str) -> str | None:
    """The site of a recording: its ``dps`` metadata, else the second chunk of its first ``dps/`` topic."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for md in reader.iter_metadata():
                if md.name == "dps" and md.metadata.get("site"):
                    return md.metadata["site"]
            summary = reader.get_summary()
            for ch in (summary.channels.values() if summary else ()):
                parts = ch.topic.split("/")
                if len(parts) > 2 and parts[0] == "dps":
                    return parts[1]
    except Exception:  # a cut file has no summary: the caller falls back to the flags
        return None
    return None


class Restamp:
    """Message time -> replay time: ``t' = start + (t - t_first) / speed``.

    At 1x this is a shift by ``start - t_first`` rounded to 1/1024 s: UNIX seconds of this era are float64
    multiples of 2^-22 s, so adding a multiple of 2^-10 s is exact and every time difference (what a tracker
    uses) stays the same to the bit."""

    QUANTUM_S = 1.0 / 1024.0

    def __init__(self, start_wall_s: float, first_s: float, speed: float):
        self.start, self.first, self.speed = start_wall_s, first_s, speed
        self.shift_s = round((start_wall_s - first_s) / self.QUANTUM_S) * self.QUANTUM_S

    def __call__(self, t: float) -> float:
        if self.speed == 1.0:
            return t + self.shift_s
        return self.start + (t - self.first) / self.speed

    def describe(self) -> str:
        if self.speed == 1.0:
            return f"message times shifted by {self.shift_s:+.10f} s"
        return f"message times mapped to {self.start:.3f} + (t - {self.first:.3f}) / {self.speed:g}"


def _count(path: str, prefixes: tuple[str, ...] = ()) -> int | None:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            s = make_reader(fh).get_summary()
            if s is None or s.statistics is None:
                return None
            return sum(n for cid, n in s.statistics.channel_message_counts.items()
                       if "dps.type" in s.channels[cid].metadata
                       and (not prefixes or s.channels[cid].topic.startswith(prefixes)))
    except Exception:
        return None


def _play(args: argparse.Namespace) -> int:
    from common.config import ConfigError
    from common.node import Node
    from common.recording.mcap_reader import is_mcap, read_recording

    if not args.speed >= 1.0 or args.speed > 1000:
        print(f"dps play: --speed must be in [1, 1000], got {args.speed:g}", file=sys.stderr)
        return 2
    for f in args.files:
        if not is_mcap(f):
            print(f"dps play: {f}: not an MCAP file (no such file, or no MCAP magic bytes)", file=sys.stderr)
            return 2
    src_site = recorded_site(args.files[0])
    site = args.site or src_site
    try:
        cfg = node_config(args, DEFAULT_ID, **({"site": site} if site else {}))
    except ConfigError as e:
        print(f"dps play: {e}", file=sys.stderr)
        return 2
    remap = (f"dps/{src_site}/", f"dps/{cfg.site}/") if src_site and src_site != cfg.site else None
    prefixes = tuple(args.key_prefix or ())
    total = sum(n for n in (_count(f, prefixes) for f in args.files) if n is not None) or None
    counts: Counter = Counter()
    played = skipped = 0
    with Node(cfg, role="player") as node:
        node.status_extra = lambda: {"played": played, "files": args.files}
        node.set_state("ready")
        node.wait(max(0.0, args.settle_s))
        print(f"dps play: {', '.join(args.files)} at {args.speed:g}x on site '{cfg.site}'"
              + (f" (recorded as '{src_site}')" if remap else "") + (", restamped" if args.restamp else ""),
              flush=True)
        first_log_ns: int | None = None
        restamp: Restamp | None = None
        start_mono = start_wall = 0.0
        next_progress = time.monotonic() + args.progress_s
        span_s = 0.0
        for path in args.files:
            for rec in read_recording(path, counts):
                if prefixes and not rec.topic.startswith(prefixes):
                    skipped += 1
                    continue
                if first_log_ns is None:
                    first_log_ns = rec.log_time_ns
                    start_mono, start_wall = time.monotonic(), time.time()
                rel_s = (rec.log_time_ns - first_log_ns) / 1e9 / args.speed
                wait_s = start_mono + rel_s - time.monotonic()
                if wait_s > 0 and node.wait(wait_s):
                    break
                msg = rec.msg
                if args.restamp:
                    if restamp is None:
                        restamp = Restamp(start_wall, first_log_ns / 1e9, args.speed)
                        print(f"dps play: {restamp.describe()}", flush=True)
                    msg.t = restamp(msg.t)
                    if hasattr(msg, "t0_unix"):
                        msg.t0_unix = restamp(msg.t0_unix)
                key = rec.topic
                if remap and key.startswith(remap[0]):
                    key = remap[1] + key[len(remap[0]):]
                node.publish(key, msg)
                played += 1
                span_s = rel_s * args.speed
                if time.monotonic() >= next_progress:
                    next_progress = time.monotonic() + args.progress_s
                    of = f"/{total}" if total else ""
                    print(f"played {played}{of} messages, {span_s:.1f} s of the recording", flush=True)
            if node.stop_event.is_set():
                break
        time.sleep(0.2)  # (let the last publications leave before the session closes)
    bad = sum(counts.values())
    print(f"dps play: played {played} messages ({span_s:.1f} s of recording) in "
          f"{time.monotonic() - start_mono if first_log_ns is not None else 0.0:.1f} s; skipped {skipped} by key"
          + (f"; {bad} unreadable ({dict(counts)})" if bad else ""), flush=True)
    return 0
