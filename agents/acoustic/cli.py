"""``dps acoustic``: locate (offline, WAV -> JSON Lines measurements), train (the NN), run (agent),
record (tracks' beamformed audio from the bus -> WAV)."""

from __future__ import annotations

import importlib.util
import sys


def fix_to_measurement(fix, array, agent: str, seq: int, t_offset: float = 0.0):
    """A localization Fix -> a ``common.messages.Measurement`` with one Detection."""
    import numpy as np

    from common.messages import Detection, Measurement, Pose2D

    attrs = {k: v for k, v in fix.attrs.items() if k != "nn_delays"}
    det = Detection(kind=fix.kind, z=np.asarray(fix.z, dtype=np.float64), R=np.asarray(fix.R, dtype=np.float64),
                    attrs=attrs)
    return Measurement(agent=agent, seq=seq, t=float(fix.t + t_offset),
                       sensor=Pose2D(array.x_m, array.y_m, array.heading_rad), detections=[det],
                       attrs={"array": array.array_id, "source": "acoustic"})


def _loc_config(args):
    from agents.acoustic.localize import LocalizerConfig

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
    from agents.acoustic.localize import Localizer
    from agents.acoustic.sources import FileAudioSource, SourceError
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
    print(f"{seq} measurements from {loc.frames_seen} frames ({loc.frames_active} active, "
          f"{loc.rejected} incoherent)", file=sys.stderr)
    return 0


def cmd_train(args) -> int:
    import numpy as np

    from agents.acoustic.array import load_array_yaml
    from agents.acoustic.nn import fit_model
    from agents.acoustic.training import make_dataset

    try:
        if args.scenario:
            from agents.sim.acoustics import acoustic_array_config, room_box
            from agents.sim.scenario import load_scenario

            sc = load_scenario(args.scenario)
            array = acoustic_array_config(sc, args.array_id or sc.sensors.arrays[0].id)
            origin, dims = room_box(sc)
            rt60 = sc.room.rt60_s if args.rt60 is None else args.rt60
        else:
            if not (args.array and args.room):
                raise ValueError("give --scenario NAME, or --array ARRAY.yaml with --room X Y Z")
            array = load_array_yaml(args.array)
            origin, dims = np.zeros(2), tuple(args.room)
            rt60 = 0.45 if args.rt60 is None else args.rt60
        F, T, meta = make_dataset(array, dims, rt60, spacing_m=args.grid, range_min_m=args.range_min,
                                  range_max_m=args.range_max, n_virtual=args.virtual, signal_s=args.signal_s,
                                  snr_db=args.snr, origin_xy=origin, pair_config=args.pair_config,
                                  signal=args.signal, quiet=False)
        if len(F) < 20:
            raise ValueError(f"only {len(F)} training samples: enlarge the grid/range")
        model = fit_model(F, T, array.sample_rate_hz, args.pair_config, algo=args.algo, n_hidden=args.hidden,
                          meta=meta, epochs=args.epochs)
    except (ValueError, KeyError) as exc:
        print(f"dps acoustic train: {exc}", file=sys.stderr)
        return 2
    model.save(args.out)
    print(f"wrote {args.out}: {len(F)} samples, validation mean error {model.meta['val_mean_error_m']:.3f} m, "
          f"bearing sd {np.rad2deg(model.sigma_bearing_rad):.2f} deg, range sd {100 * model.sigma_range_rel:.0f} %",
          file=sys.stderr)
    return 0


