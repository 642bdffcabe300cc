"""Helpers for spine tests: configs for probe agents, a test-side bus session that collects messages."""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import yaml
import zenoh

from common import codec
from common.bus import BusConfig, open_session
from tests.conftest import spawn


def write_config(path: Path, agent_id: str, bus: dict, **extra) -> Path:
    path.write_text(yaml.safe_dump({"agent_id": agent_id, "site": "test", "bus": bus, **extra}))
    return path


#: every probe started by a test; tests/spine/conftest.py stops what a failing test left running
STARTED: list[subprocess.Popen] = []


def start_probe(cfg: Path, mode: str, *args: str) -> subprocess.Popen:
    proc = spawn(["-m", "tests.spine.probe_agent", "--config", str(cfg), "--mode", mode, *args],
                 stdout=subprocess.PIPE, text=True)
    STARTED.append(proc)
    line = proc.stdout.readline()
    assert line.strip() == "ready", f"probe did not start: {line!r}"
    return proc


class Collector:
    """A test-side Zenoh peer that decodes everything on a key expression (arrival time kept)."""

    def __init__(self, session: zenoh.Session, key: str, raw: bool = False):
        self.items: list[tuple[float, object]] = []
        self.lock = threading.Lock()

        def handler(sample: zenoh.Sample) -> None:
            data = sample.payload.to_bytes()
            item = data if raw else codec.decode(data, limits=codec.FILE_LIMITS)
            with self.lock:
                self.items.append((time.time(), item))

        self.sub = session.declare_subscriber(key, handler)

    def wait_for(self, pred, timeout_s: float = 15.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                for t, item in reversed(self.items):
                    if pred(item):
                        return t, item
            time.sleep(0.05)
        raise TimeoutError("expected message did not arrive")

    def messages(self) -> list:
        with self.lock:
            return [i for _, i in self.items]


def bus_session(router) -> zenoh.Session:
    return open_session(BusConfig(**router.bus()))
