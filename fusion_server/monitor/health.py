"""Health of the site in words a guard understands, with the agent named: pure functions of the agents' rows.

:func:`agent_online` decides the online/offline state of one agent row from its status age and its liveliness
token; :func:`health_items` turns the rows and the fusion server's status into a short list of problems, worst
first, each ``{"level": "bad"|"warn"|"info", "agent": id, "kind": ..., "text": ...}``:

- ``failed``        "array1 failed at start: espeak-ng missing" (status state ``failed``; "at start" when the
                    agent never reported ready)
- ``offline``       "cam1 is offline: no status for 4 s" (an agent that was seen, then fell silent or left)
- ``degraded``      "robot is degraded: <reason>"
- ``starting``      "array1 is starting: <reason>" (info)
- ``outage``        "cam1 was cut off from the bus for 6.2 s, 12 s ago: 30 kept measurements sent, 27 too old"
                    (info, for ``OUTAGE_SHOW_S`` after its link came back; from the status ``extra["link"]`` and
                    ``extra["outbox"]``, :func:`link_view`)
- ``behind``        "cam1 is 12 s behind: its detections are being discarded" (from the fusion server's
                    per-agent arrival statistics ``extra["agents"][id]``: ``lag_ms_p50``, ``too_late``)
- ``discarded``     "fusion discarded 3 of cam1's measurements in the last 5 s as too late"
- ``clock_ahead``   "cam1's clock is 2.0 s ahead of the fusion server: its measurements are refused" (median lag
                    below -``CLOCK_AHEAD_WARN_S``; "refused" once the fusion server counts ``future`` refusals)
- ``fusion_offline`` "fusion is offline" (no fusion status within the status timeout, or never one)
- ``fusion_idle``   "fusion: no measurements for 5 s" (``extra["last_measurement_age_s"]``)
- ``bus``           "monitor: not connected to the bus"

Absent fields (an older fusion server without ``extra["agents"]``) simply produce no item; junk values are
ignored, never raised on.
"""

from __future__ import annotations

import math
from typing import Any

#: an agent is online only if its last status arrived less than this long ago (status period 0.5 s)
STATUS_TIMEOUT_S = 1.6
#: a per-agent lag above this (median arrival - capture, s) is reported as "behind"
BEHIND_WARN_S = 1.0
#: a per-agent lag below minus this (its stamps ahead of the fusion server's clock, s) is reported as "clock ahead"
CLOCK_AHEAD_WARN_S = 0.5
#: too-late refusals counted over this window (s) of fusion statuses
DISCARD_WINDOW_S = 5.0
#: the fusion server idle (no measurement) for longer than this is reported
FUSION_IDLE_S = 5.0

#: an agent's last outage is shown for this long after its link came back, s
OUTAGE_SHOW_S = 60.0

LEVEL_ORDER = {"bad": 0, "warn": 1, "info": 2}


def _num(v: Any) -> float | None:
    """``float(v)`` if it is a finite number, else None (never raises)."""
    if isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def agent_online(row: dict, now: float, timeout_s: float = STATUS_TIMEOUT_S) -> bool | None:
    """Online state of one agent row at receive time ``now`` (UNIX s, the monitor's clock).

    Online only if a status arrived within ``timeout_s`` and the liveliness token did not vanish after it.
    Offline when the last status is older (a stopped process, a cut link: the token lingers for the lease,
    the statuses stop at once) or the token vanished after the last status (process died or left).
    None when nothing decides yet (a token seen but no status yet, or only measurements heard).
    """
    ls = _num(row.get("last_status_rx_t"))
    gone = _num(row.get("alive_gone_t"))
    if ls is None:
        return False if gone is not None else None
    if gone is not None and gone >= ls:
        return False
    return now - ls < timeout_s


