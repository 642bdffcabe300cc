"""How a command-line tool joins the bus (``dps record``, ``dps play``, ``dps robot send``, ``dps acoustic
record``): a config file (NodeConfig) or flags, like every process.

``--config F`` gives ``agent_id``, ``site``, ``bus`` (with ``tls``), ``clock`` (it may name the site file); flags
override it. Without a ``bus`` section: ``--connect`` endpoints (default ``tcp/127.0.0.1:7447``, the local router),
or with ``--pki DIR`` the secured router at ``--connect tls/HOST:PORT`` with the certificate
``DIR/<agent id>.crt``: the router grants rights by that name, so give ``--agent-id`` the name of a certificate
issued with the role the tool needs (``recorder``, ``player``, or ``operator`` for robot commands and audio:
``dps pki issue guard1 --role operator --dir DIR``).
"""

from __future__ import annotations

import argparse
from typing import Any

from common.config import ConfigError, read_mapping, validate
from common.node import NodeConfig

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def add_bus_arguments(p: argparse.ArgumentParser, default_id: str) -> None:
    p.add_argument("--config", metavar="FILE", help="a process config (agent_id, site, bus, clock) in YAML or TOML")
    p.add_argument("--site", help="site id: keys dps/<site>/... (default: the config's, else 'default')")
    p.add_argument("--agent-id", help=f"this process's id on the bus (default: the config's, else '{default_id}')")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"router endpoint (repeatable; default {DEFAULT_CONNECT})")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on (repeatable)")
    p.add_argument("--pki", metavar="DIR", help="join the secured router with the certificate DIR/<agent id>.crt "
                   "of the site PKI (needs one --connect tls/HOST:PORT)")
    p.add_argument("--insecure", action="store_true", help="plain bus on purpose (development; no TLS warning)")


def node_config(args: argparse.Namespace, default_id: str, **fields: Any) -> NodeConfig:
    """The NodeConfig of ``args`` (config file, then flags). Raises ConfigError naming the field."""
    data: dict[str, Any] = read_mapping(args.config) if args.config else {}
    source = args.config or "<flags>"
    data.update(fields)
    data.setdefault("agent_id", default_id)
    if args.agent_id:
        data["agent_id"] = args.agent_id
    if args.site:
        data["site"] = args.site
    if args.pki:
        from common.pki import client_bus

        if not args.connect or len(args.connect) != 1 or args.listen:
            raise ConfigError(source, [("--pki", "needs exactly one --connect tls/HOST:PORT and no --listen")])
        data["bus"] = client_bus(args.pki, str(data["agent_id"]), args.connect[0])
    elif args.connect or args.listen or "bus" not in data:
        bus = dict(data.get("bus") or {})
        bus.setdefault("mode", "peer")
        bus["connect"] = list(args.connect or ([] if args.listen else [DEFAULT_CONNECT]))
        bus["listen"] = list(args.listen or [])
        data["bus"] = bus
    if args.insecure:
        data["bus"] = {**data["bus"], "insecure": True}
    return validate(data, NodeConfig, source)
