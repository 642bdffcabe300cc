"""Who may publish and subscribe what on the bus: the role table, and the Zenoh ``access_control`` built from it.

The router enforces it (``dps router`` with ``access_control``; Zenoh's own ACL, matching each link by the
common name of the certificate the peer presented over mutual TLS). Everything not allowed here is denied:
a put, a subscription, a liveliness token, a query. Keys are relative to ``dps/<site>/``; ``{id}`` is the
certificate's common name (= the process's agent id), so an agent can only speak for itself.

============  ==================================================  =================================================
role          publishes                                           subscribes
============  ==================================================  =================================================
acoustic      meas/{id}, status/{id}, audio/{id}                  tracks, sim/start, truth
vision        meas/{id}, status/{id}, image/{id}                  tracks, sim/start, truth
robot         meas/{id}, status/{id}, image/{id},                 tracks, robot/{id}/cmd, sim/start, truth
              robot/{id}/reply, events
fusion        tracks, events, status/{id}                         meas/*
monitor       robot/*/cmd, status/{id}                            everything (incl. image/*, audio/*), alive/*
operator      robot/*/cmd, status/{id}                            everything (incl. image/*, audio/*), alive/*
sim           truth, sim/start, events, status/{id}               status/*, meas/*, tracks, events, truth,
                                                                  sim/start, alive/*
recorder      status/{id}                                         everything (incl. robot/*/cmd), alive/*
player        every message key (meas/*, tracks, events, ...)     nothing (dps play: replaying a past incident;
                                                                  issue it for a replay site, not a live one)
router        everything under dps/<site>/                        everything (a second router of the site)
============  ==================================================  =================================================

Every role also holds its liveliness token ``alive/{id}``. ``sim/start`` and ``truth`` are readable by the sensor
roles because a simulated agent is started and fed by them (a real site has no publisher of either). Images
and audio reach the monitor and operators only. The robot and the simulator publish ``events`` too (the
robot's command announcements, the runner's agent failures); the fusion server is the only publisher of tracks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from common.bus import check_name


@dataclass(frozen=True)
class Grants:
    """Keys (relative to ``dps/<site>/``, ``{id}`` = the holder's name) a role may publish and subscribe."""

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    watch_liveliness: bool = False  # may subscribe to alive/* (see who joins and leaves)
    token: bool = True  # may declare its own liveliness token alive/{id}


_EVERYTHING_READ = ("tracks", "events", "status/*", "image/*", "audio/*", "meas/*", "robot/*/reply", "truth",
                    "sim/start")
_SIM_FED = ("sim/start", "truth")
#: what ``dps play`` republishes (every recorded message key)
_PLAYED = ("meas/*", "tracks", "events", "status/*", "image/*", "audio/*", "robot/*/cmd", "robot/*/reply",
           "truth", "sim/start")

ROLES: dict[str, Grants] = {
    "acoustic": Grants(("meas/{id}", "status/{id}", "audio/{id}"), ("tracks", *_SIM_FED)),
    "vision": Grants(("meas/{id}", "status/{id}", "image/{id}"), ("tracks", *_SIM_FED)),
    "robot": Grants(("meas/{id}", "status/{id}", "image/{id}", "robot/{id}/reply", "events"),
                    ("tracks", "robot/{id}/cmd", *_SIM_FED)),
    "fusion": Grants(("tracks", "events", "status/{id}"), ("meas/*",)),
    "monitor": Grants(("robot/*/cmd", "status/{id}"), _EVERYTHING_READ, watch_liveliness=True),
    "operator": Grants(("robot/*/cmd", "status/{id}"), _EVERYTHING_READ, watch_liveliness=True),
    "sim": Grants(("truth", "sim/start", "events", "status/{id}"),
                  ("status/*", "meas/*", "tracks", "events", *_SIM_FED), watch_liveliness=True),
    "recorder": Grants(("status/{id}",), (*_EVERYTHING_READ, "robot/*/cmd"), watch_liveliness=True),
    "player": Grants(("status/{id}", *_PLAYED), ()),
    "router": Grants(("**",), ("**",), watch_liveliness=True),
}


@dataclass
class Principal:
    """One certificate holder: its common name and roles."""

    name: str
    roles: list[str] = field(default_factory=list)


def keys_of(site: str, name: str, roles: list[str]) -> dict[str, list[str]]:
    """The absolute key expressions ``name`` may use: ``{"publish": [...], "subscribe": [...], "token": [...],
    "liveliness": [...]}`` (the union over its roles)."""
    check_name(site, "site")
    check_name(name, "name")
    root = f"dps/{site}"
    out: dict[str, list[str]] = {"publish": [], "subscribe": [], "token": [], "liveliness": []}
    for role in roles:
        if role not in ROLES:
            raise ValueError(f"'{name}' has unknown role '{role}' (roles: {', '.join(sorted(ROLES))})")
        g = ROLES[role]
        out["publish"] += [f"{root}/{k.format(id=name)}" for k in g.publish]
        out["subscribe"] += [f"{root}/{k.format(id=name)}" for k in g.subscribe]
        if g.token:
            out["token"].append(f"{root}/alive/{name}" if role != "router" else f"{root}/**")
        if g.watch_liveliness:
            out["liveliness"].append(f"{root}/alive/*" if role != "router" else f"{root}/**")
    return {k: list(dict.fromkeys(v)) for k, v in out.items()}


def zenoh_access_control(site: str, principals: dict[str, list[str]]) -> dict[str, Any]:
    """The Zenoh ``access_control`` section of the site's router for ``{name: [roles]}``.

    Default deny. Per principal, rules matched by certificate common name allow: its publications coming in
    (``put``/``delete``, ingress), its subscriptions coming in and the publications going out to it on those keys
    (``declare_subscriber`` ingress, ``put``/``delete`` egress), its liveliness token, the liveliness of others if
    it may watch them, and the subscription declarations of others going out to it (a publisher learns who
    listens, without which a client may not send at all). No queries or queryables: DPS uses none.
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    root = f"dps/{check_name(site, 'site')}"
    for name, roles in sorted(principals.items()):
        k = keys_of(site, name, roles)
        mine: list[str] = []

        def rule(suffix: str, messages: list[str], flow: str, key_exprs: list[str]) -> None:
            if key_exprs:
                rid = f"{name}:{suffix}"
                rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": messages,
                              "key_exprs": key_exprs})
                mine.append(rid)

        rule("publish", ["put", "delete"], "ingress", k["publish"])
        rule("subscribe", ["declare_subscriber"], "ingress", k["subscribe"])
        rule("deliver", ["put", "delete"], "egress", k["subscribe"])
        rule("token", ["liveliness_token"], "ingress", k["token"])
        rule("watch", ["declare_liveliness_subscriber", "liveliness_query"], "ingress", k["liveliness"])
        rule("watch_deliver", ["liveliness_token"], "egress", k["liveliness"])
        rule("listeners", ["declare_subscriber"], "egress", [f"{root}/**"])
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": mine, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def table(site: str = "<site>") -> list[tuple[str, str, str]]:
    """``(role, publishes, subscribes)`` rows of the role table, keys relative to ``dps/<site>/``."""
    rows = []
    for role, g in ROLES.items():
        sub = ", ".join(g.subscribe) + (", alive/* (liveliness)" if g.watch_liveliness else "")
        pub = ", ".join(g.publish) + (", alive/{id} (token)" if g.token and role != "router" else "")
        rows.append((role, pub, sub))
    return rows