def link_view(link: Any, outbox: Any) -> dict | None:
    """The outage numbers of an agent's status (``extra["link"]``, ``extra["outbox"]`` of common/node.py):
    ``outages``, ``last_outage_s``, ``since_up_s``, ``sent``, ``expired`` (None when absent or junk)."""
    if not isinstance(link, dict):
        return None
    out = {k: _num(link.get(k)) for k in ("outages", "last_outage_s", "since_up_s")}
    ob = outbox if isinstance(outbox, dict) else {}
    out.update({k: _num(ob.get(k)) for k in ("sent", "expired")})
    return out


def _fmt_s(s: float) -> str:
    return f"{s:.1f} s" if s < 10 else f"{s:.0f} s"


def _item(level: str, agent: str, kind: str, text: str) -> dict:
    return {"level": level, "agent": agent, "kind": kind, "text": text}


def agent_items(row: dict, now: float) -> list[dict]:
    """Problems of one agent (its own status and liveliness)."""
    agent = str(row.get("agent", "?"))
    state = row.get("state")
    reason = str(row.get("reason") or "").strip()
    online = row.get("online")
    out = []
    if state == "failed":
        when = "failed" if row.get("was_ready") else "failed at start"
        out.append(_item("bad", agent, "failed", f"{agent} {when}: {reason or 'no reason given'}"))
        return out
    if online is False and row.get("last_status_rx_t") is not None:
        age = max(0.0, now - float(row["last_status_rx_t"]))
        left = " (left the bus)" if _num(row.get("alive_gone_t")) is not None else ""
        out.append(_item("bad", agent, "offline", f"{agent} is offline: no status for {max(1, round(age))} s{left}"))
        return out
    if state == "degraded":
        out.append(_item("warn", agent, "degraded", f"{agent} is degraded: {reason or 'no reason given'}"))
    elif state == "starting" and online:
        out.append(_item("info", agent, "starting", f"{agent} is starting: {reason or 'starting up'}"))
    link = row.get("link") if isinstance(row.get("link"), dict) else {}
    lost, since = link.get("last_outage_s"), link.get("since_up_s")
    if online and lost is not None and since is not None and since < OUTAGE_SHOW_S:
        kept = "" if link.get("sent") is None else \
            f": {link['sent']:.0f} kept measurements sent, {link.get('expired') or 0:.0f} too old (counted)"
        out.append(_item("info", agent, "outage", f"{agent} was cut off from the bus for {_fmt_s(lost)}, "
                                                  f"{_fmt_s(since)} ago{kept}"))
    return out


def fusion_agent_items(agent: str, stats: Any, history: list[tuple[float, float, float]] | None) -> list[dict]:
    """What the fusion server says about one sensor agent's measurements.

    Args:
        agent: the sensor agent's id.
        stats: the fusion status' ``extra["agents"][agent]`` (``lag_ms_p50``, ``lag_ms_p95``, ``too_late``,
            ``measurements``, ``rejected``, ``last_arrival_age_s``); anything else is ignored.
        history: ``(rx_t, too_late, measurements)`` of the fusion statuses of the last ``DISCARD_WINDOW_S``,
            oldest first (the counts are cumulative); the differences give the recent refusals.
    """
    if not isinstance(stats, dict):
        return []
    lag_s = _num(stats.get("lag_ms_p50"))
    lag_s = None if lag_s is None else lag_s / 1e3
    d_late = d_meas = 0.0
    if history and len(history) >= 2:
        d_late = max(0.0, history[-1][1] - history[0][1])
        d_meas = max(0.0, history[-1][2] - history[0][2])
    if lag_s is not None and lag_s <= -CLOCK_AHEAD_WARN_S:
        refused = (_num(stats.get("future")) or 0.0) > 0
        tail = "its measurements are refused" if refused else "its measurements look as if from the future"
        return [_item("bad" if refused else "warn", agent, "clock_ahead",
                      f"{agent}'s clock is {_fmt_s(-lag_s)} ahead of the fusion server: {tail}")]
    if lag_s is not None and lag_s >= BEHIND_WARN_S:
        if d_late > 0 and d_late >= 0.5 * max(d_meas, 1.0):
            tail = "its detections are being discarded"
            level = "bad"
        elif d_late > 0:
            tail = f"{d_late:.0f} of its measurements discarded in {DISCARD_WINDOW_S:.0f} s"
            level = "bad"
        else:
            tail = "its detections arrive late"
            level = "warn"
        return [_item(level, agent, "behind", f"{agent} is {_fmt_s(lag_s)} behind: {tail}")]
    if d_late > 0:
        return [_item("warn", agent, "discarded",
                      f"fusion discarded {d_late:.0f} of {agent}'s measurements in the last "
                      f"{DISCARD_WINDOW_S:.0f} s as too late")]
    return []


