"""``dps fusion run|replay`` and ``dps score`` (heavy imports happen inside the command functions)."""

from __future__ import annotations

import argparse
import json
import sys


def _tracker_config(path: str | None):
    from common.config import read_mapping, validate
    from fusion_server.tracker_config import TrackerConfig

    if not path:
        return TrackerConfig(), 10.0
    data = read_mapping(path)
    if "agent_id" in data or "tracker" in data:  # a FusionConfig file: use its tracker section and rate
        from fusion_server.service import FusionConfig

        data.setdefault("agent_id", "replay")
        cfg = validate(data, FusionConfig, str(path))
        return cfg.tracker, cfg.publish_rate_hz
    return validate(data, TrackerConfig, str(path)), 10.0


def _run(args: argparse.Namespace) -> int:
    from fusion_server.service import main

    return main(["--config", args.config])


def _replay(args: argparse.Namespace) -> int:
    from common.config import ConfigError
    from fusion_server.replay import replay_file, summary_json

    try:
        cfg, rate = _tracker_config(args.config)
    except ConfigError as e:
        print(f"dps fusion replay: {e}", file=sys.stderr)
        return 2
    if args.rate_hz is not None:
        rate = args.rate_hz
    try:
        summary = replay_file(args.measurements, args.out, args.events, cfg, rate)
    except OSError as e:
        print(f"dps fusion replay: {e}", file=sys.stderr)
        return 2
    print(summary_json(summary))
    return 0


def _score(args: argparse.Namespace) -> int:
    from fusion_server.score import format_table, score_files

    try:
        res = score_files(args.truth, args.tracks, c=args.c, p=args.p, max_age_s=args.max_age_s,
                          truth_kinds=tuple(args.kinds.split(",")), include_entities=args.include_entities)
    except OSError as e:
        print(f"dps score: {e}", file=sys.stderr)
        return 2
    print(json.dumps(res, sort_keys=True) if args.json else format_table(res))
    return 0


def add_commands(subparsers) -> None:
    """Add ``fusion`` (run, replay) and ``score`` to the ``dps`` command."""
    fus = subparsers.add_parser(
        "fusion", help="fusion server: exact out-of-order multi-target tracking",
        description="Fuse Gaussian measurements (position, bearing, relpos) from all agents into tracks.",
    )
    fus.set_defaults(_parser=fus)
    sub = fus.add_subparsers(dest="fusion_command", metavar="SUBCOMMAND")
    run = sub.add_parser("run", help="run the fusion server on the bus",
                         description="Subscribe to dps/<site>/meas/**, publish tracks, events and status.")
    run.add_argument("--config", required=True, help="FusionConfig YAML/JSON (agent_id, site, bus, tracker, ...)")
    run.set_defaults(func=_run)
    rep = sub.add_parser(
        "replay", help="fuse a measurement file offline (file order = arrival order)",
        description="Read the measurements of a JSON Lines file or an MCAP recording (dps record, dps sim "
        "--record) in file order as arrival order; write every published Track "
        "state as JSON Lines. Deterministic: the clock is the measurement time. Prints a JSON summary "
        "(accepted, too late, rejected by reason).",
    )
    rep.add_argument("measurements", metavar="MEAS.jsonl|REC.mcap",
                     help="Measurement JSON Lines (other types skipped) or an MCAP recording (its measurement channels)")
    rep.add_argument("--out", required=True, metavar="TRACKS.jsonl", help="output Track JSON Lines")
    rep.add_argument("--events", metavar="EVENTS.jsonl", help="also write Event JSON Lines here")
    rep.add_argument("--config", help="TrackerConfig file, or a FusionConfig file (its 'tracker' section)")
    rep.add_argument("--rate-hz", type=float, default=None,
                     help="periodic publication rate on the measurement clock (default 10; 0 = on change only)")
    rep.set_defaults(func=_replay)

    sc = subparsers.add_parser(
        "score", help="score tracks against ground truth (GOSPA, RMSE, switches, NEES)",
        description="GOSPA (alpha=2, position only, mean over truth times), RMSE per truth object, track "
        "switches (CLEAR-MOT), false and missed track-seconds, average position NEES.",
    )
    sc.add_argument("--truth", required=True, metavar="TRUTH.jsonl", help="GroundTruth JSON Lines")
    sc.add_argument("--tracks", required=True, metavar="TRACKS.jsonl", help="Track JSON Lines")
    sc.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    sc.add_argument("--c", type=float, default=2.0, help="GOSPA cut-off distance, m (default 2)")
    sc.add_argument("--p", type=float, default=2.0, help="GOSPA order (default 2)")
    sc.add_argument("--max-age-s", type=float, default=1.0, help="ignore track states older than this, s")
    sc.add_argument("--kinds", default="person", help="comma-separated truth kinds to score (default person)")
    sc.add_argument("--include-entities", action="store_true", help="also score known-entity tracks")
    sc.set_defaults(func=_score)
