"""``dps monitor``: the monitoring station (web page for security staff, live from the bus)."""

from __future__ import annotations

import argparse

from fusion_server.monitor.options import DESCRIPTION, add_arguments, add_user_parser


def _run(args: argparse.Namespace) -> int:
    from fusion_server.monitor.server import run  # heavy imports (fastapi, zenoh) only when used

    return run(args)


def _user(args: argparse.Namespace) -> int:
    from fusion_server.monitor.accounts import user_command  # argon2 only when used

    return user_command(args)


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``monitor`` (and ``monitor user add|list|remove``) to the ``dps`` command."""
    p = subparsers.add_parser(
        "monitor",
        help="serve the monitoring station web page (map, images, agents, events, robot control)",
        description=DESCRIPTION,
    )
    add_arguments(p)
    p.set_defaults(func=_run)
    add_user_parser(p, _user)
