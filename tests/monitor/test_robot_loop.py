"""The whole loop with real agents: a simulated scenario, the fusion server, the robot agent and the monitor.

Processes: router, monitor, ``dps fusion run`` (fusion_server/service.py), ``dps sim --scenario robot_pursuit
--agents robot`` (the simulator's truth and the robot agent of ``agents/robot``: it publishes its pose as a
measurement and its true pose as ground truth, subscribes to tracks and to its command key), and a camera
stand-in (``publisher.py --meas-only``) seeing one person standing still. The fusion server turns both into
tracks; an operator selects the person's track on the page and clicks "Go to track".
"""

from __future__ import annotations

import math
import subprocess

import pytest

from tests.conftest import spawn, stop
from tests.monitor.conftest import OPERATOR, SITE, artifact, start_fusion, wait_until
from tests.monitor.publisher import circle_xy

PERSON_XY = circle_xy(0, 0.0)[:2]  # target 0 of the publisher, held at its t = 0 point (--still)


@pytest.fixture(scope="module")
def world(mod_router, monitor, publishers, tmp_path_factory):
    wd = tmp_path_factory.mktemp("world")
    fusion = start_fusion(mod_router, wd)
    sim = spawn(["-m", "common.cli", "sim", "--scenario", "robot_pursuit", "--site", SITE, "--connect", mod_router,
                 "--agents", "robot", "--workdir", str(wd / "sim")],
                stdout=open(wd / "sim.out", "w"), stderr=subprocess.STDOUT)
    publishers.start("cam1", "--tracks", "1", "--still", "--meas-only")
    yield wd
    stop(sim)
    stop(fusion)


def fused(page) -> tuple[dict | None, dict | None]:
    """(person track, robot track) as the page holds them (fusion server ids)."""
    tracks = page.evaluate("Object.values(window.dps.view.tracks)")
    person = [t for t in tracks if t["entity"] is None and t["status"] == "confirmed"]
    robot = [t for t in tracks if t["entity"] == "robot"]
    return (person[0] if person else None), (robot[0] if robot else None)


def truth_robot(page) -> tuple[float, float] | None:
    for g in page.evaluate("Object.values(window.dps.view.truth)"):
        for o in g["objects"]:
            if o["kind"] == "robot":
                return o["x_m"], o["y_m"]
    return None


def test_fused_tracks_appear_and_go_to_track_drives_the_robot_there(page, world, monitor):
    page.wait_for_function("""() => { const ts = Object.values(window.dps.view.tracks);
        return ts.some(t => t.entity === 'robot') && ts.some(t => t.entity === null && t.status === 'confirmed'); }""",
                           timeout=40000)
    person, robot = fused(page)
    # the fused person track sits on the person (camera noise-free here, offset (0.05, -0.03) in the stand-in)
    assert math.dist((person["x_m"], person["y_m"]), PERSON_XY) < 0.2
    assert "cam1" in person["sources"] and "robot" in robot["sources"]
    home = (robot["x_m"], robot["y_m"])
    assert math.dist(home, (7.2, 0.8)) < 0.3  # robot_pursuit.yaml: robot home
    # operator: log in, click the person's track on the map, send the robot
    page.fill("#login-password", OPERATOR["token"])  # a legacy shared token logs in with no name (dps demo)
    page.click("#login-btn")
    page.wait_for_function("document.getElementById('role-badge').textContent.startsWith('operator')")
    x, y = page.evaluate("(id) => { const t = window.dps.view.tracks[String(id)]; "
                         "return window.dps.toScreen(t.x_m, t.y_m); }", person["id"])
    box = page.locator("#map").bounding_box()
    page.mouse.click(box["x"] + x, box["y"] + y)
    assert page.evaluate("window.dps.selected") == person["id"]
    page.click("#btn-goto")
    page.wait_for_function("['accepted', 'running'].includes(document.getElementById('cmd-state').dataset.state)",
                           timeout=15000)
    page.wait_for_function("document.getElementById('cmd-state').dataset.state === 'done'", timeout=60000)
    assert "standoff" in page.inner_text("#cmd-state")
    _, robot_end = fused(page)
    end = (robot_end["x_m"], robot_end["y_m"])
    d0, d1 = math.dist(home, PERSON_XY), math.dist(end, PERSON_XY)
    assert math.dist(home, end) > 2.5  # the fused robot track moved on the map
    # it stopped at the robot's standoff (agents/robot BehaviourConfig.standoff_m = 1.5 m) from the person
    assert d1 < d0 - 2.0 and 1.0 < d1 < 2.2, (home, end, d0, d1)
    # independent truth: the robot's TRUE pose (its GroundTruth) is where the fused track says
    wait_until(lambda: truth_robot(page), 10, "robot ground truth")
    assert math.dist(truth_robot(page), end) < 0.5
    assert len(page.evaluate("window.dps.view.robot_path")) > 10  # the robot's path is drawn
    page.wait_for_function("document.getElementById('st-fusion').textContent.includes('latency p50')")
    page.screenshot(path=str(artifact("monitor_robot.png")))
