"""NTP-corrected time for capture stamps (ntplib).

Every agent measures its offset to one or more NTP servers, re-syncs periodically in a background thread, and
stamps measurements with ``clock.now()`` = local time + measured offset. When no server answers the process
keeps running, reports itself unsynchronised and retries. The local clock is injectable (``local_time``) so a
test can offset it by a known amount without touching the server.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import ntplib
from pydantic import BaseModel, ConfigDict, Field

from common.messages import ClockState


class ClockConfig(BaseModel):
    """NTP synchronisation settings."""

    model_config = ConfigDict(extra="forbid")

    servers: list[str] = Field(default_factory=list, description="NTP servers as host or host:port; empty = no sync")
    interval_s: float = Field(64.0, gt=0.05, le=86400, description="re-sync period when synchronised")
    retry_s: float = Field(5.0, gt=0.05, le=3600, description="retry period while unsynchronised")
    timeout_s: float = Field(1.0, gt=0, le=30, description="time to wait for one NTP answer")
    samples: int = Field(4, ge=1, le=16, description="exchanges per sync; the one with the smallest delay is kept")


def _host_port(server: str) -> tuple[str, int]:
    if server.count(":") == 1:
        host, port = server.split(":")
        return host, int(port)
    return server, 123


class NtpClock:
    """Local clock corrected by the offset measured against NTP servers.

    ``offset_s`` follows NTP's convention: true time = local time + offset (RFC 5905, Eq. for theta).
    """

    def __init__(self, cfg: ClockConfig, local_time: Callable[[], float] = time.time):
        self.cfg = cfg
        self.local_time = local_time
        self._lock = threading.Lock()
        self._state = ClockState(synced=False, offset_s=0.0, delay_s=0.0, error="not yet synchronised")
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- measurement -------------------------------------------------------------------------------------
    def _exchange(self, host: str, port: int) -> tuple[float, float]:
        """One NTP exchange against the injected local clock: returns (offset_s, delay_s)."""
        t1 = self.local_time()
        resp = ntplib.NTPClient().request(host, version=4, port=port, timeout=self.cfg.timeout_s)
        t4 = self.local_time()
        t2, t3 = resp.recv_time, resp.tx_time  # server receive/transmit times
        offset = ((t2 - t1) + (t3 - t4)) / 2.0  # theta = ((T2 - T1) + (T3 - T4)) / 2
        delay = (t4 - t1) - (t3 - t2)  # delta = (T4 - T1) - (T3 - T2)
        return offset, delay

    def sync_once(self) -> bool:
        """Try every server; keep the lowest-delay exchange. Returns whether one succeeded."""
        best: tuple[float, float, str] | None = None
        errors: list[str] = []
        for server in self.cfg.servers:
            host, port = _host_port(server)
            for _ in range(self.cfg.samples):
                try:
                    off, dly = self._exchange(host, port)
                except (ntplib.NTPException, OSError) as e:
                    errors.append(f"{server}: {e}")
                    break
                if best is None or dly < best[1]:
                    best = (off, dly, server)
        with self._lock:
            if best is None:
                # Unreachable: keep the last offset (the best estimate there is) but say we are not in sync.
                self._state.error = "; ".join(errors) or "no NTP server configured"
                self._state.synced = False
                return False
            off, dly, server = best
            self._state = ClockState(
                synced=True, offset_s=off, delay_s=dly, server=server, last_sync_t=self.local_time() + off
            )
            return True

    # -- background --------------------------------------------------------------------------------------
    def start(self) -> NtpClock:
        if self.cfg.servers and self._thread is None:
            self._thread = threading.Thread(target=self._run, name="ntp-clock", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.cfg.timeout_s * self.cfg.samples * max(1, len(self.cfg.servers)) + 1)

    def _run(self) -> None:
        while not self._stop.is_set():
            ok = self.sync_once()
            self._stop.wait(self.cfg.interval_s if ok else self.cfg.retry_s)

    # -- use ---------------------------------------------------------------------------------------------
    def now(self) -> float:
        """Corrected current time, UNIX seconds."""
        with self._lock:
            off = self._state.offset_s
        return self.local_time() + off

    def correct(self, local_t: float) -> float:
        """Correct a capture time read from the local clock."""
        with self._lock:
            return local_t + self._state.offset_s

    def state(self) -> ClockState:
        with self._lock:
            s = self._state
            return ClockState(s.synced, s.offset_s, s.delay_s, s.server, s.last_sync_t, s.error)
