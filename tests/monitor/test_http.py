"""The monitor's HTTP side against real processes: local assets, roles, commands the robot accepts, images."""

from __future__ import annotations

import re
import time
import urllib.request

import cv2
import numpy as np
import pytest
import yaml

from fusion_server.monitor.server import STATIC_DIR, MonitorConfig
from tests.monitor.conftest import OPERATOR, SCENARIO, wait_until

OP = {"X-DPS-Token": OPERATOR["token"]}


@pytest.fixture(scope="module")
def scene(publishers, monitor):
    publishers.start("cam1", "--tracks", "2", "--rate-hz", "10")
    wait_until(lambda: len(monitor.state()["tracks"]) >= 2 and monitor.state()["images"], 20, "tracks and images")


def test_page_uses_only_local_assets(monitor):
    html = urllib.request.urlopen(monitor.url + "/").read().decode()
    refs = re.findall(r'(?:src|href)="([^"]+)"', html)
    assert refs and all(r.startswith("/static/") for r in refs), refs
    for f in STATIC_DIR.iterdir():
        text = f.read_text()
        assert not re.search(r"https?://|//cdn|@import|fonts\.g", text), f"{f.name} references an external asset"
        body = urllib.request.urlopen(monitor.url + "/static/" + f.name).read().decode()
        assert body == text


def test_binds_to_loopback_by_default(monitor):
    assert MonitorConfig().bind == "127.0.0.1"
    port = int(monitor.url.rsplit(":", 1)[1])
    listening = []
    for line in open("/proc/net/tcp").read().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, p = local.split(":")
        if int(p, 16) == port and state == "0A":  # LISTEN
            listening.append(addr)
    assert listening == ["0100007F"]  # 127.0.0.1 only


def test_roles(monitor):
    assert monitor.get("/api/whoami")[1] == {"role": "viewer", "name": None, "via": None, "csrf": None,
                                             "may_view": True}
    assert monitor.get("/api/whoami", OP)[1] == {"role": "operator", "name": "alice", "via": "header",
                                                 "csrf": None, "may_view": True}
    assert monitor.get("/api/whoami", {"Authorization": "Bearer " + OPERATOR["token"]})[1]["role"] == "operator"
    assert monitor.get("/api/whoami", {"X-DPS-Token": OPERATOR["token"] + "x"})[1]["role"] == "viewer"


def test_site_plan_from_the_scenario(monitor):
    doc = yaml.safe_load(SCENARIO.read_text())
    site = monitor.state()["site"]
    poly = doc["room"]["polygon_m"]
    assert len(site["walls"]) == len(poly)
    assert site["walls"][0] == [*map(float, poly[0]), *map(float, poly[1])]
    assert len(site["boxes"]) == len(doc["boxes"])
    for box, spec in zip(site["boxes"], doc["boxes"]):
        c = np.mean(box, axis=0)
        np.testing.assert_allclose(c, spec["center_m"], atol=1e-9)
        w = np.ptp(np.array(box)[:, 0])
        assert w == pytest.approx(spec["size_m"][0])  # yaw 0 in this scenario
    ids = {s["id"]: s for s in site["sensors"]}
    arr = doc["sensors"]["arrays"][0]
    cam = doc["sensors"]["cameras"][0]
    assert (ids[arr["id"]]["x_m"], ids[arr["id"]]["y_m"]) == (arr["x_m"], arr["y_m"])
    assert (ids[cam["id"]]["x_m"], ids[cam["id"]]["y_m"]) == (cam["model"]["x_m"], cam["model"]["y_m"])
    assert site["home"] == [doc["robot"]["home"]["x_m"], doc["robot"]["home"]["y_m"]]


def test_image_endpoint_serves_the_jpeg(monitor, scene):
    img = monitor.state()["images"]["cam1/thumbnail"]
    data = urllib.request.urlopen(monitor.url + img["url"]).read()
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert arr.shape == (img["height"], img["width"], 3) == (96, 128, 3)
    assert monitor.get("/api/image/nobody/closeup")[0] == 404


def test_every_button_sends_args_the_robot_accepts(monitor, scene, cmd_watcher):
    """Peer check: the robot's own argument models (agents/robot/commands.py) validate what the monitor sends."""
    from agents.robot.commands import ACTION_ARGS, CommandConfig

    tid = int(next(iter(monitor.state()["tracks"])))
    bodies = [
        {"action": "goto_track", "args": {"track_id": tid}},
        {"action": "verify_voice", "args": {"track_id": tid}},
        {"action": "goto_point", "args": {"x_m": 2.0, "y_m": 1.0}},
        {"action": "patrol"},
        {"action": "nudge", "args": {"dx_m": 0.0, "dy_m": -0.5}},
        {"action": "stop"}, {"action": "estop"}, {"action": "home"},
    ]
    ids = []
    for b in bodies:
        status, reply = monitor.post("/api/robot/command", b, OP)
        assert status == 200, (b, reply)
        ids.append(reply["request_id"])
    wait_until(lambda: len(cmd_watcher.messages()) >= len(bodies), 10, "all commands on the bus")
    got = {c.request_id: c for c in cmd_watcher.messages()}
    for rid, b in zip(ids, bodies):
        c = got[rid]
        assert c.action == b["action"] and abs(c.t - time.time()) < 30
        assert c.sender == "monitor" and c.sender in CommandConfig().allowed_senders  # the robot's default list
        ACTION_ARGS[c.action].model_validate(c.args)  # raises if the robot would refuse the arguments
    assert got[ids[3]].args["waypoints"]  # patrol gets a loop from the config / plan / bounds
    status, body = monitor.post("/api/robot/command", {"action": "goto_track", "args": {"track_id": 4242}}, OP)
    assert status == 409 and "track_id" in body["detail"]
    status, body = monitor.post("/api/robot/command", {"action": "goto_point", "args": {"x_m": "nan", "y_m": 1}}, OP)
    assert status == 400 and "x_m" in body["detail"]


def test_bad_config_fails_naming_the_field(tmp_path):
    import subprocess

    from tests.conftest import spawn

    cfg = tmp_path / "bad.yaml"
    cfg.write_text("operators: [{name: bob, token: short}]\nport: 99999\nallowed_hosts: ['a b', 'x:99999']\n")
    p = spawn(["-m", "fusion_server.monitor.server", "--config", str(cfg)], stdout=subprocess.PIPE,
              stderr=subprocess.STDOUT, text=True)
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 2
    assert "operators.0.token" in out and "port" in out and "allowed_hosts" in out


def test_sigterm_leaves_the_bus_and_exits_0(mod_router, tmp_path):
    import subprocess

    from tests.conftest import free_port, spawn, wait_tcp

    cfg = tmp_path / "m.yaml"
    cfg.write_text(yaml.safe_dump({"agent_id": "monitor2", "site": "montest",
                                   "bus": {"mode": "client", "connect": [mod_router]}}))
    port = free_port()
    p = spawn(["-m", "fusion_server.monitor.server", "--config", str(cfg), "--port", str(port)],
              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wait_tcp(port, 30)
    p.terminate()
    out, _ = p.communicate(timeout=20)
    assert p.returncode == 0, out
    assert "left the bus" in out
