"""Robot agent configuration: the example validates; bad files fail at start naming the field."""

import subprocess
import sys

import pytest

from agents.robot.main import RobotConfig
from common.config import load_config
from tests.conftest import ROOT, child_env

EXAMPLE = ROOT / "deploy" / "robot.yaml"


def test_example_config_validates():
    cfg = load_config(EXAMPLE, RobotConfig)
    assert cfg.behaviour.standoff_m == 1.5 and cfg.source.sensor == "robot_cam"


@pytest.mark.parametrize("text,needle", [
    ("agent_id: robot\nsource: {scenario: walker, sensor: robot_cam}\nbehaviour: {standoff_m: -1}\n",
     "behaviour.standoff_m"),
    ("agent_id: robot\nsource: {scenario: robot_pursuit, sensor: robot_cam}\ndrive: {wheels: 4}\n", "drive.wheels"),
    ("agent_id: robot\nsource: {scenario: nosuch, sensor: robot_cam}\n", "source.scenario"),
    ("agent_id: robot\nsource: {scenario: robot_pursuit, sensor: cam1}\n", "source.sensor"),
])
def test_bad_config_refused_naming_the_field(tmp_path, text, needle):
    p = tmp_path / "robot.yaml"
    p.write_text(text)
    r = subprocess.run([sys.executable, "-m", "common.cli", "robot", "run", "--config", str(p)], cwd=ROOT,
                       env=child_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert needle in r.stdout + r.stderr