def fusion_items(fusion_row: dict | None, extra: Any, now: float) -> list[dict]:
    """The fusion server's own health: offline, idle."""
    if fusion_row is None:
        return [_item("bad", "fusion", "fusion_offline", "fusion is offline: no status received")]
    name = str(fusion_row.get("agent", "fusion"))
    if fusion_row.get("online") is False and fusion_row.get("state") != "failed":
        ls = _num(fusion_row.get("last_status_rx_t"))
        age = "" if ls is None else f": no status for {max(1, round(now - ls))} s"
        return [_item("bad", name, "fusion_offline", f"{name} is offline{age}")]
    out = []
    if fusion_row.get("state") in ("degraded", "failed"):  # its own reason says it (agent_items)
        return out
    idle = _num(extra.get("last_measurement_age_s")) if isinstance(extra, dict) else None
    if idle is not None and idle >= FUSION_IDLE_S and fusion_row.get("online"):
        out.append(_item("warn", name, "fusion_idle", f"{name}: no measurements for {max(1, round(idle))} s"))
    return out


def health_items(agents: dict[str, dict], fusion_agent: str | None, fusion_extra: Any,
                 fusion_history: dict[str, list], bus_connected: bool, now: float) -> list[dict]:
    """Every problem of the site, worst first (then by agent name).

    Args:
        agents: agent id -> row (``online`` already decided by :func:`agent_online`; ``state``, ``reason``,
            ``was_ready``, ``last_status_rx_t``, ``alive_gone_t``).
        fusion_agent: id of the fusion server's row (None: no fusion status seen yet).
        fusion_extra: the fusion status' ``extra`` dict.
        fusion_history: sensor agent id -> ``(rx_t, too_late, measurements)`` list, see
            :func:`fusion_agent_items`.
        bus_connected: the monitor's own bus session sees a router or peer.
        now: the monitor's clock (UNIX s).
    """
    items: list[dict] = []
    if not bus_connected:
        items.append(_item("bad", "monitor", "bus", "monitor: not connected to the bus"))
    fusion_row = agents.get(fusion_agent) if fusion_agent else None
    items += fusion_items(fusion_row, fusion_extra, now)
    per = fusion_extra.get("agents") if isinstance(fusion_extra, dict) else None
    fusion_up = bool(fusion_row and fusion_row.get("online"))
    for agent in sorted(agents):
        row = agents[agent]
        own = agent_items(row, now)
        if agent == fusion_agent:  # its offline item comes from fusion_items
            own = [i for i in own if i["kind"] != "offline"]
        items += own
        if fusion_up and isinstance(per, dict) and agent in per and not any(i["level"] == "bad" for i in own):
            items += fusion_agent_items(agent, per[agent], fusion_history.get(agent))
    if fusion_up and isinstance(per, dict):  # sensors the fusion server hears but this monitor has no row for
        for agent in sorted(set(per) - set(agents)):
            items += fusion_agent_items(str(agent), per[agent], fusion_history.get(agent))
    items.sort(key=lambda i: (LEVEL_ORDER.get(i["level"], 9), i["agent"], i["kind"]))
    return items
