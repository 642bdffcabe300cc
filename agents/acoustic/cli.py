"""``dps acoustic``: locate (offline, WAV -> JSON Lines measurements), run (agent), record (tracks'
beamformed audio from the bus -> WAV), beamform (a WAV toward a point).

The commands that render simulated rooms, ``train`` (the localization network on a simulated grid) and
``prepare`` (the caches of a simulated agent), are the simulator's: agents/sim/acoustic_cli.py adds them to
this group (its entry point "acoustic.sim" sorts after this module's "acoustic", pyproject.toml)."""

from __future__ import annotations

import importlib.util
import sys


def _loc_config(args):
    from agents.acoustic.settings import LocalizerConfig

    data = {}
    if args.config:
        from common.config import read_mapping

        data = read_mapping(args.config)
        data = data.get("localizer", data)
    for k in ("method", "frame_strategy", "rho", "frame_len", "pair_config", "window_s", "nn_model",
              "source_height_m", "tdoa_sigma_floor_samples"):
        v = getattr(args, k, None)
        if v is not None:
            data[k] = v
    return LocalizerConfig.model_validate(data)


def cmd_locate(args) -> int:
    from agents.acoustic.array import load_array_yaml
    from agents.acoustic.localization.localize import Localizer
    from agents.acoustic.measurements import fix_to_measurement
    from agents.acoustic.interface import SourceError
    from agents.acoustic.sources import FileAudioSource
    from common.codec import to_json_line

    try:
        array = load_array_yaml(args.array)
        cfg = _loc_config(args)
        src = FileAudioSource(args.file, array, block=cfg.frame_len * 4, t0_unix=args.t0)
        loc = Localizer(array, cfg)
    except (ValueError, SourceError) as exc:
        print(f"dps acoustic locate: {exc}", file=sys.stderr)
        return 2
    seq = 0
    out = sys.stdout
    while True:
        x, t = src.read_block()
        fixes = loc.finish() if x is None else loc.process(x, t)
        for f in fixes:
            out.write(to_json_line(fix_to_measurement(f, array, args.agent or array.array_id, seq)) + "\n")
            seq += 1
        if x is None:
            break
    out.flush()
    why = ", ".join(f"{k}: {n}" for k, n in sorted(loc.no_fix.items()))
    print(f"{seq} measurements from {loc.frames_seen} frames ({loc.frames_active} active, "
          f"{loc.rejected} windows without a fix{' - ' + why if why else ''})", file=sys.stderr)
    return 0


def cmd_check(args) -> int:
    """Localize FILE like ``locate`` and score every fix against the truth file (agents/acoustic/check.py)."""
    import json

    from agents.acoustic.array import load_array_yaml
    from agents.acoustic.check import load_truth, match, score_fix, summary
    from agents.acoustic.interface import SourceError
    from agents.acoustic.localization.localize import Localizer
    from agents.acoustic.measurements import fix_to_measurement
    from agents.acoustic.sources import FileAudioSource

    try:
        array = load_array_yaml(args.array)
        cfg = _loc_config(args)
        truth = load_truth(args.truth, array)
        src = FileAudioSource(args.file, array, block=cfg.frame_len * 4, t0_unix=args.t0)
        loc = Localizer(array, cfg)
    except (OSError, ValueError, SourceError) as exc:
        print(f"dps acoustic check: {exc}", file=sys.stderr)
        return 2
    rows, unmatched = [], 0
    if not args.json:
        print(f"{'t_s':>8} {'kind':>8} {'bearing':>8} {'truth':>8} {'err_deg':>8} {'sigma':>8} {'NEES':>8}")
    while True:
        x, t = src.read_block()
        for f in (loc.finish() if x is None else loc.process(x, t)):
            m = fix_to_measurement(f, array, array.array_id, len(rows))
            ev = match(m.t, truth, args.slack)
            if ev is None:
                unmatched += 1
                continue
            r = score_fix(m, ev, array)
            rows.append(r)
            if args.json:
                print(json.dumps(r))
            else:
                print(f"{r['t_s']:8.2f} {r['kind']:>8} {r['bearing_deg']:8.2f} {r['truth_deg']:8.2f} "
                      f"{r['err_deg']:8.2f} {r['sigma_deg']:8.2f} {r['nees']:8.2f}")
        if x is None:
            break
    s = summary(rows)
    s.update(unmatched=unmatched, no_fix=dict(loc.no_fix))
    if args.json:
        print(json.dumps({"summary": s}))
    elif rows:
        print(f"{s['fixes']} fixes ({unmatched} outside the truth's events): bearing error median "
              f"{s['median_err_deg']:.2f} deg, mean {s['mean_err_deg']:.2f} deg; claimed sigma median "
              f"{s['median_sigma_deg']:.2f} deg; NEES per dof {s['nees_per_dof']:.2f} (1 if honest), "
              f"{100 * s['inside_95']:.0f} % inside the 95 % gate; no fix: {s['no_fix'] or 'none'}")
    else:
        print(f"no fix matched the truth ({unmatched} outside its events; no fix: {s['no_fix'] or 'none'})")
    return 0


