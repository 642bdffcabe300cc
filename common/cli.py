"""The ``dps`` command: one entry point, one subcommand per role.

Each package contributes its subcommands through ``<package>.cli.add_commands(subparsers)``; heavy imports
happen inside the command functions, so ``dps --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

#: Packages whose ``cli.add_commands`` adds subcommands, in --help order.
COMMAND_MODULES = (
    "common.router",
    "agents.sim.demo",
    "agents.sim.cli",
    "fusion_server.cli",
    "agents.acoustic.cli",
    "agents.sim.acoustic_cli",
    "agents.acoustic.speaker_cli",
    "agents.vision.cli",
    "agents.robot.cli",
    "agents.sim.robot_cli",
    "fusion_server.monitor.cli",
)


def module_exists(name: str) -> bool:
    """Whether module ``name`` is installed (without importing it; a missing parent package counts as no)."""
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dps",
        description="DPS - Distributed Perception System for intelligent surveillance. "
        "Run 'dps demo' for the whole system simulated on this machine.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        if not module_exists(name):
            continue  # a part that has not landed yet
        importlib.import_module(name).add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        # 'dps' alone, or 'dps GROUP' without its subcommand: show the relevant help.
        (getattr(args, "_parser", None) or parser).print_help()
        return 0 if args.command is None else 2
    return int(func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
