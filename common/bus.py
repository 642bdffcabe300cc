"""The Zenoh bus: session configuration, the site key space, and liveliness.

All DPS traffic is Eclipse Zenoh pub/sub under ``dps/<site>/``. Processes find each other through explicit
``connect``/``listen`` endpoints (multicast scouting is off unless asked for); several machines are joined by
Zenoh routers (``dps router`` or the official ``zenohd`` with ``deploy/zenohd.json5``).

Security: with a ``tls`` section (the site CA, this process's certificate and key from ``dps pki``) a process
joins as a Zenoh *client* over ``tls/host:port`` endpoints with mutual authentication, and the router's access
control (common/acl.py) decides by the certificate's common name what it may publish and subscribe. Without
it the bus is plain TCP and :func:`open_session` says so loudly (``insecure: true``: development only).
"""

from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path
from typing import Literal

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

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            if not _ENDPOINT.match(e):
                raise ValueError(f"'{e}' is not a Zenoh endpoint like tcp/127.0.0.1:7447")
        return v

    @model_validator(mode="after")
    def _secure(self) -> BusConfig:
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


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """The zenoh.Config of a :class:`BusConfig`."""
    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(cfg.mode))
    zc.insert_json5("connect/endpoints", json.dumps(cfg.connect))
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


def open_session(cfg: BusConfig, access_control: dict | None = None) -> zenoh.Session:
    """Open a Zenoh session as configured (warning loudly when the bus is not secured).

    ``access_control``: a Zenoh ``access_control`` section (the router's, from :mod:`common.acl`).
    """
    warning = security_warning(cfg)
    if warning:
        log.warning(warning)
    zc = zenoh_config(cfg)
    if access_control is not None:
        zc.insert_json5("access_control", json.dumps(access_control))
    return zenoh.open(zc)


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
