"""``dps router``: a Zenoh router (zenoh-python session in router mode) joining the machines of a site.

The official ``zenohd`` works as well with ``deploy/zenohd.json5``; both speak the same protocol.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading

from pydantic import BaseModel, ConfigDict, Field

from common.bus import BusConfig, open_session
from common.config import ConfigError, load_config

log = logging.getLogger("dps.router")


class RouterConfig(BaseModel):
    """Settings of ``dps router``."""

    model_config = ConfigDict(extra="forbid")

    bus: BusConfig = Field(
        default_factory=lambda: BusConfig(mode="router", listen=["tcp/127.0.0.1:7447"]),
        description="mode must be 'router'; listen on the endpoints agents connect to",
    )
    log_level: str = "INFO"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dps router", description=__doc__)
    _arguments(p)
    return run(p.parse_args(argv))


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="router config file (YAML/TOML, see deploy/router.yaml)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help="listen endpoint (repeatable), e.g. tcp/0.0.0.0:7447")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to join (repeatable)")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config, RouterConfig)
    except ConfigError as e:
        print(f"dps router: {e}", flush=True)
        return 2
    bus = cfg.bus.model_copy(update={"mode": "router"})
    if args.listen:
        bus = bus.model_copy(update={"listen": args.listen})
    if args.connect:
        bus = bus.model_copy(update={"connect": args.connect})
    BusConfig.model_validate(bus.model_dump())  # re-validate endpoints given on the command line
    logging.basicConfig(level=cfg.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with open_session(bus) as session:
        print(f"dps router {session.zid()} listening on {', '.join(bus.listen)}", flush=True)
        stop.wait()
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("router", help="run a Zenoh router for a site", description=__doc__)
    _arguments(p)
    p.set_defaults(func=run)
