"""Loopback helpers for launchers (``dps demo``, ``dps sim``): free ports and waiting for a listener."""

from __future__ import annotations

import socket
import time


def free_port(preferred: int = 0, kind: int = socket.SOCK_STREAM) -> int:
    """``preferred`` when it is free on 127.0.0.1, else any free port (TCP, or UDP with ``SOCK_DGRAM``)."""
    for port in dict.fromkeys((preferred, 0)):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return s.getsockname()[1]
    raise RuntimeError("no free TCP port on 127.0.0.1")


def wait_tcp(port: int, timeout_s: float) -> bool:
    """Whether something accepts TCP connections on 127.0.0.1:``port`` within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False
