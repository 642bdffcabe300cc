"""In-process state of the monitoring station: decoded bus messages in, a JSON view and diffs out.

The store is pure (no bus, no I/O, no clock): every ``on_*`` method takes the decoded message and the
receive time ``rx_t`` (UNIX s) and appends *updates* (small JSON-ready dicts ``{"type": ..., ...}``) to a
pending list. :meth:`MonitorState.drain` hands them to the web layer, which pushes them to the browsers
as soon as they exist (on change, not on a tick). :meth:`MonitorState.snapshot` is the full view a new
browser starts from; :func:`apply_update` (mirrored by ``static/app.js``) applied to an earlier snapshot
with the drained updates gives the later snapshot.

Update types (the browser's ``app.js`` applies them):

- ``track``      one fused track (``data`` as in ``snapshot()["tracks"][id]`` minus the full trail,
                 ``data.trail_add`` = the new trail point or null)
                 ``data.age_s`` = seconds since the track's last measurement when it was received (the fusion
                 server's ``attrs["age_s"]``, else receive time - ``attrs["t_last_update"]``; the page adds the
                 time since ``rx_t``); ``data.stale`` = True once the track has not been republished for
                 ``track_stale_s`` (fusion stopped or restarted: drawn stale, never as confirmed)
- ``track_del``  ``id`` - a track deleted by the fusion server or expired here
- ``meas``       one agent's latest raw measurement (positions with ellipses, bearings as site angles)
- ``agent``      one agent's health row (online, state, reason, rates, clock, capture latency, drops, rejects);
                 throttled per agent, at once when online or state change. ``online`` comes from the status
                 age and the liveliness token together (:func:`fusion_server.monitor.health.agent_online`)
- ``health``     the list of problems in words, worst first (:mod:`fusion_server.monitor.health`)
- ``event``      one timeline event (also local ones: robot commands and their outcome)
- ``image``      metadata of the latest image of (agent, kind); the JPEG is served by HTTP
- ``command``    one robot command and its latest state
- ``status``     the status bar (bus, fusion rates/latency)
- ``truth``      simulator ground truth of one source (``dps sim``, or a simulated robot): people, robot, boxes
- ``robot_pose``  the robot's own pose estimate (the sensor pose of its measurements), ``path_add`` as trails
- ``audio``      one (track, agent) audio stream's row (agent, rate, level, chunks, buffered seconds, speaker);
                 throttled per stream (:mod:`fusion_server.monitor.audio`); the PCM itself goes only to the
                 browsers that asked for it, as binary frames, never in these updates
- ``audio_del``  ``keys`` - audio streams whose track was deleted (their recent audio stays downloadable)

Messages are read by attribute (the dataclasses of :mod:`common.messages`); an object missing a field
is counted in ``rejected`` by reason and never raises.
"""

from __future__ import annotations

import math
from collections import deque
from urllib.parse import quote
from typing import Any

import numpy as np

from fusion_server.monitor.audio import AudioStore, check_chunk
from fusion_server.monitor.convert import CHI2_2DOF_95, ellipse_from_cov, finite, jsonable, rgb_list
from fusion_server.monitor.health import DISCARD_WINDOW_S, STATUS_TIMEOUT_S, agent_online, health_items, link_view

__all__ = ["CHI2_2DOF_95", "MonitorState", "apply_update", "ellipse_from_cov"]

TERMINAL_STATES = ("refused", "done", "failed")


def command_text(operator: str, action: str, args: Any) -> str:
    """Timeline text of a command: ``"alice: goto_track track_id=3"``."""
    return f"{operator}: {action} {_fmt_args(args)}".strip()


