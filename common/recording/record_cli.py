"""``dps record``: record a live site to MCAP files (open them in Foxglove, replay them with ``dps play``).

::

    dps record --site lab --out recordings/                          # everything under dps/lab/
    dps record --key 'dps/lab/meas/*' --key 'dps/lab/tracks' --split-mb 256 --keep 48
    dps record --pki pki/ --connect tls/10.0.0.1:7447 --site lab --split-s 3600 --retention-gb 50

The recorder joins the bus like every process (role ``recorder``: its status says what it wrote) and writes
every valid DPS message it receives with its arrival time (MCAP log time) and its own time ``t`` (publish
time); a payload that does not decode is counted by reason in the status (and in each file's ``dps.recorder``
metadata), never written. Channels, schemas and the Foxglove views: :mod:`common.recording.mcap_writer`.
"""

from __future__ import annotations

import argparse
import sys
import time

from common.bus_args import add_bus_arguments, node_config

DEFAULT_ID = "recorder"


def _positive(kind):
    def conv(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return v
    return conv


def default_keys(cfg) -> list[str]:
    """Everything of the site: ``dps/<site>/**`` on a plain bus; on a secured one the keys the ``recorder`` role
    may read, one by one (the router's access control refuses a subscription wider than its grants)."""
    if cfg.bus.tls is None:
        return [f"dps/{cfg.site}/**"]
    from common.acl import keys_of

    return keys_of(cfg.site, cfg.agent_id, ["recorder"])["subscribe"]


def add_commands(subparsers) -> None:
    p = subparsers.add_parser(
        "record", help="record the site's messages to MCAP files (Foxglove opens them; dps play replays them)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p, DEFAULT_ID)
    p.add_argument("--key", action="append", metavar="KEYEXPR",
                   help="Zenoh key expression to record (repeatable; default dps/<site>/**, on a secured bus "
                        "every key the recorder role may read)")
    p.add_argument("--out", default="recordings", metavar="DIR", help="where the files go (default ./recordings)")
    p.add_argument("--prefix", default="dps", help="file names: <prefix>-<UTC time>-<n>.mcap (default dps)")
    split = p.add_mutually_exclusive_group()
    split.add_argument("--split-mb", type=_positive(float), metavar="N", help="start a new file after N MB")
    split.add_argument("--split-s", type=_positive(float), metavar="S", help="start a new file every S seconds")
    keep = p.add_mutually_exclusive_group()
    keep.add_argument("--retention-gb", type=_positive(float), metavar="G",
                      help="delete the oldest files while this recorder's files exceed G GB")
    keep.add_argument("--keep", type=_positive(int), metavar="N", help="keep only the newest N files")
    p.add_argument("--duration-s", type=_positive(float), metavar="S", help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--no-foxglove", action="store_true",
                   help="raw channels only (no foxglove.SceneUpdate / CompressedImage views)")
    p.add_argument("--queue-mb", type=_positive(float), default=64.0, metavar="N",
                   help="messages waiting for the disk, at most N MB; beyond it they are dropped and counted")
    p.add_argument("--progress-s", type=_positive(float), default=5.0, metavar="S", help="a progress line every S s")
    p.set_defaults(func=_record)


def _record(args: argparse.Namespace) -> int:
    from common.config import ConfigError
    from common.node import Node
    from common.recording.mcap_writer import McapRecorder

    try:
        cfg = node_config(args, DEFAULT_ID)
    except ConfigError as e:
        print(f"dps record: {e}", file=sys.stderr)
        return 2
    keys = args.key or default_keys(cfg)
    mb = 1024 * 1024
    try:
        rec = McapRecorder(
            args.out, prefix=args.prefix,
            split_bytes=int(args.split_mb * mb) if args.split_mb else None, split_s=args.split_s,
            retention_bytes=int(args.retention_gb * 1024 * mb) if args.retention_gb else None,
            keep_files=args.keep, queue_max_bytes=int(args.queue_mb * mb), derived=not args.no_foxglove,
            metadata={"site": cfg.site, "keys": " ".join(keys), "recorder": cfg.agent_id})
    except (OSError, ValueError) as e:
        print(f"dps record: {e}", file=sys.stderr)
        return 2
    try:
        with Node(cfg, role="recorder") as node:
            rec.extra_metadata = lambda: {"rejected": dict(node.rejected)}
            node.status_extra = lambda: {"recording": rec.stats(), "keys": keys}

            def on_message(msg, key: str) -> None:
                rec.put(key, msg, time.time_ns())

            for k in keys:
                node.subscribe(k, on_message, None, with_key=True)
            node.set_state("ready")
            print(f"dps record: recording {', '.join(keys)} to {args.out}/ (Ctrl-C stops)", flush=True)
            t_end = time.monotonic() + args.duration_s if args.duration_s else None
            last_n, last_t = 0, time.monotonic()
            while True:
                step_s = args.progress_s if t_end is None else min(args.progress_s, max(0.05, t_end - time.monotonic()))
                if node.wait(step_s):
                    break
                now = time.monotonic()
                st = rec.stats()
                rate = (st["written"] - last_n) / max(now - last_t, 1e-6)
                print(f"recorded {st['written']} messages ({rate:.1f}/s), {st['files']} file(s), now "
                      f"{st['current_file'] or '-'}; dropped {st['dropped_queue_full']}, "
                      f"undecodable {sum(node.rejected.values())}", flush=True)
                last_n, last_t = st["written"], now
                if t_end is not None and now >= t_end:
                    break
    finally:
        rec.close()
    st = rec.stats()
    print(f"dps record: {st['written']} messages in {st['files']} file(s) ({st['deleted_files']} deleted by "
          f"retention); dropped {st['dropped_queue_full']}, write errors {st['write_errors']}", flush=True)
    return 0
