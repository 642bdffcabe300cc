"""The ``dps`` command: one entry point, one subcommand per role.

Each package contributes its subcommands through ``<package>.cli.add_commands(subparsers)``, found through the
``dps.commands`` entry points of the installed package (pyproject.toml), so that this ground-floor module names
no module above it; heavy imports happen inside the command functions, so ``dps --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import re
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


#: what a help text must not show a user: reStructuredText roles and literals, citations of papers and issues
_ROLE = re.compile(r":(?:class|func|mod|meth|attr|data|obj|ref):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")
_CITE = r"(?:(?:paper|seed)s? )?0\d\d(?:[ ,]+(?:sec\.|section|Eq\.|Eqs\.|Fig\.|Table|Algorithm)? ?[\dIVX]+(?:\.\d+)*)*"
_CITE_ALONE = re.compile(r"\s*\((?:" + _CITE + r"|issues? \d+(?:[, ]+(?:item )?\d+)*)\)")
_CITE_LEAD = re.compile(r"\((?:" + _CITE + r"|issues? \d+(?:[, ]+(?:item )?\d+)*)[;,] *")
_CITE_TAIL = re.compile(r"[;,] *(?:" + _CITE + r"|issues? \d+(?:[, ]+(?:item )?\d+)*)\)")
_CITE_ANY = re.compile(r",?\s*(?:of |in |from )?(?:the )?(?:paper|seed)s? 0\d\d(?:[ ,]+(?:sec\.|section|Eq\.|Eqs\.|Fig\.|"
                       r"Table|Algorithm) ?[\dIVX]+(?:\.\d+)*)*|,?\s*\(?issues? \d+(?:[, ]+(?:item )?\d+)*\)?")
_EMPTY = re.compile(r"\s*\(\s*[,;]?\s*\)")
_BLOCK_ALONE = re.compile(r"(?m)^[ \t]*::[ \t]*\n?")  # a literal block's marker on its own line
_BLOCK_TAIL = re.compile(r"(?<=\S)::(?=[ \t]*$)", re.M)  # "the layout::" -> "the layout:"


def user_text(text: str | None) -> str | None:
    """A help text in user language: docstring markup (``x``, :class:`x`) shown as plain words, and the
    developers' citations ("paper 002 sec. 4.1", "issue 6") left out."""
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(1), text)
    text = _LITERAL.sub(lambda m: m.group(1), text)
    text = _CITE_ALONE.sub("", text)
    text = _CITE_LEAD.sub("(", text)
    text = _CITE_TAIL.sub(")", text)
    text = _CITE_ANY.sub("", text)  # what is left: "the GMM-HMMs of paper 002", "as in issue 6"
    text = _BLOCK_TAIL.sub(":", _BLOCK_ALONE.sub("", text))
    return _EMPTY.sub("", text)


def _clean(parser: argparse.ArgumentParser) -> None:
    """Every description, epilog and option help of ``parser`` and its sub-commands through :func:`user_text`."""
    parser.description = user_text(parser.description)
    parser.epilog = user_text(parser.epilog)
    for action in parser._actions:
        if isinstance(action.help, str):
            action.help = user_text(action.help)
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                choice.help = user_text(choice.help)
            for sub in {id(v): v for v in action.choices.values()}.values():
                _clean(sub)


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
    _clean(parser)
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