def cmd_run(args) -> int:
    from agents.acoustic.main import main

    return main(["--config", args.config])


def add_commands(subparsers) -> None:
    """Add ``acoustic`` (locate, run, record, and beamform when present) to the dps subparsers."""
    p = subparsers.add_parser("acoustic", help="static acoustic agent: localization with a microphone array",
                              description="Microphone array localization (paper 002 sec. 4.1; any array: "
                                          "deploy/arrays/): MCSP TDOA, geometric or neural-network localization.")
    p.set_defaults(_parser=p)
    sub = p.add_subparsers(dest="acoustic_cmd", metavar="COMMAND")

    lo = sub.add_parser("locate", help="localize sounds in a multichannel WAV/FLAC, print JSON Lines",
                        description="One Measurement (JSON Lines, common/messages.py) per localized frame "
                                    "window; 'position' when the range is observable, else 'bearing'.")
    lo.add_argument("file", metavar="FILE.wav")
    lo.add_argument("--array", required=True, metavar="ARRAY.yaml",
                    help="array geometry, pose, sample rate (samples: deploy/arrays/)")
    lo.add_argument("--method", choices=["geometric", "nn"], default=None, help="default geometric")
    lo.add_argument("--nn-model", dest="nn_model", default=None, metavar="MODEL.npz", help="for --method nn")
    lo.add_argument("--config", default=None, metavar="F.yaml", help="LocalizerConfig YAML (or key 'localizer')")
    lo.add_argument("--frame-strategy", dest="frame_strategy", choices=["first", "max_energy", "average", "every"])
    lo.add_argument("--rho", type=float, default=None, help="MCSP exponent 0..1 (002 Eq. 5)")
    lo.add_argument("--frame-len", dest="frame_len", type=int, default=None, help="samples")
    lo.add_argument("--pair-config", dest="pair_config", type=int, default=None,
                    help="002 Table 1 configuration 1-8, 0 = all pairs of the 16")
    lo.add_argument("--window", dest="window_s", type=float, default=None, help="localization window (s)")
    lo.add_argument("--source-height", dest="source_height_m", type=float, default=None, help="m")
    lo.add_argument("--t0", type=float, default=0.0, help="UNIX time of the first sample (default 0)")
    lo.add_argument("--agent", default=None, help="agent id in the messages (default: array id)")
    lo.set_defaults(func=cmd_locate)

    ch = sub.add_parser("check", help="localize a WAV and score the fixes against a truth file (error, "
                        "sigma, NEES)", description="Consistency check of the published covariances on your "
                        "own recording: per fix the bearing error, the claimed sigma and the NEES, then the "
                        "mean NEES per degree of freedom (1 if honest). Truth: JSON Lines {t_s, t1_s, x_m, "
                        "y_m} (site frame) or {t_s, t1_s, bearing_deg} (sensor frame); dps sim render's "
                        "<array>_events.jsonl is one (agents/acoustic/check.py).")
    ch.add_argument("file", metavar="FILE.wav")
    ch.add_argument("--array", required=True, metavar="ARRAY.yaml", help="array geometry, pose, sample rate")
    ch.add_argument("--truth", required=True, metavar="T.jsonl", help="truth events (JSON Lines)")
    ch.add_argument("--config", default=None, metavar="F.yaml", help="LocalizerConfig YAML (or key 'localizer')")
    ch.add_argument("--source-height", dest="source_height_m", type=float, default=None, help="m")
    ch.add_argument("--t0", type=float, default=0.0, help="time of the first sample in the truth's clock (s)")
    ch.add_argument("--slack", type=float, default=0.1, help="a fix this close to an event's span is its (s)")
    ch.add_argument("--json", action="store_true", help="JSON Lines out (one per fix, then the summary)")
    ch.set_defaults(func=cmd_check)

    ru = sub.add_parser("run", help="run the acoustic agent (publishes Measurements on the bus)",
                        description="The static acoustic agent process: source -> localization -> bus.")
    ru.add_argument("--config", required=True, metavar="F.yaml", help="AcousticAgentConfig YAML")
    ru.set_defaults(func=cmd_run)

    from agents.acoustic import record_cli

    record_cli.add_commands(sub)

    try:
        have_bf = importlib.util.find_spec("agents.acoustic.beamform_cli") is not None
    except ModuleNotFoundError:
        have_bf = False
    if have_bf:
        from agents.acoustic import beamform_cli

        beamform_cli.add_commands(sub)
