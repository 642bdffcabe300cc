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
    """The database at ``--db``: an existing one keeps its method (GMM-UBM or HMM); a new one is made with
    ``--method`` (default ``ubm``, the one that holds in a room; ``dvector``: the GMM-UBM fused with d-vectors)."""
    from agents.acoustic.speaker.database import SpeakerDB, default_db_dir
    from agents.acoustic.speaker.room_db import RoomSpeakerDB, UBMSpeakerConfig, is_room_db
    root = Path(args.db) if args.db else default_db_dir()
    method = getattr(args, "method", None)
    if is_room_db(root) or (not (root / "meta.json").exists() and method in ("ubm", "dvector")):
        cfg = UBMSpeakerConfig.for_backend("dvector") if method == "dvector" else None
        return RoomSpeakerDB(root, cohort=getattr(args, "cohort", None), cfg=cfg, progress=_progress)
    return SpeakerDB(root, workers=getattr(args, "jobs", None), progress=_progress)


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


def _dvector_error():
    from agents.acoustic.speaker.dvector import DvectorUnavailable
    return DvectorUnavailable


def _fail(msg: str) -> int:
    print(f"dps speaker: error: {msg}", file=sys.stderr)
    return 2


AUDIO_SUFFIXES = (".wav", ".flac", ".ogg")


def _batch(directory: str) -> dict[str, list[str]]:
    """``{speaker: [files]}`` from DIR with one folder per speaker (the folder's name is the speaker's)."""
    d = Path(directory)
    if not d.is_dir():
        raise ValueError(f"--batch {directory}: not a directory")
    out = {p.name: sorted(str(f) for f in p.iterdir() if f.suffix.lower() in AUDIO_SUFFIXES)
           for p in sorted(d.iterdir()) if p.is_dir()}
    out = {k: v for k, v in out.items() if v}
    if not out:
        raise ValueError(f"--batch {directory}: no speaker folder with audio files ({', '.join(AUDIO_SUFFIXES)})")
    return out


def cmd_enroll(args) -> int:
    import time
    try:
        if args.batch:
            if args.name or args.files:
                raise ValueError("give either NAME FILE... or --batch DIR, not both")
            groups = _batch(args.batch)
        else:
            if not args.name or not args.files:
                raise ValueError("give NAME FILE... (or --batch DIR with one folder per speaker)")
            groups = {args.name: args.files}
        n_files = sum(len(v) for v in groups.values())
        speakers = {}
        for k, (name, files) in enumerate(groups.items()):
            speakers[name] = ([read_audio(f) for f in files], [str(Path(f).name) for f in files])
            _progress(k + 1, len(groups), f"reading audio ({n_files} files)")
        t0 = time.perf_counter()
        metas = _db(args).enroll_many(speakers)
    except (ValueError, _db_error(), _dvector_error()) as e:
        return _fail(str(e))
    dt = time.perf_counter() - t0
    db = _db(args).load()
    cal = db.meta.get("calibration", {})
    for name, meta in metas.items():
        print(f"enrolled {name}: {meta['n_utterances']} utterances, {meta['n_frames']} speech frames")
    print(f"database {db.root} now has {len(db.names())} speaker(s), threshold {db.threshold:.3f} "
          f"({cal.get('score', 'S-norm')}, calibration EER {cal.get('eer')}); calibrated once, {dt:.1f} s")
    return 0


def _ident_json(path: str, r) -> dict:
    return {"file": path, "speaker": r.name, "best": r.best, "score": r.score, "threshold": r.threshold,
            "snr_db": r.snr_db, "scores": r.scores, "n_frames": r.n_frames, "status": getattr(r, "status", "ok")}


def cmd_identify(args) -> int:
    try:
        db = _db(args).load()
    except (ValueError, _db_error(), _dvector_error()) as e:
        return _fail(str(e))
    if len(args.files) == 1:
        try:
            x, fs = read_audio(args.files[0])
            r = db.identify(x, fs, threshold=args.threshold)
        except (ValueError, _db_error(), _dvector_error()) as e:
            return _fail(str(e))
        if args.json:
            print(json.dumps(_ident_json(args.files[0], r)))
            return 0
        print(r.name)
        snr = "" if r.snr_db is None or args.threshold is not None else f" at SNR estimate {r.snr_db:.1f} dB"
        print(f"  best {r.best} score {r.score:.3f} threshold {r.threshold:.3f}{snr} ({r.n_frames} frames)")
        for name, s in sorted(r.scores.items(), key=lambda kv: -kv[1]):
            print(f"  {name:<20s} {s:8.3f}")
        return 0
    # many files: one row (or one JSON line) each, progress on stderr; a bad file is a row, not an exit
    width = max(len(f) for f in args.files)
    if not args.json:
        print(f"{'file':<{width}s}  {'speaker':<18s} {'best':<18s} {'score':>8s} {'threshold':>9s} {'frames':>6s}")
    bad = 0
    for k, f in enumerate(args.files):
        try:
            x, fs = read_audio(f)
            r = db.identify(x, fs, threshold=args.threshold)
        except ValueError as e:
            bad += 1
            print(json.dumps({"file": f, "error": str(e)}) if args.json else f"{f:<{width}s}  error: {e}")
            continue
        finally:
            _progress(k + 1, len(args.files), "identifying")
        if args.json:
            print(json.dumps(_ident_json(f, r)), flush=True)
        else:
            print(f"{f:<{width}s}  {r.name:<18s} {str(r.best):<18s} {r.score:8.3f} {r.threshold:9.3f} "
                  f"{r.n_frames:6d}", flush=True)
    return 0 if bad == 0 else 1


