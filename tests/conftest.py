"""Shared fixtures: free ports, a real Zenoh router process, a real chronyd NTP server on loopback."""

from __future__ import annotations

import atexit
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "tests" / "artifacts"


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port that was free a moment ago on 127.0.0.1."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_tcp(port: int, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port} after {timeout_s} s")


_STATE_ROOT: list[str] = []


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def _fresh_state_dir() -> str:
    """An empty state directory (fusion snapshots, ids) under one temporary root per test run, removed at exit
    (and, should the run have been killed, by the next run: the root is named by its process id)."""
    if not _STATE_ROOT:
        for old in Path(tempfile.gettempdir()).glob("dps-test-state-*-*"):
            pid = old.name.split("-")[3]
            if pid.isdigit() and not _alive(int(pid)):
                shutil.rmtree(old, ignore_errors=True)
        _STATE_ROOT.append(tempfile.mkdtemp(prefix=f"dps-test-state-{os.getpid()}-"))
        atexit.register(shutil.rmtree, _STATE_ROOT[0], True)
    return tempfile.mkdtemp(dir=_STATE_ROOT[0])


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OMP_NUM_THREADS", "1")
    # each process its own DPS_STATE_DIR: no fusion server restores the tracks another test left
    env["DPS_STATE_DIR"] = _fresh_state_dir()
    return env


def wait_until(pred, timeout_s: float = 15.0, what: str = "condition"):
    """Poll ``pred`` every 0.1 s until it returns something true (returned); AssertionError after the deadline."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"{what} not reached within {timeout_s} s")


def spawn(args: list[str], **kw) -> subprocess.Popen:
    """Start a Python module/script as a separate OS process (never fork a Zenoh runtime)."""
    return subprocess.Popen([sys.executable, *args], env=child_env(), cwd=ROOT, **kw)


def stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


class Router:
    def __init__(self, port: int, proc: subprocess.Popen):
        self.port = port
        self.proc = proc
        self.endpoint = f"tcp/127.0.0.1:{port}"

    def bus(self, mode: str = "peer") -> dict:
        """Bus config section for a process joining this router."""
        return {"mode": mode, "connect": [self.endpoint], "multicast_scouting": False}


@pytest.fixture
def router():
    port = free_port()
    proc = spawn(["-m", "common.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"], stdout=subprocess.DEVNULL)
    wait_tcp(port)
    r = Router(port, proc)
    yield r
    stop(proc)


class Chrony:
    def __init__(self, port: int, proc: subprocess.Popen, conf: Path):
        self.port = port
        self.proc = proc
        self.conf = conf
        self.server = f"127.0.0.1:{port}"


def start_chronyd(port: int, workdir: Path) -> subprocess.Popen:
    chronyd = shutil.which("chronyd") or "/usr/sbin/chronyd"
    conf = workdir / "chrony.conf"
    conf.write_text(
        f"port {port}\nbindaddress 127.0.0.1\ncmdport 0\nlocal stratum 8\nallow 127.0.0.1\n"
        f"driftfile {workdir}/drift\npidfile {workdir}/chronyd.pid\n"
    )
    return subprocess.Popen([chronyd, "-d", "-x", "-U", "-u", "nobody", "-f", str(conf)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def ntp_answers(server: str, timeout_s: float = 10.0) -> bool:
    import ntplib

    host, port = server.split(":")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            ntplib.NTPClient().request(host, port=int(port), timeout=0.5)
            return True
        except (ntplib.NTPException, OSError):
            time.sleep(0.2)
    return False


@pytest.fixture
def chrony():
    if not (shutil.which("chronyd") or Path("/usr/sbin/chronyd").exists()):
        pytest.fail("chronyd is not installed: the test command installs Debian's chrony")
    workdir = Path(tempfile.mkdtemp(prefix="dps-chrony-"))
    os.chmod(workdir, 0o777)
    port = free_port(socket.SOCK_DGRAM)
    proc = start_chronyd(port, workdir)
    c = Chrony(port, proc, workdir / "chrony.conf")
    assert ntp_answers(c.server), "chronyd did not answer on loopback"
    yield c
    stop(proc)
    shutil.rmtree(workdir, ignore_errors=True)
