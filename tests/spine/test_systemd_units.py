"""deploy/systemd/ (issue 22): one unit per process, each running a real `dps` command of this repository as the
dedicated user, restarting on failure, with the config file of a shipped sample."""

from __future__ import annotations

import configparser
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
UNITS = ROOT / "deploy" / "systemd"


def _unit(path: Path) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=True, interpolation=None, delimiters=("=",))
    cp.optionxform = str  # systemd keys are case-sensitive
    cp.read_string(path.read_text())
    return cp


def test_every_process_has_a_unit_running_a_real_command():
    from common.cli import build_parser

    names = sorted(p.name for p in UNITS.glob("*.service"))
    assert names == ["dps-acoustic@.service", "dps-fusion.service", "dps-monitor.service", "dps-robot@.service",
                     "dps-router.service", "dps-vision@.service"]
    for name in names:
        u = _unit(UNITS / name)
        svc = u["Service"]
        assert svc["User"] == "dps" and svc["Restart"] == "on-failure" and float(svc["RestartSec"]) > 0, name
        assert u["Install"]["WantedBy"] == "multi-user.target", name
        argv = shlex.split(svc["ExecStart"])
        assert argv[0] == "/opt/dps/.venv/bin/dps", name
        args = [a.replace("%i", "x1") for a in argv[1:]]
        ns = build_parser().parse_args(args)  # a real sub-command with real flags (SystemExit otherwise)
        config = Path(ns.config)
        assert config.parent == Path("/etc/dps"), name
        kind = config.stem.split("-")[0]
        assert (ROOT / "deploy" / f"{kind}.yaml").is_file(), f"{name}: no sample deploy/{kind}.yaml"
        assert ("%i" in svc["ExecStart"]) == name.endswith("@.service"), name  # templates: one agent per id
