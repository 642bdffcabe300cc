"""``dps sim``: list scenarios, render them offline, or run one live with its simulated agents.

    dps sim list
    dps sim check [NAME|FILE ...]
    dps sim snapshot --scenario NAME --t S --out FILE.png
    dps sim render --scenario NAME --out DIR [--seed N] [--camera ID] [--duration S] [--format avi|png]
    dps sim --scenario NAME [--seed N] [--speed X | --fast] [--record DIR]
"""

from __future__ import annotations

import argparse
import json


def _list(args: argparse.Namespace) -> int:
    from agents.sim.scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        sc = load_scenario(name)
        sensors = ", ".join(sc.sensor_ids())
        print(f"{name:18s} {sc.duration_s:5.0f} s  {len(sc.intruders)} intruder(s)  sensors: {sensors}")
        if args.verbose and sc.description:
            print(f"{'':18s} {sc.description.strip()}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from agents.sim.checks import check_world
    from agents.sim.scenario import ScenarioError, list_scenarios
    from agents.sim.world import World

    bad = 0
    for name in args.scenario or list_scenarios():
        try:
            problems = check_world(World(name, args.seed))
        except ScenarioError as exc:
            problems = [str(exc)]
        bad += bool(problems)
        print(f"{name}: {'ok' if not problems else str(len(problems)) + ' problem(s)'}")
        for p in problems:
            print(f"  - {p}")
    return 1 if bad else 0


def _snapshot(args: argparse.Namespace) -> int:
    import cv2

    from agents.sim.scenario import ScenarioError
    from agents.sim.snapshot import snapshot
    from agents.sim.world import World

    try:
        world = World(args.scenario, args.seed)
    except ScenarioError as exc:
        print(f"dps sim snapshot: {exc}")
        return 2
    if not 0.0 <= args.t <= world.duration_s:
        print(f"dps sim snapshot: --t {args.t} outside the scenario (0..{world.duration_s:g} s)")
        return 2
    if not cv2.imwrite(args.out, snapshot(world, args.t)):
        print(f"dps sim snapshot: cannot write {args.out}")
        return 2
    print(f"wrote {args.out}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from agents.sim.offline import render_scenario
    from agents.sim.scenario import ScenarioError

    try:
        meta = render_scenario(args.scenario, args.out, seed=args.seed, cameras=args.camera,
                               duration_s=args.duration, fps=args.fps, fmt=args.format, t0_unix=args.t0,
                               audio=not args.no_audio, quiet=args.quiet)
    except (ScenarioError, KeyError) as exc:
        print(f"dps sim render: {exc}")
        return 2
    for cid, m in meta["cameras"].items():
        print(f"{cid}: {m['frames']} frames at {m['fps']:g} fps, {1e3 * m['render_s_per_frame']:.1f} ms/frame "
              f"-> {json.dumps(m['files'])}")
    print(f"truth: {meta['truth_lines']} lines -> {args.out}/truth.jsonl; arrays: {list(meta['arrays']) or 'none'}")
    return 0


def _sim(args: argparse.Namespace) -> int:
    if not getattr(args, "run_scenario", None):
        args._parser.print_help()
        return 2
    from agents.sim.runner import run

    args.scenario = args.run_scenario
    return run(args)


def add_commands(subparsers) -> None:
    from agents.sim.runner import add_run_arguments

    p = subparsers.add_parser(
        "sim", help="simulator: list/render scenarios or run one live with simulated agents",
        description="Run a scenario live (--scenario NAME): publish ground truth on the bus and spawn the "
                    "simulated agents as separate processes. Or one of the subcommands below: list the scenarios, "
                    "check them, picture one instant (snapshot), render one to files.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__, allow_abbrev=False)
    add_run_arguments(p)
    p.set_defaults(func=_sim, _parser=p)
    sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")

    pl = sub.add_parser("list", help="list the shipped scenarios", description="List the shipped scenarios.")
    pl.add_argument("-v", "--verbose", action="store_true", help="also print descriptions")
    pl.set_defaults(func=_list)

    pc = sub.add_parser("check", help="check scenarios: bodies clear of walls, boxes and each other",
                        description="Sample each scenario and report bodies that leave the room, walk into "
                                    "boxes or collide, and sensors placed outside the room. Exit code 1 on "
                                    "any problem.")
    pc.add_argument("scenario", nargs="*", help="scenario names or YAML paths (default: all shipped)")
    pc.add_argument("--seed", type=int, default=0, help="seed (speeds vary by a few per cent with it)")
    pc.set_defaults(func=_check)

    ps = sub.add_parser("snapshot", help="picture of a scenario at one instant: plan + camera images",
                        description="Write a PNG with the site plan seen from above (room, boxes, paths, "
                                    "people, robot, sensors) beside every camera's image at time --t.")
    ps.add_argument("--scenario", required=True, help="scenario name or YAML path")
    ps.add_argument("--t", type=float, default=5.0, metavar="S", help="scenario time, s (default 5)")
    ps.add_argument("--out", required=True, metavar="PNG", help="output image")
    ps.add_argument("--seed", type=int, default=0, help="seed")
    ps.set_defaults(func=_snapshot)

    pr = sub.add_parser("render", help="render a scenario to files (video, calibration, masks, truth, audio)",
                        description="Render a scenario offline for agent benchmarks: per camera an MJPG "
                                    "video (or PNG frames), calibration YAML and mask PNGs; truth JSON Lines; "
                                    "the arrays' WAV files when the acoustic renderer is present. "
                                    "See agents/sim/offline.py for the layout.")
    pr.add_argument("--scenario", required=True, help="scenario name or YAML path")
    pr.add_argument("--out", required=True, metavar="DIR", help="output directory")
    pr.add_argument("--seed", type=int, default=0, help="world and noise seed")
    pr.add_argument("--camera", action="append", metavar="ID", help="only this camera (repeatable)")
    pr.add_argument("--duration", type=float, metavar="S", help="render only the first S seconds")
    pr.add_argument("--fps", type=float, help="frame rate (default: the camera's)")
    pr.add_argument("--format", choices=["avi", "png"], default="avi", help="video container (default avi)")
    pr.add_argument("--t0", type=float, default=0.0, metavar="UNIX_S", help="UNIX time of scenario start in truth")
    pr.add_argument("--no-audio", action="store_true", help="skip the acoustic rendering")
    pr.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    pr.set_defaults(func=_render)
