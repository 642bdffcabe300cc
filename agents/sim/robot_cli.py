"""``dps robot plan`` and ``dps robot sim``: the robot's planner and offline closed loop on a scenario's world.

Simulator tools (no bus): they read the site map, the robot's home and the intruders' walks from the simulated
world of a scenario. They are added to the ``dps robot`` group of ``agents/robot/cli.py`` (which must be
registered first: entry point "robot.sim" after "robot", pyproject.toml), so that the robot agent's own modules never import
the simulator.
"""

from __future__ import annotations

import argparse


def _robot_subcommands(subparsers) -> argparse._SubParsersAction:
    """The sub-command action of the ``dps robot`` group already added to ``subparsers``."""
    robot = subparsers.choices.get("robot")
    if robot is None:
        raise RuntimeError("agents.sim.robot_cli extends 'dps robot': add_commands of agents.robot.cli must run first")
    return next(a for a in robot._actions if isinstance(a, argparse._SubParsersAction))


def add_commands(subparsers) -> None:
    sub = _robot_subcommands(subparsers)

    plan = sub.add_parser("plan", help="plan a path on a scenario's site map (offline)",
                          description="A* path (8-connected, inflated by the robot radius, smoothed) between two "
                                      "points of a scenario's site map; prints the waypoints.")
    plan.add_argument("--scenario", required=True, help="shipped scenario name or YAML path")
    plan.add_argument("--from", dest="start", required=True, help="start x,y in metres")
    plan.add_argument("--to", dest="goal", required=True, help="goal x,y in metres")
    plan.add_argument("--t", type=float, default=0.0, help="scenario time for the box positions (s)")
    plan.set_defaults(func=_plan)

    sim = sub.add_parser("sim", help="offline closed loop: go to a walking person (no bus)",
                         description="Simulated drive with wheel slip + pose correction + behaviours against a "
                                     "scenario intruder; prints a table of time, distance to the person, speed, "
                                     "pose error and state.")
    sim.add_argument("--scenario", default="robot_pursuit", help="shipped scenario name or YAML path")
    sim.add_argument("--person", default=None, help="intruder id (default: the first)")
    sim.add_argument("--duration-s", type=float, default=40.0)
    sim.add_argument("--seed", type=int, default=0)
    sim.set_defaults(func=_sim)


def _xy(s: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y in metres, got {s!r}") from None
    return x, y


def _plan(args) -> int:
    from agents.robot.offline import PlannerConfig, build_grid, path_length, plan_path
    from agents.sim.robot_io import site_from_world
    from agents.sim.world import World
    try:
        start, goal = _xy(args.start), _xy(args.goal)
    except argparse.ArgumentTypeError as e:
        print(f"error: {e}")
        return 2
    world = World(args.scenario)
    cfg = PlannerConfig()
    grid = build_grid(site_from_world(world, args.t), cfg.resolution_m, cfg.robot_radius_m + cfg.margin_m)
    path = plan_path(grid, start, goal)
    if path is None:
        print(f"no path from {start} to {goal}")
        return 1
    print(f"path of {len(path)} points, {path_length(path):.2f} m:")
    for x, y in path:
        print(f"  {x:7.2f} {y:7.2f}")
    return 0


def _sim(args) -> int:
    import numpy as np

    from agents.robot.offline import ClosedLoop, DriveConfig, TrackView
    from agents.sim.robot_io import site_from_world
    from agents.sim.world import World

    world = World(args.scenario, args.seed)
    if world.robot is None or not world.scenario.intruders:
        print(f"scenario {args.scenario!r} needs a robot and an intruder")
        return 2
    pid = args.person or world.scenario.intruders[0].id
    h = world.robot.home
    loop = ClosedLoop(site_from_world(world, 0.0), (h.x_m, h.y_m, h.heading_rad), [], DriveConfig(seed=args.seed),
                      seed=args.seed)
    rng = np.random.default_rng(args.seed)
    print(f"{'t_s':>6} {'dist_m':>7} {'speed':>6} {'pose_err_m':>10} {'odo_err_m':>9}  state")
    started = False
    n = int(args.duration_s / loop.dt_s)
    for k in range(n):
        t = loop.t_s
        people = {p.id: p for p in world.people_at(t)}
        p = people.get(pid)
        if p is not None and k % 2 == 0:  # a 10 Hz fused track of the person from truth + 5 cm noise
            x = np.array([p.x_m, p.y_m, p.vx_mps, p.vy_mps]) + np.r_[rng.normal(0, 0.05, 2), 0, 0]
            loop.beh.on_track(TrackView(1, t, x, "confirmed", t))
            if not started:
                loop.beh.goto_track(1)
                started = True
        loop.step()
        if k % 20 == 0 and p is not None:
            tp = loop.drive.true_pose()
            d = float(np.hypot(p.x_m - tp[0], p.y_m - tp[1]))
            e = float(np.hypot(*(loop.pose.pose()[:2] - tp[:2])))
            o = float(np.hypot(*(loop.drive.odometry()[:2] - tp[:2])))
            print(f"{t:6.1f} {d:7.2f} {loop.log.speed[-1]:6.2f} {e:10.3f} {o:9.3f}  {loop.beh.status.state} "
                  f"{loop.beh.status.detail}")
    return 0
