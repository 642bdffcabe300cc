"""Config files fail at start naming file, field and reason; every subcommand has --help; sample configs load."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from common.cli import build_parser
from common.config import ConfigError, load_config
from common.node import NodeConfig
from tests.conftest import ROOT, child_env


def run_dps(*args: str, timeout_s: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "common.cli", *args], capture_output=True, text=True,
                          env=child_env(), cwd=ROOT, timeout=timeout_s)


@pytest.mark.parametrize(
    "text, field, reason",
    [
        ("agent_id: a\nbus: {mode: banana}\n", "bus.mode", "Input should be 'peer', 'client' or 'router'"),
        ("agent_id: a\nbus: {connect: ['127.0.0.1:7447']}\n", "bus.connect", "not a Zenoh endpoint"),
        ("agent_id: a\nstatus_period_s: -1\n", "status_period_s", "greater than 0.01"),
        ("agent_id: a\ncolour: red\n", "colour", "Extra inputs are not permitted"),
        ("site: x\n", "agent_id", "Field required"),
        ("agent_id: 'a/b'\n", "agent_id", "may only contain"),
        ("agent_id: a\nclock: {servers: [x], samples: 0}\n", "clock.samples", "greater than or equal to 1"),
    ],
)
def test_broken_config_names_file_field_and_reason(tmp_path, text, field, reason):
    path = tmp_path / "agent.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(path, NodeConfig)
    msg = str(e.value)
    assert str(path) in msg and f"field '{field}'" in msg and reason in msg, msg


def test_unparseable_and_missing_files_name_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("agent_id: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml.*not valid YAML"):
        load_config(bad, NodeConfig)
    with pytest.raises(ConfigError, match="nope.toml.*cannot read"):
        load_config(tmp_path / "nope.toml", NodeConfig)
    toml = tmp_path / "ok.toml"
    toml.write_text('agent_id = "t1"\n[bus]\nmode = "client"\nconnect = ["tcp/127.0.0.1:7447"]\n')
    assert load_config(toml, NodeConfig).bus.mode == "client"


def test_process_with_broken_config_exits_with_the_reason(tmp_path):
    path = tmp_path / "router.yaml"
    path.write_text("bus: {mode: router, listen: [nowhere]}\n")
    r = run_dps("router", "--config", str(path))
    assert r.returncode == 2
    assert "router.yaml" in r.stdout and "bus.listen" in r.stdout and "not a Zenoh endpoint" in r.stdout


def _subcommands(parser) -> dict:
    for a in parser._actions:
        if a.__class__.__name__ == "_SubParsersAction":
            return a.choices
    return {}


def test_dps_help_lists_every_subcommand_and_each_has_help(capsys):
    top = run_dps("--help")  # the installed entry point, in its own process
    assert top.returncode == 0
    parser = build_parser()
    commands = _subcommands(parser)
    assert {"router", "demo"} <= set(commands)
    for name, sub in commands.items():
        assert name in top.stdout, f"'dps --help' does not list {name}"
        for path in [[name], *([name, s] for s in _subcommands(sub))]:
            with pytest.raises(SystemExit) as e:
                build_parser().parse_args([*path, "--help"])
            out = capsys.readouterr().out
            assert e.value.code == 0 and out.startswith("usage: dps " + " ".join(path)), (path, out[:200])


#: sample file-name prefix -> ("module:ConfigClass", agent kind of its pluggable ``source:``, if any)
SAMPLE_MODELS = {
    "router": ("common.router:RouterConfig", None),
    "fusion": ("fusion_server.service:FusionConfig", None),
    "monitor": ("fusion_server.monitor.server:MonitorConfig", None),
    "vision": ("agents.vision.main:VisionAgentConfig", "vision"),
    "acoustic": ("agents.acoustic.main:AcousticAgentConfig", "acoustic"),
    "robot": ("agents.robot.main:RobotConfig", "robot"),
    "node": ("common.node:NodeConfig", None),
    "site": ("common.site_file:SiteFile", None),
    "array": ("agents.acoustic.array:ArrayConfig", None),  # deploy/arrays/*.yaml
    "calibration": ("agents.vision.omnicam:OmniCameraModel", None),
}


def validate_sample(path: Path) -> object:
    """Load a ``deploy/`` sample with the model of the process it is for (by the file name's first word:
    ``vision-cam2.yaml`` -> the vision agent), its plugin ``source:`` section (``type: sim``) validated by
    its plugin as the agent does at start. Raises ConfigError or PluginError naming the file and field."""
    import importlib

    from agents.plugins import PluginError, PluginSourceConfig, resolve
    from common.config import load_config

    prefix = "array" if path.parent.name == "arrays" else path.stem.split("-")[0].split("_")[0]
    assert prefix in SAMPLE_MODELS, f"{path}: no config model for '{prefix}' (known: {sorted(SAMPLE_MODELS)})"
    target, kind = SAMPLE_MODELS[prefix]
    module, cls = target.split(":")
    cfg = load_config(path, getattr(importlib.import_module(module), cls))
    source = getattr(cfg, "source", None)
    if kind is not None and isinstance(source, PluginSourceConfig):
        try:
            resolve(kind, source)
        except PluginError as e:
            raise AssertionError(f"{path}: {e}") from None
    return cfg


def test_every_sample_config_in_deploy_is_valid():
    files = sorted((ROOT / "deploy").rglob("*.yaml"))
    assert files, "no sample configs"
    for f in files:
        validate_sample(Path(f))  # raises naming the file and the field


def test_site_file_fills_what_a_process_config_does_not_say(tmp_path):
    """One site file (issue 22): site, router endpoints, NTP servers and certificates stated once; a key the
    process states itself wins; a broken or missing site file names the field."""
    from common.config import ConfigError, load_config
    from common.router import RouterConfig
    from fusion_server.service import FusionConfig

    (tmp_path / "site.yaml").write_text(
        "site: warehouse\nconnect: ['tls/10.0.0.1:7447']\nlisten: ['tls/0.0.0.0:7447']\n"
        "ntp_servers: ['10.0.0.1:123']\npki: pki\n")
    (tmp_path / "fusion.yaml").write_text("agent_id: fusion\nsite_file: site.yaml\n")
    cfg = load_config(tmp_path / "fusion.yaml", FusionConfig)
    assert cfg.site == "warehouse" and cfg.clock.servers == ["10.0.0.1:123"]
    assert cfg.bus.mode == "client" and cfg.bus.connect == ["tls/10.0.0.1:7447"]
    assert cfg.bus.tls is not None and cfg.bus.tls.cert == (tmp_path / "pki" / "fusion.crt").resolve()
    (tmp_path / "router.yaml").write_text("site_file: site.yaml\nbus: {mode: router}\n")
    r = load_config(tmp_path / "router.yaml", RouterConfig)
    assert r.bus.listen == ["tls/0.0.0.0:7447"] and r.bus.tls.cert.name == "router.crt"
    assert r.access_control is not None and r.site == "warehouse"
    # the process's own keys win
    (tmp_path / "own.yaml").write_text("agent_id: fusion\nsite_file: site.yaml\nsite: other\n"
                                       "clock: {servers: ['127.0.0.1:9123']}\n")
    own = load_config(tmp_path / "own.yaml", FusionConfig)
    assert own.site == "other" and own.clock.servers == ["127.0.0.1:9123"] and own.bus.tls is not None
    # errors name the field
    (tmp_path / "missing.yaml").write_text("agent_id: fusion\nsite_file: nowhere.yaml\n")
    with pytest.raises(ConfigError) as e:
        load_config(tmp_path / "missing.yaml", FusionConfig)
    assert e.value.problems[0][0] == "site_file" and "nowhere.yaml" in str(e.value)
    (tmp_path / "bad_site.yaml").write_text("site: warehouse\nconect: ['tcp/1.2.3.4:7447']\n")
    (tmp_path / "bad.yaml").write_text("agent_id: fusion\nsite_file: bad_site.yaml\n")
    with pytest.raises(ConfigError) as e:
        load_config(tmp_path / "bad.yaml", FusionConfig)
    assert e.value.problems[0][0] == "site_file.conect", e.value.problems


def test_samples_share_one_site_file_and_agree():
    """Every process sample of deploy/ (and of deploy/two-machines/) names its directory's site file, so they all
    agree on the site; the two-machine example ships every file its configs name (other than /etc/dps)."""
    import yaml as _yaml

    for d in (ROOT / "deploy", ROOT / "deploy" / "two-machines"):
        site = _yaml.safe_load((d / "site.yaml").read_text())["site"]
        for f in sorted(d.glob("*.yaml")):
            if f.stem in ("site",) or f.stem.startswith("calibration"):
                continue
            raw = _yaml.safe_load(f.read_text())
            assert raw.get("site_file") == "site.yaml" and "site" not in raw, f
            assert validate_sample(f).site == site, f
    vision = _yaml.safe_load((ROOT / "deploy" / "two-machines" / "vision.yaml").read_text())
    assert (ROOT / vision["calibration"]).is_file()


def test_help_texts_are_in_user_language():
    """No help text of any dps command shows docstring markup or cites the developers' papers and issues
    (issue 22: "paper 002 sec. 4.1", "issue 6", ``literals``)."""
    import re

    from common.cli import user_text

    bad = re.compile(r"``|:class:|:func:|:mod:|\bissues? \d|\bpaper 0\d\d|\(0\d\d[ )]|\b0\d\d sec\.|\b0\d\d Eq\."
                     r"|^\s*::\s*$|\S::\s*$")  # the last two: a literal block's marker
    seen = []

    def walk(parser, path):
        for line in parser.format_help().splitlines():
            assert not bad.search(line), f"dps {' '.join(path)}: {line.strip()}"
        seen.append(path)
        for name, sub in _subcommands(parser).items():
            walk(sub, [*path, name])

    walk(build_parser(), [])
    assert len(seen) > 30  # every command was looked at
    assert user_text("localization (paper 002 sec. 4.1; any array)") == "localization (any array)"
    assert user_text("the beam (issue 6) of :class:`common.node.Node` on ``dps/x``") == \
        "the beam of common.node.Node on dps/x"
    assert user_text("the layout::\n\n    dps pki init DIR\n") == "the layout:\n\n    dps pki init DIR\n"
    assert user_text("Usage:\n\n::\n\n    dps x\n") == "Usage:\n\n\n    dps x\n"