class MonitorState:
    """The monitor's view of the site, fed by decoded messages; see the module docstring.

    Args:
        site: the site plan as produced by :func:`fusion_server.monitor.siteplan.load_site_plan`.
        trail_len: points kept per track trail; the robot path keeps ``4 * trail_len``.
        trail_min_step_m: a new trail point is added only after the track moved this far.
        track_timeout_s: a track not updated for this long (receive time) is dropped.
        track_stale_s: a track not republished for this long is marked stale (the fusion server republishes
            every live track at 10 Hz: silence means it stopped).
        status_timeout_s: an agent is online only if its last status arrived within this (status every 0.5 s).
        max_events: timeline length kept.
        agent_update_period_s: at most one ``agent`` update per agent per period (rates, ages).
        rate_window_s: window of the message-rate estimate.
        robot_agents: agents whose measurement sensor pose is the robot's own pose estimate.
        audio_ring_s: recent audio kept per (track, agent) stream for the WAV download.
    """

    def __init__(
        self,
        site: dict | None = None,
        trail_len: int = 150,
        trail_min_step_m: float = 0.05,
        track_timeout_s: float = 10.0,
        track_stale_s: float = 1.0,
        status_timeout_s: float = STATUS_TIMEOUT_S,
        max_events: int = 300,
        agent_update_period_s: float = 0.5,
        rate_window_s: float = 5.0,
        robot_agents: tuple[str, ...] = ("robot", "robot_cam"),
        audio_ring_s: float = 30.0,
    ) -> None:
        self.audio = AudioStore(ring_s=audio_ring_s)
        self.robot_agents = set(robot_agents)
        self.robot_pose: dict | None = None
        self.lost: dict[int, dict] = {}
        self.max_lost = 50
        self.truth: dict[str, dict] = {}
        self._robot_track_rx = -1e18
        self.site = site or {"walls": [], "boxes": [], "sensors": [], "bounds": [0.0, 0.0, 10.0, 10.0]}
        self.trail_len = trail_len
        self.trail_min_step_m = trail_min_step_m
        self.track_timeout_s = track_timeout_s
        self.track_stale_s = track_stale_s
        self.status_timeout_s = status_timeout_s
        self.health: list[dict] = []
        self._now: float | None = None  # latest time seen by check() (health ages)
        self._fusion_agent: str | None = None
        self._fusion_hist: dict[str, deque] = {}  # sensor agent -> (rx_t, too_late, measurements) of fusion statuses
        self.agent_update_period_s = agent_update_period_s
        self.rate_window_s = rate_window_s
        self.tracks: dict[int, dict] = {}
        self.trails: dict[int, deque] = {}
        self.robot_path: deque = deque(maxlen=4 * trail_len)
        self.meas: dict[str, dict] = {}
        self.agents: dict[str, dict] = {}
        self._agent_rx: dict[str, deque] = {}
        self._agent_sent_t: dict[str, float] = {}
        self.events: deque = deque(maxlen=max_events)
        self.images: dict[str, dict] = {}
        self.image_bytes: dict[str, bytes] = {}
        self.commands: dict[str, dict] = {}
        self.status: dict[str, Any] = {
            "bus_connected": False,
            "track_rate_hz": 0.0,
            "track_latency_ms_p50": None,
            "fusion": {},
        }
        self._track_rx: deque = deque(maxlen=2000)
        self._track_lat_ms: deque = deque(maxlen=200)
        self.rejected: dict[str, int] = {}
        self.pending: list[dict] = []
        self._event_seq = 0

    # ----------------------------------------------------------------------------------------- helpers
    def reject(self, reason: str) -> None:
        """Count an input the view could not use, by reason (shown in the status bar)."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _push(self, update: dict) -> None:
        self.pending.append(update)

    def drain(self) -> list[dict]:
        """Updates produced since the last call (oldest first); empties the pending list."""
        out, self.pending = self.pending, []
        return out

    def _add_event(self, t: float, kind: str, track_id: int | None, text: str, attrs: dict, source: str) -> dict:
        self._event_seq += 1
        ev = {
            "seq": self._event_seq,
            "t": t,
            "kind": kind,
            "track_id": track_id,
            "text": text,
            "attrs": jsonable(attrs) or {},
            "source": source,
        }
        self.events.append(ev)
        self._push({"type": "event", "data": ev})
        return ev

    # ----------------------------------------------------------------------------------------- tracks
    def on_track(self, msg: Any, rx_t: float) -> None:
        """Ingest a fused ``Track``; ``status == "deleted"`` removes it."""
        try:
            tid = int(msg.id)
            t = finite(msg.t)
            x = np.asarray(msg.x, dtype=float).reshape(4)
            P = np.asarray(msg.P, dtype=float).reshape(4, 4)
            status = str(msg.status)
            if not np.all(np.isfinite(x)) or not np.all(np.isfinite(P)):
                raise ValueError("not finite")
        except (AttributeError, TypeError, ValueError):
            self.reject("track_malformed")
            return
        attrs = getattr(msg, "attrs", None) or {}
        entity = getattr(msg, "entity", None)
        self._track_rx.append(rx_t)
        self._track_lat_ms.append(1e3 * (rx_t - t))
        if status == "deleted":
            self._delete_track(tid)
            return
        a_m, b_m, ang = ellipse_from_cov(P[:2, :2])
        heading = attrs.get("heading_rad") if isinstance(attrs, dict) else None
        if heading is None and math.hypot(x[2], x[3]) > 0.05:
            heading = math.atan2(x[3], x[2])
        trail = self.trails.setdefault(tid, deque(maxlen=self.trail_len))
        trail_add = None
        pt = [round(float(x[0]), 3), round(float(x[1]), 3)]
        if not trail or math.hypot(pt[0] - trail[-1][0], pt[1] - trail[-1][1]) >= self.trail_min_step_m:
            trail.append(pt)
            trail_add = pt
            if entity == "robot":
                self.robot_path.append(pt)
        if entity == "robot":
            self._robot_track_rx = rx_t
        data = {
            "id": tid,
            "t": t,
            "rx_t": rx_t,
            "x_m": float(x[0]),
            "y_m": float(x[1]),
            "vx_mps": float(x[2]),
            "vy_mps": float(x[3]),
            "ellipse": [a_m, b_m, ang],
            "status": status,
            "sources": [str(s) for s in (getattr(msg, "sources", None) or [])][:20],
            "entity": entity,
            "colours": rgb_list(attrs.get("colours")) if isinstance(attrs, dict) else [],
            "speaker": attrs.get("speaker") if isinstance(attrs, dict) else None,
            "speaker_score": jsonable(attrs.get("speaker_score")) if isinstance(attrs, dict) else None,
            "heading_rad": None if heading is None else float(heading),
            "age_s": _track_age_s(attrs, rx_t),
            "stale": False,
            "attrs": jsonable({k: v for k, v in attrs.items() if k != "colours"}) if isinstance(attrs, dict) else {},
        }
        self.tracks[tid] = data
        self._push({"type": "track", "data": dict(data), "trail_add": trail_add, "robot": entity == "robot"})
        self._update_track_stats(rx_t)

    def _delete_track(self, tid: int) -> None:
        """Remove a live track; its last state and trail are kept in ``lost`` (so a timeline click still finds it)."""
        if tid in self.tracks:
            last = dict(self.tracks.pop(tid), status="lost", trail=[list(p) for p in self.trails.pop(tid, ())])
            self.lost[tid] = last
            while len(self.lost) > self.max_lost:
                self.lost.pop(next(iter(self.lost)))
            self._push({"type": "track_del", "id": tid, "last": last})
            keys = self.audio.hide_track(tid)
            if keys:
                self._push({"type": "audio_del", "keys": keys})

    # ------------------------------------------------------------------------------------------ audio
    def on_audio(self, msg: Any, rx_t: float) -> tuple[dict, bytes] | None:
        """Ingest an ``AudioChunk`` (ring + page row); returns ``(frame header, pcm)`` to forward, None if refused.

        Audio of a track deleted here is still kept (WAV download) but not shown; audio of a track not (yet) on
        the map is shown.
        """
        reason, ok = check_chunk(msg, self.audio.max_chunk_s)
        if reason is not None:
            self.reject(reason)
            return None
        tid, agent, t, rate, pcm = ok
        show = tid in self.tracks or tid not in self.lost
        _, header, upd = self.audio.add(tid, agent, t, rate, pcm, rx_t, getattr(msg, "attrs", None), show)
        if upd is not None:
            self._push(upd)
        return header, pcm

    def _update_track_stats(self, rx_t: float) -> None:
        while self._track_rx and self._track_rx[0] < rx_t - self.rate_window_s:
            self._track_rx.popleft()
        self.status["track_rate_hz"] = len(self._track_rx) / self.rate_window_s
        if self._track_lat_ms:
            self.status["track_latency_ms_p50"] = float(np.median(self._track_lat_ms))

    def expire(self, now: float) -> None:
        """Drop tracks not heard for ``track_timeout_s`` and refresh agent rows (call ~1 Hz)."""
        for tid in [tid for tid, d in self.tracks.items() if now - d["rx_t"] > self.track_timeout_s]:
            self._delete_track(tid)
        self.check(now)
        for agent in list(self.agents):
            self._refresh_agent(agent, now, force=False)
        self._update_track_stats(now)
        self._push({"type": "status", "data": self.status_view()})

    def check(self, now: float) -> None:
        """Time-driven changes (call ~10 Hz): agents whose status stopped go offline, tracks not republished
        turn stale, and the health list follows."""
        self._now = now
        for tid, d in self.tracks.items():
            if not d.get("stale") and now - d["rx_t"] > self.track_stale_s:
                d["stale"] = True
                self._push({"type": "track", "data": dict(d), "trail_add": None, "robot": d.get("entity") == "robot"})
        for agent in list(self.agents):
            self._decide(agent, now)
        self._update_health(now)

    def _update_health(self, now: float) -> None:
        fusion = self.status.get("fusion") or {}
        items = health_items(self.agents, self._fusion_agent, fusion.get("extra"),
                             {a: list(q) for a, q in self._fusion_hist.items()},
                             bool(self.status.get("bus_connected")), now)
        if items != self.health:
            self.health = items
            self._push({"type": "health", "data": items})

    # ----------------------------------------------------------------------------------- measurements
    def on_measurement(self, msg: Any, rx_t: float) -> None:
        """Ingest a raw ``Measurement``: kept per agent (latest only) for the raw-measurement layer."""
        try:
            agent = str(msg.agent)
            t = finite(msg.t)
            sx, sy, sh = finite(msg.sensor.x_m), finite(msg.sensor.y_m), finite(msg.sensor.heading_rad)
            dets_in = list(msg.detections)
        except (AttributeError, TypeError, ValueError):
            self.reject("measurement_malformed")
            return
        dets = []
        for d in dets_in[:100]:
            try:
                kind = str(d.kind)
                z = np.asarray(d.z, dtype=float).ravel()
                R = np.asarray(d.R, dtype=float)
                if kind == "position":
                    a, b, ang = ellipse_from_cov(R.reshape(2, 2))
                    dets.append({"kind": kind, "x_m": float(z[0]), "y_m": float(z[1]), "ellipse": [a, b, ang]})
                elif kind == "bearing":
                    # site-frame angle = sensor.heading_rad + z (002 bearing model, PROTOCOL.md)
                    dets.append(
                        {
                            "kind": kind,
                            "angle_site_rad": float(sh + z[0]),
                            "sigma_rad": float(math.sqrt(max(R.reshape(1, 1)[0, 0], 0.0))),
                        }
                    )
                elif kind == "relpos":
                    c, s = math.cos(sh), math.sin(sh)
                    Rot = np.array([[c, -s], [s, c]])
                    p = Rot @ z[:2] + np.array([sx, sy])
                    a, b, ang = ellipse_from_cov(Rot @ R.reshape(2, 2) @ Rot.T)
                    dets.append({"kind": kind, "x_m": float(p[0]), "y_m": float(p[1]), "ellipse": [a, b, ang]})
                else:
                    self.reject("detection_kind_unknown")
                    continue
                dets[-1]["entity"] = getattr(d, "entity", None)
            except (AttributeError, TypeError, ValueError, IndexError, np.linalg.LinAlgError):
                self.reject("detection_malformed")
        data = {"agent": agent, "t": t, "rx_t": rx_t, "sensor": [sx, sy, sh], "detections": dets}
        self.meas[agent] = data
        self._push({"type": "meas", "data": data})
        if agent in self.robot_agents:
            self._robot_self_pose(agent, t, sx, sy, sh, rx_t)
        self._seen(agent, rx_t, role=None)

    def _robot_self_pose(self, agent: str, t: float, x_m: float, y_m: float, heading_rad: float, rx_t: float) -> None:
        """The robot's own pose estimate; it extends the robot path while no fused robot track is heard."""
        self.robot_pose = {"agent": agent, "t": t, "x_m": x_m, "y_m": y_m, "heading_rad": heading_rad, "rx_t": rx_t}
        path_add = None
        pt = [round(x_m, 3), round(y_m, 3)]
        last = self.robot_path[-1] if self.robot_path else None
        if rx_t - self._robot_track_rx > 2.0 and (
                last is None or math.hypot(pt[0] - last[0], pt[1] - last[1]) >= self.trail_min_step_m):
            self.robot_path.append(pt)
            path_add = pt
        self._push({"type": "robot_pose", "data": self.robot_pose, "path_add": path_add})

    # ------------------------------------------------------------------------------------------ agents
    def _agent_row(self, agent: str) -> dict:
        row = self.agents.get(agent)
        if row is None:
            row = {
                "agent": agent,
                "role": "",
                "online": None,
                "last_rx_t": None,
                "rate_hz": 0.0,
                "clock_offset_s": None,
                "clock_synced": None,
                "clock_error": "",
                "rejected": {},
                "rates_hz": {},
                "status_t": None,
                "last_status_rx_t": None,
                "alive_gone_t": None,
                "online_change_t": None,
                "state": None,
                "reason": "",
                "was_ready": False,
                "capture_latency_ms": None,
                "dropped_frames": 0,
                "dropped_blocks": 0,
            }
            self.agents[agent] = row
        return row

    def _seen(self, agent: str, rx_t: float, role: str | None) -> None:
        row = self._agent_row(agent)
        if role:
            row["role"] = role
        row["last_rx_t"] = rx_t
        self._agent_rx.setdefault(agent, deque(maxlen=5000)).append(rx_t)
        self._refresh_agent(agent, rx_t, force=False)

    def _refresh_agent(self, agent: str, now: float, force: bool) -> None:
        row = self._agent_row(agent)
        q = self._agent_rx.get(agent)
        if q is not None:
            while q and q[0] < now - self.rate_window_s:
                q.popleft()
            row["rate_hz"] = len(q) / self.rate_window_s
        last = self._agent_sent_t.get(agent)
        if force or last is None or now - last >= self.agent_update_period_s:
            self._agent_sent_t[agent] = now
            self._push({"type": "agent", "data": dict(row)})

    def _decide(self, agent: str, now: float) -> None:
        """Recompute the row's ``online`` (status age + liveliness); push the row at once when it changes."""
        row = self._agent_row(agent)
        online = agent_online(row, now, self.status_timeout_s)
        if online != row["online"]:
            row["online"] = online
            row["online_change_t"] = now
            self._refresh_agent(agent, now, force=True)
            self._update_health(now)

    def on_alive(self, agent: str, online: bool, rx_t: float) -> None:
        """Liveliness token of ``agent`` appeared (``online``) or vanished (process died or left).

        The token alone never makes a row online (a stopped process keeps it for the lease, 10 s): a vanished
        token makes it offline unless a status arrives after it (a restarted process under the same id).
        """
        agent = str(agent)
        row = self._agent_row(agent)
        row["link"] = "up" if online else "gone"
        row["alive_gone_t"] = None if online else rx_t
        row["alive_change_t"] = rx_t
        self._decide(agent, rx_t)
        self._refresh_agent(agent, rx_t, force=True)
        self._update_health(rx_t)

    def on_status(self, msg: Any, rx_t: float) -> None:
        """Ingest an ``AgentStatus``: clock offset/sync, stream rates, rejects by reason."""
        try:
            agent = str(msg.agent)
            role = str(getattr(msg, "role", "") or "")
        except (AttributeError, TypeError):
            self.reject("status_malformed")
            return
        row = self._agent_row(agent)
        clock = getattr(msg, "clock", None)
        if clock is not None:
            row["clock_offset_s"] = jsonable(getattr(clock, "offset_s", None))
            row["clock_synced"] = jsonable(getattr(clock, "synced", None))
            row["clock_error"] = str(getattr(clock, "error", "") or "")
        row["rejected"] = jsonable(dict(getattr(msg, "rejected", None) or {}))
        row["rates_hz"] = jsonable(dict(getattr(msg, "rates_hz", None) or {}))
        row["counters"] = jsonable(dict(getattr(msg, "counters", None) or {}))
        row["status_t"] = jsonable(getattr(msg, "t", None))
        row["last_status_rx_t"] = rx_t
        if row["alive_gone_t"] is not None and rx_t > row["alive_gone_t"]:
            row["alive_gone_t"] = None  # a status after the token vanished: a new instance is publishing
        state = getattr(msg, "state", None)
        state = str(state) if isinstance(state, str) and state else None
        prev_state = row["state"]
        row["state"] = state
        row["reason"] = str(getattr(msg, "reason", "") or "")[:300]
        row["was_ready"] = bool(row["was_ready"] or state in ("ready", "degraded"))
        row.pop("failed_by", None)  # its own status counts from now on
        extra = getattr(msg, "extra", None)
        extra = extra if isinstance(extra, dict) else {}
        row["capture_latency_ms"] = _latency(extra.get("capture_latency_ms"))
        row["link"] = link_view(extra.get("link"), extra.get("outbox"))  # its last outage (issue 22)
        row["head"] = _head(extra.get("head"))  # the robot's head: where it looks, who speaks (issue 23)
        counters = row["counters"] if isinstance(row["counters"], dict) else {}
        row["dropped_frames"] = _count(counters.get("dropped_frames"))
        row["dropped_blocks"] = _count(counters.get("dropped_blocks"))
        if role:
            row["role"] = role
        if role == "fusion" or (not role and agent.startswith("fusion")):
            self._fusion_agent = agent
            self.status["fusion"] = {
                "agent": agent,
                "rates_hz": row["rates_hz"],
                "extra": jsonable(dict(extra)),
            }
            self._fusion_history(extra.get("agents"), rx_t)
            self._push({"type": "status", "data": self.status_view()})
        self._seen(agent, rx_t, role or None)
        self._decide(agent, rx_t)
        self._refresh_agent(agent, rx_t, force=True)
        if state != prev_state or self._fusion_agent == agent:
            self._update_health(rx_t)
        if role == "sim" and isinstance(extra.get("failed_agents"), dict):  # agents it started that exited
            for name, how in list(extra["failed_agents"].items())[:50]:
                if isinstance(how, dict):
                    self._agent_failed(agent, dict(how, agent=str(name)), rx_t)

    def _fusion_history(self, per_agent: Any, rx_t: float) -> None:
        """Keep the fusion server's cumulative per-agent counts of the last ``DISCARD_WINDOW_S`` (refusal rates)."""
        if not isinstance(per_agent, dict):
            return
        for agent, st in list(per_agent.items())[:200]:
            if not isinstance(st, dict):
                continue
            q = self._fusion_hist.setdefault(str(agent), deque(maxlen=100))
            q.append((rx_t, float(_count(st.get("too_late"))), float(_count(st.get("measurements")))))
            while len(q) > 2 and q[1][0] <= rx_t - DISCARD_WINDOW_S:
                q.popleft()

    def on_truth(self, msg: Any, rx_t: float) -> None:
        """Ingest simulator ``GroundTruth`` (shown as an optional overlay, per publishing source)."""
        try:
            t = finite(msg.t)
            objs = [{"id": str(o.id), "kind": str(o.kind), "x_m": finite(o.x_m), "y_m": finite(o.y_m)}
                    for o in list(msg.objects)[:200]]
        except (AttributeError, TypeError, ValueError):
            self.reject("truth_malformed")
            return
        source = str(getattr(msg, "source", "") or "sim")
        data = {"source": source, "t": t, "objects": objs}
        self.truth[source] = data
        self._push({"type": "truth", "data": data})

    # ------------------------------------------------------------------------------------ events, images
    def on_event(self, msg: Any, rx_t: float) -> None:
        """Ingest a timeline ``Event`` from the bus."""
        try:
            t = finite(msg.t)
            kind = str(msg.kind)
            tid = getattr(msg, "track_id", None)
            tid = None if tid is None else int(tid)
        except (AttributeError, TypeError, ValueError):
            self.reject("event_malformed")
            return
        attrs = getattr(msg, "attrs", None) or {}
        source = str(getattr(msg, "source", "") or "")
        self._add_event(t, kind, tid, str(getattr(msg, "text", "") or ""), attrs, source)
        if kind == "agent_failed":
            self._agent_failed(source, attrs, rx_t)

    def _agent_failed(self, source: str, attrs: Any, rx_t: float) -> None:
        """The simulator, which started an agent, says it exited (a killed process cannot say it itself): its row
        turns ``failed`` with the exit, unless the agent itself published a status since. Only a source whose
        own status says it is the simulator is believed."""
        src_row = self.agents.get(source)
        agent = attrs.get("agent") if isinstance(attrs, dict) else None
        if not (src_row and src_row.get("role") == "sim" and isinstance(agent, str) and agent):
            return
        row = self._agent_row(agent[:64])
        if row["state"] == "failed" and row.get("failed_by") == source:
            return  # already said (the simulator repeats it in every status)
        row["failed_by"] = source
        code = attrs.get("exit_code")
        how = (f"killed by signal {-code}" if code < 0 else f"exit code {code}") if isinstance(code, int) else "exited"
        if row["state"] != "failed":
            row["reason"] = f"{how} ({row['reason']})" if row["reason"] else how
        row["state"] = "failed"
        row["alive_gone_t"] = max(rx_t, row.get("last_status_rx_t") or rx_t)
        self._decide(agent, rx_t)
        self._refresh_agent(agent, rx_t, force=True)
        self._update_health(rx_t)

    def on_image(self, msg: Any, rx_t: float) -> None:
        """Ingest an ``Image``: the JPEG is kept for the HTTP endpoint, metadata goes to the browser."""
        try:
            agent = str(msg.agent)
            kind = str(msg.kind)
            jpeg = bytes(msg.jpeg)
            t = finite(msg.t)
        except (AttributeError, TypeError, ValueError):
            self.reject("image_malformed")
            return
        if not jpeg.startswith(b"\xff\xd8"):
            self.reject("image_not_jpeg")
            return
        key = f"{agent}/{kind}"
        attrs = getattr(msg, "attrs", None) or {}
        prev = self.images.get(key)
        seq = 1 if prev is None else prev["seq"] + 1
        score = None
        if isinstance(attrs, dict):
            for k in ("match_score", "score"):
                if k in attrs:
                    score = jsonable(attrs[k])
                    break
        data = {
            "key": key,
            "agent": agent,
            "kind": kind,
            "t": t,
            "seq": seq,
            "width": int(getattr(msg, "width", 0) or 0),
            "height": int(getattr(msg, "height", 0) or 0),
            "score": score,
            "track_id": jsonable(attrs.get("track_id")) if isinstance(attrs, dict) else None,
            "attrs": jsonable(attrs) or {},
            "url": f"/api/image/{quote(agent, safe='')}/{quote(kind, safe='')}?seq={seq}",
        }
        self.images[key] = data
        self.image_bytes[key] = jpeg
        self._push({"type": "image", "data": data})
        self._seen(agent, rx_t, role=None)

    # ----------------------------------------------------------------------------------------- robot
    def on_command_sent(self, request_id: str, action: str, args: dict, operator: str, robot: str, t: float) -> None:
        """Record a command this monitor published for ``operator`` (state ``sent`` until the robot replies).

        The timeline entry comes back from the bus: the server publishes a ``robot_command`` Event naming the
        operator (see :func:`command_event`), so recordings and other monitors see who sent it too.
        """
        data = {
            "request_id": request_id,
            "action": action,
            "args": jsonable(args) or {},
            "operator": operator,
            "robot": robot,
            "t": t,
            "state": "sent",
            "detail": "",
            "progress": 0.0,
            "updated_t": t,
        }
        self.commands[request_id] = data
        while len(self.commands) > 100:
            self.commands.pop(next(iter(self.commands)))
        self._push({"type": "command", "data": data})

    def on_reply(self, msg: Any, rx_t: float) -> None:
        """Ingest a ``RobotReply``; matched to a command by ``request_id`` (unknown ids are kept too)."""
        try:
            rid = str(msg.request_id)
            state = str(msg.state)
        except (AttributeError, TypeError):
            self.reject("reply_malformed")
            return
        cmd = self.commands.get(rid)
        if cmd is None:
            cmd = {"request_id": rid, "action": "?", "args": {}, "operator": "?", "robot": "",
                   "t": jsonable(getattr(msg, "t", rx_t))}
            self.commands[rid] = cmd
        prev_state = cmd.get("state")
        cmd.update(
            state=state,
            detail=str(getattr(msg, "detail", "") or ""),
            progress=jsonable(getattr(msg, "progress", 0.0)) or 0.0,
            updated_t=rx_t,
        )
        robot = str(getattr(msg, "robot", "") or "")
        if robot:
            cmd["robot"] = robot
        self._push({"type": "command", "data": dict(cmd)})
        # the robot announces accepted/refused on the events topic itself; the outcome is added here
        if state != prev_state and state in ("done", "failed"):
            tid = cmd["args"].get("track_id") if isinstance(cmd.get("args"), dict) else None
            self._add_event(rx_t, "robot_command", tid,
                            f"{cmd['action']} {state}" + (f": {cmd['detail']}" if cmd["detail"] else ""),
                            {"request_id": rid, "state": state}, robot or "robot")

    # ------------------------------------------------------------------------------------------ views
    def set_bus_connected(self, connected: bool) -> None:
        if self.status["bus_connected"] != connected:
            self.status["bus_connected"] = connected
            self._push({"type": "status", "data": self.status_view()})
            if self._now is not None:
                self._update_health(self._now)

    def set_bus_rejected(self, rejected: dict) -> None:
        """Payloads the bus node's codec refused, by reason (``Node.rejected``: never reached ``on_*``)."""
        if self.status.get("bus_rejected") != rejected:
            self.status["bus_rejected"] = dict(rejected)
            self._push({"type": "status", "data": self.status_view()})

    def status_view(self) -> dict:
        return dict(self.status, rejected=dict(self.rejected))


    def snapshot(self) -> dict:
        """The full JSON-ready view (what a newly connected browser starts from)."""
        tracks = {}
        for tid, d in self.tracks.items():
            tracks[str(tid)] = dict(d, trail=[list(p) for p in self.trails.get(tid, ())])
        return {
            "site": self.site,
            "tracks": tracks,
            "lost": {str(k): v for k, v in self.lost.items()},
            "robot_path": [list(p) for p in self.robot_path],
            "robot_pose": self.robot_pose,
            "truth": dict(self.truth),
            "meas": dict(self.meas),
            "agents": {k: dict(v) for k, v in self.agents.items()},
            "events": list(self.events),
            "images": dict(self.images),
            "commands": dict(self.commands),
            "status": self.status_view(),
            "audio": self.audio.view(),
            "health": list(self.health),
        }


