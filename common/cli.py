"""The ``dps`` command: one entry point, one subcommand per role.

Each package contributes its subcommands through ``<package>.cli.add_commands(subparsers)``, found through the
``dps.commands`` entry points of the installed package (pyproject.toml), so that this ground-floor module names
no module above it; heavy imports happen inside the command functions, so ``dps --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from importlib.metadata import entry_points

from common.logs import FORMATS, configure, take_format_flag

#: Entry-point group of the sub-command modules (pyproject.toml ``[project.entry-points."dps.commands"]``).
COMMAND_GROUP = "dps.commands"


def command_modules() -> list[str]:
    """The modules whose ``add_commands(subparsers)`` build ``dps``, in the order of their entry-point names
    (a ``<group>.sim`` module extends the group its ``<group>`` module created)."""
    eps = sorted(entry_points(group=COMMAND_GROUP), key=lambda ep: ep.name)
    return [ep.value for ep in eps]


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
    parser.add_argument("--log-format", choices=FORMATS, default=None,
                        help="text lines (default) or one JSON object per line, for this process and the ones it "
                        "starts (accepted anywhere on the command line; or DPS_LOG_FORMAT=json)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = command_modules()
    if not modules:
        parser.epilog = "No sub-commands are registered: install DPS (bash deploy/install.sh) to get them."
    for name in modules:
        importlib.import_module(name).add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        argv = take_format_flag(list(sys.argv[1:] if argv is None else argv))
    except ValueError as e:
        print(f"dps: {e}", file=sys.stderr)
        return 2
    configure()  # the format now; each process sets its level and names itself once its config is read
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
