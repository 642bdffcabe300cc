"""Fixtures of the monitor tests: a real router, the monitor as a subprocess, publishers, a headless chromium."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.conftest import ARTIFACTS, ROOT, free_port, spawn, stop, wait_tcp, wait_until  # noqa: F401 (re-exported)

SITE = "montest"
OPERATOR = {"name": "alice", "token": "op-secret-4711"}  # legacy shared token (X-DPS-Token), kept for dps demo
# named accounts (dps monitor user add, argon2id): name -> (role, password)
USERS = {"alice": ("operator", "alice-password-4711"), "victor": ("viewer", "victor-password-0815")}
SCENARIO = ROOT / "agents" / "sim" / "scenarios" / "robot_pursuit.yaml"
# autoplay: the track-audio test starts an AudioContext without a user gesture (headless has no speakers)
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--autoplay-policy=no-user-gesture-required"]


class Monitor:
    def __init__(self, url: str, proc: subprocess.Popen, cfg: dict, command_log: Path):
        self.url = url
        self.proc = proc
        self.cfg = cfg
        self.command_log = command_log

    def get(self, path: str, headers: dict | None = None) -> tuple[int, dict]:
        req = urllib.request.Request(self.url + path, headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=5) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    def post(self, path: str, body: dict, headers: dict | None = None) -> tuple[int, dict]:
        req = urllib.request.Request(self.url + path, data=json.dumps(body).encode(), method="POST",
                                     headers={"Content-Type": "application/json", **(headers or {})})
        try:
            with urllib.request.urlopen(req, timeout=5) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    def state(self) -> dict:
        return self.get("/api/state")[1]


def start_fusion(router_endpoint: str, workdir: Path) -> subprocess.Popen:
    """The real fusion server (``dps fusion run``) as a client of the test router."""
    cfg = workdir / "fusion.yaml"
    cfg.write_text(yaml.safe_dump({"agent_id": "fusion", "site": SITE, "status_period_s": 0.5,
                                   "bus": {"mode": "client", "connect": [router_endpoint]}}))
    return spawn(["-m", "common.cli", "fusion", "run", "--config", str(cfg)],
                 stdout=open(workdir / "fusion.out", "w"), stderr=subprocess.STDOUT)


@pytest.fixture(scope="module")
def mod_router():
    port = free_port()
    proc = spawn(["-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"], stdout=subprocess.DEVNULL)
    wait_tcp(port)
    yield f"tcp/127.0.0.1:{port}"
    stop(proc)


@pytest.fixture(scope="module")
def monitor(mod_router, tmp_path_factory, request):
    """The monitor process; a test module may set ``SITE_PLAN`` (a scenario path) for the map."""
    d = tmp_path_factory.mktemp("monitor")
    port = free_port()
    log = d / "commands.jsonl"
    cfg = {"agent_id": "monitor", "site": SITE, "bus": {"mode": "client", "connect": [mod_router]},
           "site_plan": str(getattr(request.module, "SITE_PLAN", SCENARIO)), "operators": [OPERATOR], "command_log": str(log), "robot_id": "robot",
           "status_period_s": 0.5}
    cfg.update(getattr(request.module, "MONITOR_EXTRA", {}))  # a module's own settings (limits, hosts)
    path = d / "monitor.yaml"
    path.write_text(yaml.safe_dump(cfg))
    for name, (role, password) in USERS.items():  # the users file beside the config, by the real command
        add_user(path, name, role, password)
    out = open(d / "monitor.out", "w")
    proc = spawn(["-m", "fusion_server.monitor.server", "--config", str(path), "--port", str(port)],
                 stdout=out, stderr=subprocess.STDOUT)
    wait_tcp(port, 30)
    m = Monitor(f"http://127.0.0.1:{port}", proc, cfg, log)
    wait_until(lambda: m.get("/api/whoami")[0] == 200, 20, "monitor HTTP")
    yield m
    stop(proc)
    out.close()


def add_user(config: Path, name: str, role: str, password: str) -> None:
    """``dps monitor user add NAME --role ROLE --config CONFIG`` with the password on stdin."""
    r = subprocess.run([str(ROOT / ".venv" / "bin" / "python"), "-m", "common.cli", "monitor", "user", "add", name,
                        "--role", role, "--config", str(config)], input=password + "\n", text=True,
                       capture_output=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr


class Client:
    """A browser-like HTTP client of the monitor: its own cookie jar (the session) and the CSRF token."""

    def __init__(self, base: str):
        import http.cookiejar

        self.base = base
        self.jar = http.cookiejar.CookieJar()
        self.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(self.jar))
        self.csrf: str | None = None
        self.last_headers: Any = {}

    def request(self, method: str, path: str, body: dict | bytes | None = None, headers: dict | None = None,
                csrf: bool = True) -> tuple[int, dict]:
        data = body if isinstance(body, bytes) or body is None else json.dumps(body).encode()
        h = {"Content-Type": "application/json", **({"X-CSRF-Token": self.csrf} if csrf and self.csrf else {}),
             **(headers or {})}
        req = urllib.request.Request(self.base + path, data=data, method=method, headers=h)
        try:
            with self.opener.open(req, timeout=10) as r:
                self.last_headers = r.headers  # case-insensitive
                self.last_set_cookie = r.headers.get_all("Set-Cookie") or []
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            self.last_headers = e.headers
            self.last_set_cookie = e.headers.get_all("Set-Cookie") or []
            return e.code, json.loads(e.read() or b"null")

    def login(self, name: str, password: str | None = None) -> tuple[int, dict]:
        status, body = self.request("POST", "/api/login", {"name": name, "password": password or USERS[name][1]})
        if status == 200:
            self.csrf = body["csrf"]
        return status, body

    def command(self, action: str, args: dict | None = None, **kw) -> tuple[int, dict]:
        return self.request("POST", "/api/robot/command", {"action": action, "args": args or {}}, **kw)


class Publishers:
    def __init__(self, endpoint: str, workdir: Path):
        self.endpoint = endpoint
        self.workdir = workdir
        self.procs: list[subprocess.Popen] = []

    def start(self, agent: str, *args: str) -> subprocess.Popen:
        p = spawn(["tests/monitor/publisher.py", "--connect", self.endpoint, "--site", SITE, "--agent", agent, *args],
                  stdout=subprocess.DEVNULL, stderr=open(self.workdir / f"{agent}.err", "w"))
        self.procs.append(p)
        return p

    def stop_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                stop(p)


@pytest.fixture(scope="module")
def publishers(mod_router, tmp_path_factory):
    pubs = Publishers(mod_router, tmp_path_factory.mktemp("pubs"))
    yield pubs
    pubs.stop_all()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    exe = shutil.which("chromium")
    if exe is None:
        pytest.fail("Debian chromium is not installed (apt-get install chromium)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, monitor):
    # bypass_csp: Playwright's string predicates (wait_for_function("...")) are eval'd in the page, which the
    # monitor's Content-Security-Policy forbids; test_security.py checks the page under its CSP
    ctx = browser.new_context(viewport={"width": 1400, "height": 860}, bypass_csp=True)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(monitor.url + "/")
    pg.wait_for_function("window.dps && window.dps.view !== null && window.dps.connected")
    yield pg
    ctx.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


class BusWatcher:
    """Test-side Zenoh client collecting decoded messages on a key (a real session on the test router)."""

    def __init__(self, endpoint: str, key: str):
        from common import codec
        from common.bus import BusConfig, open_session

        self.session = open_session(BusConfig(mode="client", connect=[endpoint]))
        self.items: list = []
        self.lock = threading.Lock()

        def handler(sample) -> None:
            msg = codec.decode(sample.payload.to_bytes(), limits=codec.FILE_LIMITS)
            with self.lock:
                self.items.append(msg)

        self.sub = self.session.declare_subscriber(key, handler)

    def messages(self) -> list:
        with self.lock:
            return list(self.items)

    def put(self, key: str, msg) -> None:
        from common import codec

        self.session.put(key, codec.encode(msg))

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.fixture
def cmd_watcher(mod_router):
    w = BusWatcher(mod_router, f"dps/{SITE}/robot/*/cmd")
    time.sleep(0.3)  # subscription reaches the router
    yield w
    w.close()


def artifact(name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS / name
