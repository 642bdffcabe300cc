"""One site file for every process of a site (issue 22): what they all share, stated once.

A process config names it with ``site_file: site.yaml`` (a path relative to the config file) and adds only its own
part. The site file::

    site: warehouse                        # keys dps/<site>/...
    connect: ["tls/10.0.0.1:7447"]         # the site's router(s): where every process connects
    listen: ["tls/0.0.0.0:7447"]           # where the router listens (the router's own config)
    ntp_servers: ["10.0.0.1:123"]          # capture times are NTP-corrected against these
    pki: /etc/dps/pki                      # the site PKI (dps pki init): each process joins with <pki>/<agent_id>.crt
    # insecure: true                       # a plain bus on purpose (development only)

What it gives a process config that does not say it itself (the process's own keys always win):

- ``site``;
- ``clock.servers``;
- ``bus``: a client of ``connect`` (with ``pki``: mutual TLS with the process's own certificate, named by its
  ``agent_id``); a config whose ``bus.mode`` is ``router`` gets ``listen`` instead, the router's certificate
  (``router``, or the config's ``agent_id``), and the access control built from the PKI's roster. Keys the process
  states in its own ``bus`` section are kept over the site's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

#: the key of a process config that names the site file
SITE_FILE_KEY = "site_file"


class SiteFile(BaseModel):
    """What every process of a site shares."""

    model_config = ConfigDict(extra="forbid")

    site: str = Field(..., description="the site id: every key is dps/<site>/...")
    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"],
                               description="the router endpoints every process connects to")
    listen: list[str] = Field(default_factory=lambda: ["tcp/0.0.0.0:7447"],
                              description="where the router listens")
    ntp_servers: list[str] = Field(default_factory=list, description="NTP servers as host or host:port")
    pki: str | None = Field(None, description="the site PKI directory (dps pki init); relative to the site file")
    insecure: bool = Field(False, description="a plain bus on purpose (development; no TLS warning)")
    timeout_s: float = Field(10.0, gt=0, description="how long a process waits for the router at start, s")


class SiteFileError(ValueError):
    """A site file that cannot be used: ``field`` (``site_file`` or ``site_file.<field>``) and why."""

    def __init__(self, field: str, why: str):
        self.field, self.why = field, why
        super().__init__(f"{field}: {why}")


def apply_site_file(data: dict[str, Any], config_path: Path, read: Any) -> dict[str, Any]:
    """``data`` (a process config mapping read from ``config_path``) completed from the site file it names.

    ``read(path) -> dict`` reads a mapping (``common.config.read_mapping``). Raises naming the field
    (``site_file`` or ``site_file.<field>``) when the site file is missing or invalid (:class:`SiteFileError`)."""
    ref = data.get(SITE_FILE_KEY)
    if ref is None:
        return data
    if not isinstance(ref, str) or not ref:
        raise SiteFileError(SITE_FILE_KEY, f"must be a file path, got {ref!r}")
    path = Path(ref) if Path(ref).is_absolute() else config_path.parent / ref
    if not path.is_file():
        raise SiteFileError(SITE_FILE_KEY, f"no such file '{path}'")
    try:
        raw = read(path)
    except Exception as e:  # (read names the file; say it is the site file)
        raise SiteFileError(SITE_FILE_KEY, f"cannot use '{path}': {e}") from None
    try:
        sf = SiteFile.model_validate(raw)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(x) for x in err["loc"])
        raise SiteFileError(f"{SITE_FILE_KEY}.{loc}", f"{err['msg']} (in {path})") from None
    out = {k: v for k, v in data.items() if k != SITE_FILE_KEY}
    out.setdefault("site", sf.site)
    own_bus = dict(out.get("bus") or {})
    is_router = own_bus.get("mode") == "router"
    pki = None if sf.pki is None else (Path(sf.pki) if Path(sf.pki).is_absolute() else path.parent / sf.pki)
    if is_router:
        bus: dict[str, Any] = {"mode": "router", "listen": list(sf.listen), "multicast_scouting": False}
        name = str(out.get("agent_id") or "router")
    else:
        bus = {"mode": "client", "connect": list(sf.connect), "multicast_scouting": False, "timeout_s": sf.timeout_s}
        name = str(out.get("agent_id") or "")
        clock = dict(out.get("clock") or {})
        if sf.ntp_servers:
            clock.setdefault("servers", list(sf.ntp_servers))
        if clock:
            out["clock"] = clock
    if pki is not None and "tls" not in own_bus and name:
        d = pki.resolve()
        bus["tls"] = {"ca": str(d / "ca.crt"), "cert": str(d / f"{name}.crt"), "key": str(d / f"{name}.key")}
        if is_router:
            out.setdefault("access_control", {"roster": str(d / "roster.yaml")})
    if sf.insecure and pki is None:
        bus["insecure"] = True
    bus.update(own_bus)
    out["bus"] = bus
    return out
