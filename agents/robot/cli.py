"""``dps robot ...``: run the robot agent; offline closed-loop simulation and path planning (no bus)."""

from __future__ import annotations

import argparse


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("robot", help="mobile robot agent (holonomic drive, go-to-intruder, recognition, voice)",
                              description="Mobile robot agent commands.")
    p.set_defaults(_parser=p)
    sub = p.add_subparsers(dest="robot_command", metavar="SUBCOMMAND")

    run = sub.add_parser("run", help="run the robot agent on the bus",
                         description="Run the mobile robot agent (simulated drive and senses) on the Zenoh bus. "
                                     "Subscribes to tracks and robot/<id>/cmd; publishes pose measurements, "
                                     "ground truth of its true pose, replies, events and close-ups.")
    run.add_argument("--config", required=True, help="RobotConfig file (YAML or TOML)")
    run.set_defaults(func=_run)

    send = sub.add_parser("send", help="send one command to a robot and print its replies",
                          description="Publish a RobotCommand on dps/<site>/robot/<robot>/cmd and print every "
                                      "RobotReply for its request id until done, failed or refused.")
    send.add_argument("action", help="goto_track | goto_point | patrol | stop | estop | home | nudge | verify_voice")
    send.add_argument("--args", default="{}", help='JSON arguments, e.g. \'{"track_id": 3}\'')
    send.add_argument("--robot", default="robot", help="robot id (its agent_id)")
    send.add_argument("--site", default="default")
    send.add_argument("--connect", action="append", default=[], help="Zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    send.add_argument("--sender", default="monitor", help="sender id (must be on the robot's allow-list)")
    send.add_argument("--request-id", default=None, help="request id (default: a fresh uuid)")
    send.add_argument("--timeout-s", type=float, default=120.0)
    send.set_defaults(func=_send)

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


def _run(args) -> int:
    from agents.robot.main import RobotConfig, run
    from common.config import ConfigError, load_config
    try:
        cfg = load_config(args.config, RobotConfig)
    except ConfigError as e:
        print(e)
        return 2
    return run(cfg)


def _send(args) -> int:
    import json
    import queue
    import time
    import uuid

    from common import codec
    from common.bus import BusConfig, Keys, open_session
    from common.messages import RobotCommand, RobotReply
    try:
        cmd_args = json.loads(args.args)
    except json.JSONDecodeError as e:
        print(f"error: --args is not JSON: {e}")
        return 2
    keys = Keys(args.site)
    rid = args.request_id or uuid.uuid4().hex[:12]
    replies: queue.Queue = queue.Queue()
    session = open_session(BusConfig(mode="peer", connect=args.connect))
    try:
        def on_reply(sample) -> None:
            try:
                msg = codec.decode(sample.payload.to_bytes(), RobotReply)
            except codec.MessageError as e:
                print(f"(bad reply ignored: {e})")
                return
            if msg.request_id == rid:
                replies.put(msg)

        sub = session.declare_subscriber(keys.robot_reply(args.robot), on_reply)
        time.sleep(0.5)  # let the subscription propagate
        session.put(keys.robot_cmd(args.robot), codec.encode(RobotCommand(
            request_id=rid, sender=args.sender, t=time.time(), action=args.action, args=cmd_args)))
        print(f"sent {args.action} {cmd_args} as request {rid}")
        deadline = time.monotonic() + args.timeout_s
        while time.monotonic() < deadline:
            try:
                r = replies.get(timeout=0.5)
            except queue.Empty:
                continue
            print(f"{r.state:>9}  progress {r.progress:4.2f}  {r.detail}")
            if r.state in ("done", "failed", "refused"):
                return 0 if r.state == "done" else 1
        print("timeout: no final reply")
        sub.undeclare()
        return 1
    finally:
        session.close()


def _plan(args) -> int:
    from agents.robot.planner import PlannerConfig, build_grid, path_length, plan_path
    from agents.robot.sim_io import site_from_world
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

    from agents.robot.behaviours import TrackView
    from agents.robot.drive import DriveConfig
    from agents.robot.simloop import ClosedLoop
    from agents.robot.sim_io import site_from_world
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