def cmd_prepare(args) -> int:
    """Fill the disk caches a simulated acoustic agent needs (voices, absorption, room impulse responses)."""
    import time

    from agents.sim.acoustics import SceneRenderer, VoiceSynthesisError
    from agents.sim.scenario import ScenarioError, load_scenario
    from agents.sim.world import World

    try:
        sc = load_scenario(args.scenario)
        ids = args.array_id or [a.id for a in sc.sensors.arrays]
        world = World(sc, 0)
        for array_id in ids:
            t = time.monotonic()
            last = [""]

            def show(text: str, array_id=array_id) -> None:
                if text != last[0]:
                    last[0] = text
                    print(f"\r{array_id}: {text}\033[K", end="", file=sys.stderr, flush=True)

            SceneRenderer(world, array_id, quiet=True, progress=show)
            print(f"\r{array_id}: ready in {time.monotonic() - t:.1f} s\033[K", file=sys.stderr, flush=True)
    except (ScenarioError, ValueError, KeyError, VoiceSynthesisError) as exc:
        print(f"\ndps acoustic prepare: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_run(args) -> int:
    from agents.acoustic.main import main

    return main(["--config", args.config])


def add_commands(subparsers) -> None:
    """Add ``acoustic`` (locate, train, run, and beamform when present) to the dps subparsers."""
    p = subparsers.add_parser("acoustic", help="static acoustic agent: localization with a circular array",
                              description="32-microphone circular array localization (paper 002 sec. 4.1): "
                                          "MCSP TDOA, geometric or neural-network localization.")
    p.set_defaults(_parser=p)
    sub = p.add_subparsers(dest="acoustic_cmd", metavar="COMMAND")

    lo = sub.add_parser("locate", help="localize sounds in a multichannel WAV/FLAC, print JSON Lines",
                        description="One Measurement (JSON Lines, common/messages.py) per localized frame "
                                    "window; 'position' when the range is observable, else 'bearing'.")
    lo.add_argument("file", metavar="FILE.wav")
    lo.add_argument("--array", required=True, metavar="ARRAY.yaml", help="array geometry, pose, sample rate")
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

    tr = sub.add_parser("train", help="train the localization network on a simulated grid (002 Fig. 9)",
                        description="Render a grid of emitter positions (plus virtual shifted positions) in "
                                    "the room, extract the 8 MCSP delays, train the tanh MLP (Rprop or LM).")
    tr.add_argument("--scenario", default=None, help="take room, RT60 and array from a scenario")
    tr.add_argument("--array-id", default=None, help="array in the scenario (default: the first)")
    tr.add_argument("--array", default=None, metavar="ARRAY.yaml", help="array file (without --scenario)")
    tr.add_argument("--room", nargs=3, type=float, default=None, metavar=("X", "Y", "Z"), help="shoebox (m)")
    tr.add_argument("--rt60", type=float, default=None, help="s (default: scenario's, or 0.45)")
    tr.add_argument("--grid", type=float, default=0.5, help="grid spacing (m)")
    tr.add_argument("--range-min", type=float, default=1.0)
    tr.add_argument("--range-max", type=float, default=5.0)
    tr.add_argument("--virtual", type=int, default=4, help="virtual shifted positions per grid point")
    tr.add_argument("--signal", choices=["speech", "noise"], default="speech")
    tr.add_argument("--signal-s", type=float, default=1.0, help="seconds rendered per grid point")
    tr.add_argument("--snr", type=float, default=20.0, help="dB")
    tr.add_argument("--pair-config", type=int, default=5, help="Table 1 configuration of the 8 inputs")
    tr.add_argument("--algo", choices=["rprop", "lm"], default="rprop")
    tr.add_argument("--hidden", type=int, default=12, help="hidden tanh units")
    tr.add_argument("--epochs", type=int, default=None, help="Rprop epochs / LM iterations")
    tr.add_argument("--out", required=True, metavar="MODEL.npz")
    tr.set_defaults(func=cmd_train)

    pr = sub.add_parser("prepare", help="fill the caches a simulated acoustic agent starts from",
                        description="Synthesise the scenario's voices (espeak-ng) and compute its rooms' "
                                    "impulse responses once (cached under $DPS_CACHE_DIR or ~/.cache/dps), so "
                                    "that simulated acoustic agents start in seconds.")
    pr.add_argument("--scenario", required=True, help="scenario name or YAML")
    pr.add_argument("--array-id", action="append", help="array id (repeatable; default: every array)")
    pr.set_defaults(func=cmd_prepare)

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