def cmd_list(args) -> int:
    try:
        db = _db(args).load(require_speakers=False)
    except _db_error() as e:
        return _fail(str(e))
    if not db.names():
        print(f"no speakers enrolled in {db.root}")
        return 0
    cal = db.meta.get("calibration", {})
    if db.meta.get("method") == "gmm-ubm":
        fused = (f", fused with Resemblyzer d-vectors (S-norm, weight {db.cfg.dvector_weight:g})"
                 if db.cfg.backend == "dvector" else "")
        print(f"{db.root}: GMM-UBM speaker models (cohort of {db.meta['cohort']['voices']} voices), "
              f"threshold {db.threshold:.3f} ({db.cfg.score_norm.upper()}-norm{fused})")
        if cal.get("eer") is not None:
            fr = cal.get("false_reject")
            print(f"  calibration on room copies: equal error rate {100 * cal['eer']:.1f} % over "
                  f"{len(cal['genuine'])} genuine and {len(cal['impostor'])} impostor trials; threshold at "
                  + (f"the balance of {100 * cal['false_reject_target']:g} % genuine rejected and "
                     f"{100 * cal['false_accept_target']:g} % impostors accepted"
                     if cal.get("false_reject_target") else
                     f"{100 * cal['false_accept_target']:g} % of the cohort's impostor trials accepted")
                  + (f", {100 * fr:.1f} % of the genuine trials rejected" if fr is not None else ""))
        for n in db.names():
            m = db.meta["speakers"][n]
            print(f"  {n:<20s} {m['n_utterances']} utterances  {m['n_frames']:6d} frames  enrolled {m['enrolled_utc']}")
        return 0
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
                              description="Speaker identification, open set: GMM-UBM models enrolled with room-simulated "
                                          "copies and normalised against a cohort of never-enrolled voices (default), "
                                          "or one GMM-HMM per speaker (paper 002 sec. 4.3, --method hmm). Voices "
                                          "below the calibrated threshold are 'unknown'; clips where the WebRTC VAD "
                                          "finds too little speech say so.")
    sub = p.add_subparsers(dest="speaker_cmd", metavar="COMMAND", required=True)
    e = sub.add_parser("enroll", parents=[common], help="enroll NAME from audio files, or every speaker of --batch DIR",
                       description="Train the model of NAME from several recordings (the paper uses five) "
                                   "and recalibrate the open-set threshold. Re-enrolling NAME replaces it.")
    e.add_argument("name", nargs="?", help="speaker name (letters, digits, _ - .)")
    e.add_argument("files", nargs="*", metavar="FILE", help="audio files (wav/flac), one acquisition each")
    e.add_argument("--batch", metavar="DIR", default=None,
                   help="enroll every speaker of DIR (one folder per speaker, named after it) and calibrate once")
    e.add_argument("--method", choices=("ubm", "dvector", "hmm"), default="ubm",
                   help="models of a NEW database: 'ubm' (GMM-UBM with room-simulated enrollment copies and "
                        "cohort normalisation, default), 'dvector' (the same fused with Resemblyzer d-vectors; "
                        "needs the 'voice' extra: pip install -e '.[voice]') or 'hmm' (the GMM-HMMs of paper "
                        "002); an existing database keeps its method")
    e.add_argument("--cohort", metavar="FILE", default=None,
                   help="cohort file of a NEW ubm database (default: the shipped one, "
                        "agents/acoustic/speaker/cohort/README.md)")
    e.add_argument("--jobs", type=_positive_int, default=None, metavar="N",
                   help="processes that train the models (default: all CPUs; the models are the same)")
    e.set_defaults(func=cmd_enroll)
    i = sub.add_parser("identify", parents=[common], help="print the speaker of each FILE, 'unknown' or 'too little speech'",
                       description="Score each FILE against every enrolled speaker; print the best name, or "
                                   "'unknown' when its score is below the threshold, then all scores.")
    i.add_argument("files", nargs="+", metavar="FILE", help="audio files; several: one table row (or JSON line) each")
    i.add_argument("--threshold", type=float, default=None, help="override the calibrated threshold (nats/frame)")
    i.add_argument("--json", action="store_true", help="print one JSON object per file instead of text")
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
