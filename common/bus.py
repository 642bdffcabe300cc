"""The Zenoh bus: session configuration, the site key space, and liveliness.

All DPS traffic is Eclipse Zenoh pub/sub under ``dps/<site>/``. Processes find each other through explicit
``connect``/``listen`` endpoints (multicast scouting is off unless asked for); several machines are joined by
Zenoh routers (``dps router`` or the official ``zenohd`` with ``deploy/zenohd.json5``).

Security: with a ``tls`` section (the site CA, this process's certificate and key from ``dps pki``) a process
joins as a Zenoh *client* over ``tls/host:port`` endpoints with mutual authentication, and the router's access
control (common/acl.py) decides by the certificate's common name what it may publish and subscribe. Without
it the bus is plain TCP and :func:`open_session` says so loudly (``insecure: true``: development only).

Outages (issue 22): a process may start before its router and outlive it. Zenoh keeps retrying the ``connect``
endpoints with the backoff of ``retry_init_s``..``retry_max_s`` (its ``connect/retry`` settings), a peer opens
its session at once and joins when the router appears, a client (which Zenoh will not open without a router)
is retried by :func:`open_session` (``wait=True``) until it gets in; a dead link is noticed by Zenoh after
``lease_s`` to twice that without traffic (at once when the router's socket closes). :class:`LinkWatch` polls the session's
routers and peers, logs once per outage that it is waiting and for which endpoints, and tells its owner when
the link goes and comes back (the :class:`~common.node.Node` buffers measurements meanwhile).
"""

from __future__ import annotations

import json
import logging
import os
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+$")
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")

log = logging.getLogger("dps.bus")

#: what :func:`open_session` logs (WARNING) when the bus is not secured
NO_TLS_WARNING = "bus: no TLS: anyone who reaches the router can read and publish everything"
INSECURE_WARNING = ("bus: insecure mode is on (bus.insecure: true): no TLS, no access control; anyone who reaches "
                    "the router can read and publish everything (development only)")


class TlsConfig(BaseModel):
    """Mutual TLS on every link of this process (files written by ``dps pki``)."""

    model_config = ConfigDict(extra="forbid")

    ca: Path = Field(..., description="the site CA certificate (PEM): peers must present a certificate it signed")
    cert: Path = Field(..., description="this process's certificate (PEM); its common name is its identity")
    key: Path = Field(..., description="this process's private key (PEM, readable by its owner only)")
    verify_name: bool = Field(
        True, description="check that the router's certificate names the host in the connect endpoint")

    def check_files(self) -> None:
        """Raise ValueError naming the field when a file is missing or the key is readable by others (checked
        when the session opens, so a sample config validates on a machine that does not hold the files)."""
        for field in ("ca", "cert", "key"):
            p = getattr(self, field)
            if not p.is_file():
                raise ValueError(f"bus.tls.{field}: no such file '{p}' (dps pki init/issue write them)")
        mode = self.key.stat().st_mode & 0o777
        if os.name == "posix" and mode & 0o077:
            raise ValueError(f"bus.tls.key: '{self.key}' is readable by others (mode {mode:o}): chmod 600 it")