def _track_age_s(attrs: Any, rx_t: float) -> float | None:
    """Seconds since the track's last measurement, as of its reception (None when the track does not say)."""
    if not isinstance(attrs, dict):
        return None
    for key, f in (("age_s", lambda v: v), ("t_last_update", lambda v: rx_t - v)):
        v = attrs.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            return max(0.0, float(f(v)))
    return None


def _latency(v: Any) -> dict | None:
    """``{"p50", "p95", "max", "n"}`` of a status' ``capture_latency_ms`` (finite numbers only), else None."""
    if not isinstance(v, dict):
        return None
    out = {k: jsonable(v.get(k)) for k in ("p50", "p95", "max", "n")}
    return out if isinstance(out["p50"], (int, float)) and not isinstance(out["p50"], bool) else None


def _num(v: Any, lo: float, hi: float) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and \
        lo <= v <= hi else None


def _head(v: Any) -> dict | None:
    """A robot's head from its status ``extra["head"]``: ``heading_site_deg`` (where the head camera looks, site
    frame), ``hfov_deg``, ``pan_deg`` and ``speaking_site_deg`` (bearings of who speaks, at most 8); finite and in
    range only, else None."""
    if not isinstance(v, dict):
        return None
    heading = _num(v.get("heading_site_deg"), -720.0, 720.0)
    if heading is None:
        return None
    speaking = v.get("speaking_site_deg")
    speaking = speaking if isinstance(speaking, (list, tuple)) else []
    return {"heading_site_deg": heading, "hfov_deg": _num(v.get("hfov_deg"), 1.0, 360.0) or 50.0,
            "pan_deg": _num(v.get("pan_deg"), -360.0, 360.0),
            "speaking_site_deg": [b for b in (_num(x, -720.0, 720.0) for x in speaking[:8]) if b is not None]}


