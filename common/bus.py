"""The Zenoh bus: session configuration, the site key space, and liveliness.

All DPS traffic is Eclipse Zenoh pub/sub under ``dps/<site>/``. Processes find each other through explicit
``connect``/``listen`` endpoints (multicast scouting is off unless asked for); several machines are joined by
Zenoh routers (``dps router`` or the official ``zenohd`` with ``deploy/zenohd.json5``).
"""

from __future__ import annotations

import json
import re
from typing import Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+$")
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


class BusConfig(BaseModel):
    """How a process joins the Zenoh bus."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["peer", "client", "router"] = Field("peer", description="Zenoh session mode")
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    listen: list[str] = Field(default_factory=list, description="endpoints to listen on, e.g. tcp/0.0.0.0:7447")
    multicast_scouting: bool = Field(False, description="UDP multicast discovery (off: explicit endpoints only)")
    timeout_s: float = Field(10.0, gt=0, le=300, description="how long to wait for the session to open")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            if not _ENDPOINT.match(e):
                raise ValueError(f"'{e}' is not a Zenoh endpoint like tcp/127.0.0.1:7447")
        return v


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
    return zc


def open_session(cfg: BusConfig) -> zenoh.Session:
    """Open a Zenoh session as configured."""
    return zenoh.open(zenoh_config(cfg))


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
