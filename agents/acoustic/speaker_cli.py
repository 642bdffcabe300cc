"""``dps speaker enroll|identify|list|remove``: the speaker database from the command line (002 sec. 4.3)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# numpy, scipy and hmmlearn are imported inside the commands so that 'dps --help' stays fast.


def read_audio(path: str):
    """Mono float samples and rate of an audio file (channels averaged); ValueError naming the file."""
    import soundfile as sf
    try:
        x, fs = sf.read(path, dtype="float64", always_2d=True)
    except Exception as e:  # noqa: BLE001 - soundfile raises several types
        raise ValueError(f"{path}: cannot read audio ({e})") from None
    if x.shape[0] == 0:
        raise ValueError(f"{path}: audio file is empty")
    return x.mean(axis=1), int(fs)


def _db(args):
    from agents.acoustic.speaker.database import SpeakerDB
    return SpeakerDB(args.db, workers=getattr(args, "jobs", None), progress=_progress)


def _positive_int(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def _progress(done: int, total: int, what: str) -> None:
    """Enrollment progress on stderr (one line per stage, rewritten on a terminal)."""
    end = "\n" if done == total or not sys.stderr.isatty() else ""
    print(f"\r  {what}: {done}/{total}", end=end, file=sys.stderr, flush=True)


def _db_error():
    from agents.acoustic.speaker.database import SpeakerDBError
    return SpeakerDBError


def _fail(msg: str) -> int:
    print(f"dps speaker: error: {msg}", file=sys.stderr)
    return 2


def cmd_enroll(args) -> int:
    try:
        signals = [read_audio(f) for f in args.files]
        meta = _db(args).enroll(args.name, signals, sources=[str(Path(f).name) for f in args.files])
    except (ValueError, _db_error()) as e:
        return _fail(str(e))
    db = _db(args).load()
    cal = db.meta.get("calibration", {})
    print(f"enrolled {args.name}: {meta['n_utterances']} utterances, {meta['n_frames']} speech frames; "
          f"database {db.root} now has {len(db.names())} speaker(s), threshold {db.threshold:.3f} "
          f"({cal.get('score')}, calibration EER {cal.get('eer')})")
    return 0


def cmd_identify(args) -> int:
    try:
        db = _db(args).load()
        x, fs = read_audio(args.file)
        r = db.identify(x, fs, threshold=args.threshold)
    except (ValueError, _db_error()) as e:
        return _fail(str(e))
    if args.json:
        print(json.dumps({"speaker": r.name, "best": r.best, "score": r.score, "threshold": r.threshold,
                          "snr_db": r.snr_db, "scores": r.scores, "n_frames": r.n_frames}))
        return 0
    print(r.name)
    snr = "" if r.snr_db is None or args.threshold is not None else f" at SNR estimate {r.snr_db:.1f} dB"
    print(f"  best {r.best} score {r.score:.3f} threshold {r.threshold:.3f}{snr} ({r.n_frames} frames)")
    for name, s in sorted(r.scores.items(), key=lambda kv: -kv[1]):
        print(f"  {name:<20s} {s:8.3f}")
    return 0


def cmd_list(args) -> int:
    try:
        db = _db(args).load(require_speakers=False)
    except _db_error() as e:
        return _fail(str(e))
    if not db.names():
        print(f"no speakers enrolled in {db.root}")
        return 0
    cal = db.meta.get("calibration", {})
    by_snr = ", ".join(f"{t:.3f} at {x:.1f} dB" for x, t in zip(cal.get("copy_snr_db", []), cal.get("copy_thresholds", [])))
    print(f"{db.root}: threshold {db.threshold:.3f}" + (f" (by SNR estimate: {by_snr})" if by_snr else ""))
    if cal.get("eer") is not None:
        rule = (f"threshold at {100 * db.model_cfg.false_reject_target:g} % of the genuine trials rejected"
                if cal.get("rule") == "false_reject_target" else "threshold at the equal-error point")
        print(f"  calibration: equal error rate {100 * cal['eer']:.1f} % over {len(cal.get('genuine', []))} genuine "
              f"and {len(cal.get('impostor', []))} impostor trials; {rule}")
    for n in db.names():
        m = db.meta["speakers"][n]
        print(f"  {n:<20s} {m['n_utterances']} utterances  {m['n_frames']:6d} frames  enrolled {m['enrolled_utc']}")
    return 0


def cmd_remove(args) -> int:
    try:
        _db(args).remove(args.name)
    except (ValueError, _db_error()) as e:
        return _fail(str(e))
    print(f"removed {args.name}")
    return 0


def add_commands(subparsers) -> None:
    """Add ``speaker`` with sub-commands enroll, identify, list, remove to the ``dps`` subparsers."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--db", default=None, metavar="DIR",
                        help="speaker database directory (default $DPS_SPEAKER_DB or ~/.local/share/dps/speakers)")
    p = subparsers.add_parser("speaker", help="enroll and identify speakers (MFCC + HMM, open set)",
                              description="Speaker identification with one GMM-HMM per enrolled speaker "
                                          "(paper 002 sec. 4.3). Voices below the calibrated threshold are 'unknown'.")
    sub = p.add_subparsers(dest="speaker_cmd", metavar="COMMAND", required=True)
    e = sub.add_parser("enroll", parents=[common], help="enroll NAME from audio files (five acquisitions)",
                       description="Train the model of NAME from several recordings (the paper uses five) "
                                   "and recalibrate the open-set threshold. Re-enrolling NAME replaces it.")
    e.add_argument("name", help="speaker name (letters, digits, _ - .)")
    e.add_argument("files", nargs="+", metavar="FILE", help="audio files (wav/flac), one acquisition each")
    e.add_argument("--jobs", type=_positive_int, default=None, metavar="N",
                   help="processes that train the models (default: all CPUs; the models are the same)")
    e.set_defaults(func=cmd_enroll)
    i = sub.add_parser("identify", parents=[common], help="print the speaker of FILE or 'unknown'",
                       description="Score FILE against every enrolled speaker; print the best name, or "
                                   "'unknown' when its score is below the threshold, then all scores.")
    i.add_argument("file", metavar="FILE")
    i.add_argument("--threshold", type=float, default=None, help="override the calibrated threshold (nats/frame)")
    i.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    i.set_defaults(func=cmd_identify)
    ls = sub.add_parser("list", parents=[common], help="list enrolled speakers",
                        description="List enrolled speakers with their metadata.")
    ls.set_defaults(func=cmd_list)
    r = sub.add_parser("remove", parents=[common], help="remove NAME from the database",
                       description="Remove NAME and recalibrate the threshold.")
    r.add_argument("name")
    r.set_defaults(func=cmd_remove)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m agents.acoustic.speaker_cli speaker ...``)."""
    parser = argparse.ArgumentParser(prog="dps")
    add_commands(parser.add_subparsers(dest="cmd", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