def _count(v: Any) -> int:
    return int(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else 0


def _fmt_args(args: Any) -> str:
    if not isinstance(args, dict) or not args:
        return ""
    return " ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in args.items())


def apply_update(view: dict, upd: dict) -> None:
    """Apply one update to a snapshot ``view`` in place: the reference for what ``app.js`` does."""
    kind = upd.get("type")
    if kind == "track":
        d = upd["data"]
        key = str(d["id"])
        trail = view["tracks"].get(key, {}).get("trail", [])
        if upd.get("trail_add") is not None:
            trail = trail + [list(upd["trail_add"])]
            if upd.get("robot"):
                view["robot_path"].append(list(upd["trail_add"]))
        view["tracks"][key] = dict(d, trail=trail)
    elif kind == "track_del":
        view["tracks"].pop(str(upd["id"]), None)
        view["lost"][str(upd["id"])] = upd["last"]
        while len(view["lost"]) > 50:
            view["lost"].pop(next(iter(view["lost"])))
    elif kind == "meas":
        view["meas"][upd["data"]["agent"]] = upd["data"]
    elif kind == "agent":
        view["agents"][upd["data"]["agent"]] = upd["data"]
    elif kind == "event":
        view["events"].append(upd["data"])
    elif kind == "image":
        view["images"][upd["data"]["key"]] = upd["data"]
    elif kind == "command":
        view["commands"][upd["data"]["request_id"]] = upd["data"]
    elif kind == "status":
        view["status"] = upd["data"]
    elif kind == "truth":
        view["truth"][upd["data"]["source"]] = upd["data"]
    elif kind == "audio":
        view["audio"][upd["data"]["key"]] = upd["data"]
    elif kind == "audio_del":
        for k in upd["keys"]:
            view["audio"].pop(k, None)
    elif kind == "health":
        view["health"] = upd["data"]
    elif kind == "robot_pose":
        view["robot_pose"] = upd["data"]
        if upd.get("path_add") is not None:
            view["robot_path"].append(list(upd["path_add"]))