class BusConfig(BaseModel):
    """How a process joins the Zenoh bus."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["peer", "client", "router"] = Field("peer", description="Zenoh session mode")
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    listen: list[str] = Field(default_factory=list, description="endpoints to listen on, e.g. tcp/0.0.0.0:7447")
    multicast_scouting: bool = Field(False, description="UDP multicast discovery (off: explicit endpoints only)")
    timeout_s: float = Field(10.0, gt=0, le=300, description="how long to wait for the session to open")
    tls: TlsConfig | None = Field(
        None, description="mutual TLS (site CA, own certificate and key); every endpoint must then be tls/host:port "
        "and the mode client (or router): a peer would exchange data with other peers around the router's "
        "access control")
    insecure: bool = Field(
        False, description="development only: plain TCP without certificates on purpose (the start-up warning "
        "then says insecure mode is on)")
    retry_init_s: float = Field(
        0.25, gt=0, le=60, description="first wait before connecting again to an unreachable endpoint, s (Zenoh's "
        "connect/retry; doubles up to retry_max_s)")
    retry_max_s: float = Field(1.0, gt=0, le=300, description="longest wait between two connection attempts, s")
    lease_s: float = Field(
        3.0, ge=0.5, le=600, description="a link silent for this long is declared dead, s (Zenoh's "
        "transport/link/tx/lease; keep-alives every quarter of it): a cut cable goes unnoticed for 1 to 2 leases")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            if not _ENDPOINT.match(e):
                raise ValueError(f"'{e}' is not a Zenoh endpoint like tcp/127.0.0.1:7447")
        return v

    @model_validator(mode="after")
    def _secure(self) -> BusConfig:
        if self.retry_max_s < self.retry_init_s:
            raise ValueError(f"retry_max_s ({self.retry_max_s}) must be >= retry_init_s ({self.retry_init_s})")
        if self.tls is None:
            return self
        if self.insecure:
            raise ValueError("tls and insecure: true contradict each other: drop one")
        if self.mode == "peer":
            raise ValueError("with tls the mode must be 'client' (or 'router' for the router): a peer exchanges "
                             "data with other peers directly, around the router's access control")
        plain = [e for e in self.connect + self.listen if not e.startswith("tls/")]
        if plain:
            raise ValueError(f"with tls every endpoint must be tls/host:port, not {plain}")
        if self.mode == "client" and not self.connect:
            raise ValueError("with tls a client needs a connect endpoint (tls/<router host>:7447)")
        if self.multicast_scouting:
            raise ValueError("with tls multicast scouting must stay off (explicit tls/ endpoints only)")
        return self


def zenoh_config(cfg: BusConfig, connect_timeout_s: float | None = None) -> zenoh.Config:
    """The zenoh.Config of a :class:`BusConfig` (``connect_timeout_s``: how long ``zenoh.open`` keeps retrying the
    connect endpoints before it gives up, for a client; None: Zenoh's default for the mode)."""
    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(cfg.mode))
    zc.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    zc.insert_json5("connect/retry", json.dumps({
        "period_init_ms": round(cfg.retry_init_s * 1000), "period_max_ms": round(cfg.retry_max_s * 1000),
        "period_increase_factor": 2}))
    if connect_timeout_s is not None:
        zc.insert_json5("connect/timeout_ms", json.dumps(round(connect_timeout_s * 1000)))
    zc.insert_json5("transport/link/tx/lease", json.dumps(round(cfg.lease_s * 1000)))
    if cfg.listen:  # peers keep zenoh's default ephemeral listener so other peers can reach them
        zc.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    # A router stamps samples with HLC timestamps; peers/clients need no timestamping of their own.
    if cfg.mode == "router":
        zc.insert_json5("timestamping/enabled", json.dumps({"router": True, "peer": True, "client": False}))
    if cfg.tls is not None:
        t = cfg.tls
        t.check_files()
        zc.insert_json5("transport/link/protocols", json.dumps(["tls"]))  # no plain link of any kind
        for k, v in {"root_ca_certificate": str(t.ca), "enable_mtls": True,
                     "connect_certificate": str(t.cert), "connect_private_key": str(t.key),
                     "listen_certificate": str(t.cert), "listen_private_key": str(t.key),
                     "verify_name_on_connect": t.verify_name, "close_link_on_expiration": True}.items():
            zc.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return zc


def security_warning(cfg: BusConfig) -> str | None:
    """What to warn about this bus configuration at start (None: TLS is on)."""
    if cfg.tls is not None:
        return None
    return INSECURE_WARNING if cfg.insecure else NO_TLS_WARNING


class Stopped(Exception):
    """Raised by :func:`open_session` when its ``stop`` event was set while it waited for the router."""


def waiting_line(cfg: BusConfig) -> str:
    """The one line a process logs when it has no link: what it waits for (the endpoints) and how it retries."""
    what = ", ".join(cfg.connect) if cfg.connect else "a peer (multicast scouting)" if cfg.multicast_scouting \
        else "a peer to connect to it"
    return (f"bus: waiting for the router at {what} (retrying every {cfg.retry_init_s:g} s to {cfg.retry_max_s:g} s; "
            f"logged once per outage)")


