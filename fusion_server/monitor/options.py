"""The command-line options of the monitor, shared by ``dps monitor`` (``cli.py``) and
``python -m fusion_server.monitor.server``; argparse only, so ``dps --help`` stays fast and neither of the two
imports the other."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``dps monitor`` (shared with ``python -m fusion_server.monitor.server``)."""
    p.add_argument("--config", help="monitor config YAML/TOML (site, bus, operators, site_plan, robot_id, ...)")
    p.add_argument("--port", type=int, help="HTTP port (default 8080)")
    p.add_argument("--bind", help="HTTP bind address (default 127.0.0.1)")
    p.add_argument("--site-plan", help="scenario (agents/sim/scenarios/*.yaml) or site YAML drawn on the map")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="Zenoh endpoint to connect to (repeatable)")


DESCRIPTION = (
    "Serve the DPS monitoring station: a web page with the site map, fused tracks, raw measurements, images, "
    "agents' health, the event timeline and robot control (operators only). Binds to 127.0.0.1 unless told "
    "otherwise; every asset is served locally."
)


def add_user_parser(p: argparse.ArgumentParser, func: object) -> None:
    """``dps monitor user add|list|remove`` under the ``monitor`` parser (``func(args)`` runs it)."""
    roles = ("operator", "viewer")
    sub = p.add_subparsers(dest="monitor_cmd", metavar="{user}")
    u = sub.add_parser("user", help="named accounts of the monitor (operator: may command the robot; viewer)",
                       description="Named accounts of the monitor, kept in a users file next to the monitor "
                       "config (monitor_users.json, or the config's users_file; mode 0600); passwords hashed "
                       "with argon2id. The password is read from stdin (one line) or, on a terminal, prompted.")
    usub = u.add_subparsers(dest="user_cmd", required=True, metavar="{add,list,remove}")
    for name, help_ in (("add", "add a user, or set a user's password and role"),
                        ("list", "list the users and their roles"), ("remove", "remove a user")):
        q = usub.add_parser(name, help=help_, description=help_)
        if name != "list":
            q.add_argument("name")
        if name == "add":
            q.add_argument("--role", choices=roles, required=True)
        q.add_argument("--config", dest="user_config", help="the monitor config (the users file is next to it)")
        q.add_argument("--users", help="the users file itself (overrides --config)")
        q.set_defaults(func=func)
