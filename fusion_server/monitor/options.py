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