def open_session(cfg: BusConfig, access_control: dict | None = None, wait: bool = False,
                 stop: threading.Event | None = None) -> zenoh.Session:
    """Open a Zenoh session as configured (warning loudly when the bus is not secured).

    ``access_control``: a Zenoh ``access_control`` section (the router's, from :mod:`common.acl`).
    ``wait``: a client that cannot reach its router yet keeps trying (Zenoh's own retry, ``retry_max_s`` per
    attempt) instead of raising, says so once (:func:`waiting_line` and Zenoh's reason), and gives up only when
    ``stop`` is set (:class:`Stopped`). A peer needs no waiting: its session opens without a router and Zenoh
    connects in the background.
    """
    warning = security_warning(cfg)
    if warning:
        log.warning(warning)
    attempt = 0
    t0 = time.monotonic()
    while True:
        # first attempt: a single try (say at once that we wait), then Zenoh retries for retry_max_s per open()
        timeout_s = None if not (wait and cfg.mode == "client") else 0.0 if attempt == 0 else cfg.retry_max_s
        zc = zenoh_config(cfg, connect_timeout_s=timeout_s)
        if access_control is not None:
            zc.insert_json5("access_control", json.dumps(access_control))
        try:
            session = zenoh.open(zc)
        except zenoh.ZError as e:
            if timeout_s is None:
                raise
            if attempt == 0:
                log.warning("%s: %s", waiting_line(cfg), str(e).split(" at /", 1)[0].strip()[:300])
            attempt += 1
            if stop is None:
                time.sleep(cfg.retry_init_s)
            elif stop.wait(cfg.retry_init_s):
                raise Stopped(f"stopped while waiting for the router at {', '.join(cfg.connect)}") from None
            continue
        if attempt:
            log.info("bus: joined after waiting %.1f s", time.monotonic() - t0)
        return session


def link_counts(session: zenoh.Session) -> tuple[int, int]:
    """(routers, peers) this session has a live link to right now."""
    info = session.info
    return sum(1 for _ in info.routers_zid()), sum(1 for _ in info.peers_zid())


