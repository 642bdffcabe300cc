"""The simulator's commands of the ``dps acoustic`` group: ``train`` (the localization network on a simulated
grid, 002 Fig. 9) and ``prepare`` (the disk caches a simulated acoustic agent starts from).

They render simulated rooms, so they live with the simulator; :func:`add_commands` adds them to the group that
agents/acoustic/cli.py creates (entry point "acoustic.sim" after "acoustic", pyproject.toml). Heavy imports
happen inside the command functions.
"""

from __future__ import annotations

import argparse
import sys


def cmd_train(args) -> int:
    import numpy as np

    from agents.acoustic.array import load_array_yaml
    from agents.acoustic.offline import fit_model
    from agents.sim.acoustic_tools import make_dataset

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
    from common.progress import Progress

    try:
        sc = load_scenario(args.scenario)
        ids = args.array_id or [a.id for a in sc.sensors.arrays]
        world = World(sc, 0)
        for array_id in ids:
            t = time.monotonic()
            with Progress(array_id, final_line=False) as shown:  # a bar on a terminal, periodic lines in a log
                SceneRenderer(world, array_id, quiet=True, progress=shown.set_text)
            print(f"{array_id}: ready in {time.monotonic() - t:.1f} s", file=sys.stderr, flush=True)
    except (ScenarioError, ValueError, KeyError, VoiceSynthesisError) as exc:
        print(f"\ndps acoustic prepare: {exc}", file=sys.stderr)
        return 2
    return 0


def _group_commands(subparsers, group: str):
    """The sub-command action of the ``dps <group>`` parser, or None when that group is not there."""
    parser = subparsers.choices.get(group)
    if parser is None:
        return None
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return None


def add_commands(subparsers) -> None:
    """Add ``train`` and ``prepare`` to the ``dps acoustic`` group (nothing when the acoustic agent is absent)."""
    sub = _group_commands(subparsers, "acoustic")
    if sub is None:
        return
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

    _list_after(sub, "locate", ("train", "prepare"))


def _list_after(sub, anchor: str, names: tuple[str, ...]) -> None:
    """List ``names`` right after ``anchor`` in the group's --help (the order before they moved here)."""
    rows = sub._choices_actions
    moved = [r for r in rows if r.dest in names]
    rest = [r for r in rows if r.dest not in names]
    at = next((i + 1 for i, r in enumerate(rest) if r.dest == anchor), len(rest))
    rows[:] = rest[:at] + moved + rest[at:]
