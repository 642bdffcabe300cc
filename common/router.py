"""``dps router``: a Zenoh router (zenoh-python session in router mode) joining the machines of a site.

The official ``zenohd`` works as well with ``deploy/zenohd.json5``; both speak the same protocol.

Secured (``dps router --pki DIR --site SITE``, or a config with ``bus.tls`` and ``access_control``): the router
listens on ``tls/host:port`` only, accepts only peers presenting a certificate signed by the site CA (mutual
TLS), and enforces Zenoh access control by certificate common name from the roster ``dps pki issue`` keeps
(the role table is :mod:`common.acl`): default deny, each process may publish only its own keys.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from common.bus import BusConfig, TlsConfig, check_name, open_session
from common import logs
from common.config import ConfigError, load_config

log = logging.getLogger("dps.router")


class AccessControlConfig(BaseModel):
    """Who may publish and subscribe what (common/acl.py), by certificate common name."""

    model_config = ConfigDict(extra="forbid")

    roster: Path | None = Field(None, description="roster.yaml of the site PKI (written by dps pki issue)")
    principals: dict[str, list[str]] = Field(
        default_factory=dict, description="more certificate names -> roles, besides (or instead of) the roster")

    @model_validator(mode="after")
    def _some(self) -> AccessControlConfig:
        if self.roster is None and not self.principals:
            raise ValueError("give a roster (DIR/roster.yaml) or principals {name: [roles]}")
        return self

    def principals_all(self) -> dict[str, list[str]]:
        """The roster's principals, then the inline ones (an inline name replaces the roster's)."""
        from common import pki

        out = pki.load_roster(self.roster) if self.roster is not None else {}
        return {**out, **self.principals}


class RouterConfig(BaseModel):
    """Settings of ``dps router``."""

    model_config = ConfigDict(extra="forbid")

    site: str = Field("default", description="the site whose keys (dps/<site>/...) the access control governs")
    bus: BusConfig = Field(
        default_factory=lambda: BusConfig(mode="router", listen=["tcp/127.0.0.1:7447"]),
        description="mode must be 'router'; listen on the endpoints agents connect to",
    )
    access_control: AccessControlConfig | None = Field(
        None, description="Zenoh access control by certificate common name (needs bus.tls)")
    log_level: str = "INFO"

    @model_validator(mode="after")
    def _acl_needs_tls(self) -> RouterConfig:
        check_name(self.site, "site")
        if self.access_control is not None and self.bus.tls is None:
            raise ValueError("access_control needs bus.tls: without certificates no peer has a name to match")
        return self


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dps router", description=__doc__)
    _arguments(p)
    return run(p.parse_args(argv))


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="router config file (YAML/TOML, see deploy/router.yaml)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="listen endpoint (repeatable), e.g. tcp/0.0.0.0:7447 (with --pki: tls/0.0.0.0:7447)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to join (repeatable)")
    p.add_argument("--pki", metavar="DIR", help="secure the router with the site PKI in DIR: TLS with DIR/ca.crt and "
                   "DIR/<name>.crt/.key, access control from DIR/roster.yaml")
    p.add_argument("--name", default="router", help="the router's certificate name in --pki DIR (default: router)")
    p.add_argument("--site", help="site id the access control governs (default: the config's, else 'default')")


def _configure(args: argparse.Namespace) -> RouterConfig:
    cfg = load_config(args.config, RouterConfig)
    update: dict = {}
    bus = cfg.bus.model_dump()
    bus["mode"] = "router"
    if args.listen:
        bus["listen"] = args.listen
    if args.connect:
        bus["connect"] = args.connect
    if getattr(args, "pki", None):
        d = Path(args.pki)
        bus["tls"] = TlsConfig(ca=d / "ca.crt", cert=d / f"{args.name}.crt", key=d / f"{args.name}.key").model_dump()
        bus["insecure"] = False
        if not args.listen and all(not e.startswith("tls/") for e in bus["listen"]):
            bus["listen"] = ["tls/127.0.0.1:7447"]
        if cfg.access_control is None:
            update["access_control"] = {"roster": d / "roster.yaml"}
    if getattr(args, "site", None):
        update["site"] = args.site
    data = {**cfg.model_dump(), **update, "bus": bus}
    try:
        return RouterConfig.model_validate(data)  # re-validate what the command line changed
    except ValidationError as e:
        problems = [(".".join(str(x) for x in err["loc"]), err["msg"]) for err in e.errors()]
        raise ConfigError(args.config or "<command line>", problems) from None


def run(args: argparse.Namespace) -> int:
    from common import acl, pki

    try:
        cfg = _configure(args)
        if cfg.bus.tls is not None:
            cfg.bus.tls.check_files()
        rules = None
        if cfg.access_control is not None:
            rules = acl.zenoh_access_control(cfg.site, cfg.access_control.principals_all())
    except (ConfigError, pki.PkiError, ValueError) as e:
        print(f"dps router: {e}", flush=True)
        return 2
    bus = cfg.bus
    logs.configure(cfg.log_level, process="router", agent="router")
    if bus.tls is not None and rules is None:
        log.warning("router: TLS without access_control: every holder of a site certificate may publish and read "
                    "everything")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with open_session(bus, access_control=rules) as session:
        acl_note = f", access control for {len(cfg.access_control.principals_all())} names on site '{cfg.site}'" \
            if rules is not None else ""
        print(f"dps router {session.zid()} listening on {', '.join(bus.listen)}{acl_note}", flush=True)
        stop.wait()
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("router", help="run a Zenoh router for a site", description=__doc__)
    _arguments(p)
    p.set_defaults(func=run)