class LinkWatch:
    """Watches one session's link to the bus (its routers and peers, polled every ``poll_s``).

    The link is *up* while the session reaches at least one router or peer. Each outage is logged once when
    it starts (:func:`waiting_line`) and once when it ends (with its duration); ``on_change(up)`` is called on
    the watching thread at every change (the first call says the state at start, after ``grace_s``, a peer's
    first connection needing a moment). :meth:`state` is the summary a status message carries.
    """

    def __init__(self, session: zenoh.Session, cfg: BusConfig, on_change: Callable[[bool], None] | None = None,
                 poll_s: float = 0.1, grace_s: float = 1.0, counts: Callable[[], tuple[int, int]] | None = None):
        self.cfg = cfg
        self.poll_s = poll_s
        self.grace_s = grace_s
        self.on_change = on_change
        self._counts = counts or (lambda: link_counts(session))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.up: bool | None = None  # None: not decided yet (during grace_s)
        self.routers = self.peers = 0
        self.outages = 0  # losses of a link that was up, ended or ongoing (the start-up wait is not one)
        self.start_wait_s: float | None = None  # how long it waited for a first link (None: linked at once)
        self.down_since: float | None = None  # monotonic s
        self.last_outage_s: float | None = None
        self.last_up_t: float | None = None  # monotonic s of the last return
        self.total_down_s = 0.0
        self._t0 = time.monotonic()

    def start(self) -> LinkWatch:
        self._thread = threading.Thread(target=self._loop, name="link-watch", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                routers, peers = self._counts()
            except Exception as e:  # a closing session: stop quietly
                log.debug("link watch: %r", e)
                return
            self.poll(routers, peers, time.monotonic())
            self._stop.wait(self.poll_s)

    def poll(self, routers: int, peers: int, now: float) -> None:
        """One observation (the thread calls it; tests may call it with chosen counts and times)."""
        up = routers + peers > 0
        with self._lock:
            self.routers, self.peers = routers, peers
            if self.up is None and not up and now - self._t0 < self.grace_s:
                return  # a peer's first link takes a moment: not an outage yet
            if up == self.up:
                return
            first = self.up is None
            starting = first or (self.last_up_t is None and self.down_since is not None)
            self.up = up
            if not up:
                self.outages += 0 if first else 1
                self.down_since = self._t0 if first else now  # the start-up wait counts from the start
            else:
                took = None if self.down_since is None else now - self.down_since
                if took is not None and starting:
                    self.start_wait_s = took
                elif took is not None:
                    self.last_outage_s = took
                    self.total_down_s += took
                self.down_since = None
                self.last_up_t = now
        if not up:
            if first:
                log.warning(waiting_line(self.cfg))
            else:
                log.warning("bus: link lost (no router or peer reachable); %s", waiting_line(self.cfg)[5:])
        elif not first:
            log.info("bus: %s after %.1f s (%d router(s), %d peer(s))", "joined" if starting else "link back",
                     took or 0.0, routers, peers)
        if self.on_change is not None:
            try:
                self.on_change(up)
            except Exception as e:  # the owner's reaction must not end the watch
                log.warning("link watch: on_change raised %r", e)

    def state(self, now: float | None = None) -> dict[str, Any]:
        """``{"up", "routers", "peers", "outages", "down_s", "last_outage_s", "since_up_s", "total_down_s",
        "start_wait_s"}`` (``down_s``: of the ongoing outage or start-up wait, else 0; ``since_up_s``: time since
        the last outage ended, None before any; ``start_wait_s``: the wait for a first link, not an outage)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            ongoing = now - self.down_since if self.down_since is not None else 0.0
            r = lambda v: None if v is None else round(v, 3)  # noqa: E731
            return {
                "up": bool(self.up) if self.up is not None else None,
                "routers": self.routers,
                "peers": self.peers,
                "outages": self.outages,
                "down_s": round(ongoing, 3),
                "last_outage_s": r(self.last_outage_s),
                "since_up_s": r(now - self.last_up_t) if self.last_up_t is not None and self.last_outage_s is not None
                else None,
                "total_down_s": round(self.total_down_s + (ongoing if self.last_up_t is not None else 0.0), 3),
                "start_wait_s": r(self.start_wait_s),
            }


def check_name(value: str, what: str) -> str:
    """Site and agent ids become key chunks: letters, digits, '_' and '-' only."""
    if not _NAME.match(value):
        raise ValueError(f"{what} '{value}' may only contain letters, digits, '_' and '-'")
    return value


class Keys:
    """The key expressions of one site (all documented in common/PROTOCOL.md)."""

    def __init__(self, site: str):
        self.site = check_name(site, "site")
        self.root = f"dps/{site}"
        self.tracks = f"{self.root}/tracks"
        self.events = f"{self.root}/events"
        self.truth = f"{self.root}/truth"
        self.sim_start = f"{self.root}/sim/start"
        self.measurements_all = f"{self.root}/meas/*"
        self.status_all = f"{self.root}/status/*"
        self.alive_all = f"{self.root}/alive/*"
        self.images_all = f"{self.root}/image/*"
        self.audio_all = f"{self.root}/audio/*"
        self.robot_cmd_all = f"{self.root}/robot/*/cmd"
        self.robot_reply_all = f"{self.root}/robot/*/reply"

    def measurement(self, agent: str) -> str:
        return f"{self.root}/meas/{agent}"

    def status(self, agent: str) -> str:
        return f"{self.root}/status/{agent}"

    def alive(self, agent: str) -> str:
        return f"{self.root}/alive/{agent}"

    def image(self, agent: str) -> str:
        return f"{self.root}/image/{agent}"

    def audio(self, agent: str) -> str:
        return f"{self.root}/audio/{agent}"

    def robot_cmd(self, robot: str) -> str:
        return f"{self.root}/robot/{robot}/cmd"

    def robot_reply(self, robot: str) -> str:
        return f"{self.root}/robot/{robot}/reply"

    @staticmethod
    def last_chunk(key: str) -> str:
        """The agent id at the end of a key such as ``dps/site/alive/<agent>``."""
        return str(key).rsplit("/", 1)[-1]
