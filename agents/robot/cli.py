"""``dps robot ...``: run the robot agent, send it a command.

The simulator's offline robot tools (``dps robot plan``, ``dps robot sim``: path planning and a closed loop on a
scenario's world, no bus) are added to this group by ``agents/sim/robot_cli.py``: this module never imports the
simulator."""

from __future__ import annotations


def add_commands(subparsers) -> None:
    from common.bus_args import add_bus_arguments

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
    send.add_argument("action", help="goto_track | goto_point | patrol | stop | estop | home | nudge | verify_voice "
                                     "| look_at")
    send.add_argument("--args", default="{}", help='JSON arguments, e.g. \'{"track_id": 3}\'')
    send.add_argument("--robot", default="robot", help="robot id (its agent_id)")
    add_bus_arguments(send, default_id="robot-cli")  # --site, --connect, --pki DIR --agent-id NAME (an operator)
    send.add_argument("--sender", default=None,
                      help="sender id the robot checks against its allow-list (default: --agent-id, else monitor)")
    send.add_argument("--request-id", default=None, help="request id (default: a fresh uuid)")
    send.add_argument("--timeout-s", type=float, default=120.0)
    send.set_defaults(func=_send)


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
    from common.bus import Keys, open_session
    from common.bus_args import node_config
    from common.config import ConfigError
    from common.messages import RobotCommand, RobotReply
    try:
        cmd_args = json.loads(args.args)
    except json.JSONDecodeError as e:
        print(f"error: --args is not JSON: {e}")
        return 2
    try:
        cfg = node_config(args, "robot-cli")
    except ConfigError as e:
        print(f"dps robot send: {e}")
        return 2
    sender = args.sender or (cfg.agent_id if args.agent_id or args.pki else "monitor")
    keys = Keys(cfg.site)
    rid = args.request_id or uuid.uuid4().hex[:12]
    replies: queue.Queue = queue.Queue()
    try:
        session = open_session(cfg.bus)
    except Exception as e:  # no router, a refused certificate: said in words, not a traceback
        print(f"dps robot send: cannot join the bus: {e}")
        return 2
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
            request_id=rid, sender=sender, t=time.time(), action=args.action, args=cmd_args)))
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
