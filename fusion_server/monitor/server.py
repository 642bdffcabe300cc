"""``dps monitor``: the monitoring station web server (FastAPI + uvicorn), fed by the bus.

One process: a :class:`~common.node.Node` subscribes to tracks, events, status, images, raw measurements,
robot replies and liveliness; each Zenoh callback only hands the decoded message to the asyncio loop
(``loop.call_soon_threadsafe``), where :class:`~fusion_server.monitor.state.MonitorState` (the one owner of
the view) ingests it and the resulting updates are pushed to every browser over ``/ws`` at once (on change,
no tick). HTTP:

- ``GET /`` the page, ``/static/*`` its assets (all local: no CDN, no external fonts);
- ``GET /api/state`` the full view (JSON; ``health`` = the problems in words, ``agents`` = the rows with
  ``online``, ``state``, ``reason``), ``GET /api/health`` the problems alone, ``GET /api/image/<agent>/<kind>``
  the latest JPEG;
- ``GET /api/tracks/<id>/audio.wav`` the track's recent beamformed audio (last ``audio_ring_s``) as a WAV;
- ``POST /api/login``, ``POST /api/logout``, ``GET /api/whoami``: named accounts and sessions
  (:mod:`fusion_server.monitor.auth`);
- ``POST /api/robot/command`` ``{"action", "args"}``: operators only (a session with its ``X-CSRF-Token``, or a
  legacy operator token; 403 otherwise); publishes a :class:`~common.messages.RobotCommand` on
  ``dps/<site>/robot/<robot>/cmd``; every command and refusal goes to the audit log
  (:mod:`fusion_server.monitor.audit`), ``GET /api/audit`` shows operators its recent lines.

Every request passes :class:`~fusion_server.monitor.security.SiteGuard` first (Host, Origin, security headers).

WebSocket ``/ws``: server -> page text frames are the snapshot and the update batches; binary frames are audio
chunks (:func:`~fusion_server.monitor.audio.audio_frame`), sent only to a page that asked with the text message
``{"type": "listen", "track_id": 7, "on": true, "agent": null}`` (any role: listening is not a command); the
server answers ``{"type": "listen", "track_id", "agent", "on", "ok", "detail"}`` and sends ``on: false`` by
itself when the track is deleted.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import signal
import sqlite3
import time
import uuid
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, Literal

from fastapi import FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, field_validator

from common.messages import (ROBOT_ACTIONS, AgentStatus, AudioChunk, Event, GroundTruth, Image, Measurement,
                             RobotCommand, RobotReply, Track)
from common.node import Node, NodeConfig
from fusion_server.monitor.accounts import UserStore, users_path
from fusion_server.monitor.audio import Listeners, wav_download
from fusion_server.monitor.audit import AuditLog
from fusion_server.monitor.auth import Auth
from fusion_server.monitor.security import (BadRequest, SiteGuard, allowed_host_set, check_command_args,
                                             check_seconds, read_json_body, split_host)
from fusion_server.monitor.siteplan import load_site_plan
from fusion_server.monitor.state import MonitorState, command_text
from fusion_server.monitor.tls import TlsFiles

log = logging.getLogger("dps.monitor")
STATIC_DIR = Path(__file__).resolve().parent / "static"


class OperatorConfig(BaseModel):
    """One person allowed to command the robot."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(..., min_length=1, max_length=64, description="shown in the command log and events")
    token: str = Field(..., min_length=8, description="secret sent as X-DPS-Token header / login field")


class MonitorConfig(NodeConfig):
    """Settings of ``dps monitor`` (plus the common bus/clock settings of every node)."""

    agent_id: str = Field("monitor", description="id of the monitor on the bus")
    bind: str = Field("127.0.0.1", description="HTTP bind address (127.0.0.1: this machine only)")
    port: int = Field(8080, ge=0, le=65535, description="HTTP port")
    site_plan: str | None = Field(None, description="scenario (agents/sim/scenarios/*.yaml) or site YAML with the plan")
    robot_id: str = Field("robot", description="robot key chunk: commands go to dps/<site>/robot/<robot_id>/cmd")
    robot_pose_agents: list[str] | None = Field(
        None,
        description="agents whose measurement sensor pose is the robot's own pose (default: robot_id, <robot_id>_cam)",
    )
    operators: list[OperatorConfig] = Field(
        default_factory=list, description="legacy shared operator tokens (deprecated: use named accounts, "
        "dps monitor user add); kept while dps demo and older deployments still give them")
    users_file: str | None = Field(
        None, description="named accounts (dps monitor user add NAME --role operator|viewer); relative to the "
        "config's directory; default monitor_users.json next to the config")
    command_log: str | None = Field(
        None, description="audit log (JSON Lines) of every robot command, refusal and result; relative to the "
        "config's directory; default monitor_audit.jsonl next to the config")
    history_file: str | None = Field(
        None, description="the event history (SQLite): every timeline event and robot command, shown after a reload "
        "or a restart; relative to the config's directory; default monitor_events.sqlite next to the config")
    history_max_rows: int = Field(200_000, ge=100, le=10_000_000, description="events kept in the history at most")
    recordings_dir: str | None = Field(
        None, description="where dps record writes its MCAP files (relative to the config's directory): each "
        "event of the history links to the recording that covers its time")
    anonymous_view: bool = Field(
        True, description="anyone who reaches the page sees the site; false: only logged-in users (viewers and "
        "operators) get the state, images, audio and the WebSocket")
    session_idle_s: float = Field(4 * 3600.0, gt=0, le=7 * 86400, description="a session unused this long ends (s)")
    session_max_s: float = Field(12 * 3600.0, gt=0, le=30 * 86400, description="a session ends this long after login (s)")
    login_max_failures: int = Field(5, ge=1, le=1000, description="failed logins per client address and per name ...")
    login_window_s: float = Field(300.0, gt=0, le=86400, description="... in this window (s); beyond: 429")
    trail_len: int = Field(150, ge=2, le=5000, description="points kept per track trail")
    track_timeout_s: float = Field(6.0, gt=0, description="drop a track not republished for this long (s)")
    track_stale_s: float = Field(
        1.0, gt=0, description="draw a track stale (never as confirmed) when not republished for this long (s); "
        "the fusion server republishes every live track at 10 Hz")
    status_timeout_s: float = Field(
        1.6, gt=0, le=60, description="an agent is online only if its last status arrived within this (s); "
        "agents publish one every 0.5 s")
    nudge_max_m: float = Field(1.0, gt=0, le=2.0, description="largest manual nudge step")
    nudge_step_m: float = Field(0.5, gt=0, le=2.0, description="step of the nudge arrows on the page")
    patrol_waypoints_m: list[tuple[float, float]] | None = Field(
        None, description="patrol loop sent with 'patrol' (default: the plan's, else a loop inside the bounds)")
    audio_ring_s: float = Field(30.0, gt=0, le=600, description="recent audio kept per track for the WAV download (s)")
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="site addresses the page is reached by besides the bind address ('name' = on this port, "
        "'name:port' e.g. behind a reverse proxy); any other Host header or browser Origin is refused (403)")
    max_browsers: int = Field(32, ge=1, le=1000, description="WebSocket clients served at once (more: refused)")
    ws_idle_s: float = Field(
        90.0, gt=0, le=3600, description="a WebSocket client that sent nothing for this long is dropped "
        "(the page pings every 20 s)")
    site_margin_m: float = Field(
        1.0, ge=0, le=50, description="a goto_point / patrol point may lie this far outside the site plan's bounds")
    max_body_bytes: int = Field(16384, ge=256, le=1 << 20, description="largest request body read (413 beyond)")
    tls: Literal["self_signed"] | TlsFiles | None = Field(
        None, description="HTTPS: {cert, key} (PEM files, e.g. the site's; relative to the config's directory), or "
        "self_signed (made in <work_dir>/monitor_tls); none = plain HTTP (only sensible on 127.0.0.1)")
    work_dir: str | None = Field(None, description="where generated files go (the self-signed certificate); "
                                 "default the config's directory")

    @field_validator("allowed_hosts")
    @classmethod
    def _hosts(cls, v: list[str]) -> list[str]:
        for h in v:
            if split_host(h) is None:
                raise ValueError(f"{h!r} is not a host name, address, or host:port")
        return v


# ------------------------------------------------------------------------------------------------- hub
class Hub:
    """Owns the state and the browser connections; every method runs on the asyncio loop thread."""

    def __init__(self, state: MonitorState, extra: dict | None = None) -> None:
        self.state = state
        self.extra = extra or {}  # constant fields added to every snapshot (robot id, nudge step)
        self.clients: set[asyncio.Queue] = set()
        self.loop: asyncio.AbstractEventLoop | None = None
        self._flush_scheduled = False
        self.dropped_clients = 0
        self.idle_dropped = 0
        self.listeners = Listeners(self._send)  # which page listens to which track's audio
        self.audit: AuditLog | None = None  # the robot's replies add their result to it
        self.history: Any = None  # fusion_server.monitor.history.EventHistory: every event, on disk
        self.auth: Any = None  # fusion_server.monitor.auth.Auth (login counters for the status)

    def from_thread(self, method: str, *args: Any) -> None:
        """Called from a bus thread: hand the message to the loop and return at once."""
        loop = self.loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self.ingest, method, args)
            except RuntimeError:  # loop closing during shutdown
                pass

    def ingest(self, method: str, args: tuple) -> None:
        try:
            prev = self._reply_state(args[0]) if method == "on_reply" else None
            out = getattr(self.state, method)(*args)
            if method == "on_audio" and out is not None:
                self.listeners.forward(*out, self.clients)
            if method == "on_reply":
                self._audit_result(args[0], prev)
        except Exception:  # a bad message must never stop the monitor
            log.exception("ingest %s failed", method)
            self.state.reject("ingest_error")
        self.schedule_flush()

    def _reply_state(self, msg: Any) -> str | None:
        cmd = self.state.commands.get(str(getattr(msg, "request_id", "")))
        return cmd.get("state") if cmd else None

    def _audit_result(self, msg: Any, prev: str | None) -> None:
        """A command this monitor sent reached a final state: its result goes to the audit log."""
        cmd = self.state.commands.get(str(getattr(msg, "request_id", "")))
        if self.audit is None or cmd is None or prev is None or cmd.get("operator") in (None, "?"):
            return
        if cmd["state"] != prev and cmd["state"] in ("refused", "done", "failed"):
            self.audit.append({"t": time.time(), "operator": cmd["operator"], "action": cmd["action"],
                               "args": cmd["args"], "request_id": cmd["request_id"], "result": cmd["state"],
                               "detail": cmd.get("detail", ""), "by": "robot"})

    def schedule_flush(self) -> None:
        # Coalesce the messages that arrived in the same loop turn into one batch, then push immediately.
        if not self._flush_scheduled and self.loop is not None:
            self._flush_scheduled = True
            self.loop.call_soon(self.flush)

    def _send(self, q: asyncio.Queue, item: str | bytes) -> None:
        try:
            q.put_nowait(item)
        except asyncio.QueueFull:  # a stalled browser: restart it from a snapshot
            self.clients.discard(q)
            self.dropped_clients += 1

    def flush(self) -> None:
        self._flush_scheduled = False
        updates = self.state.drain()
        if self.history is not None:
            for u in updates:
                if u.get("type") == "event":
                    self.history.add(u["data"])
        if self.listeners.by_client and updates:
            self.listeners.stop_deleted(updates)
        if not updates or not self.clients:
            return
        try:
            body = json.dumps(updates, separators=(",", ":"), allow_nan=False)
        except ValueError:  # a non-finite number slipped through: drop only the updates carrying one
            good = []
            for u in updates:
                try:
                    good.append(json.dumps(u, separators=(",", ":"), allow_nan=False))
                except ValueError:
                    self.state.reject("non_finite_view")
            body = "[" + ",".join(good) + "]"
        text = f'{{"type":"batch","server_t":{time.time()!r},"updates":{body}}}'
        for q in list(self.clients):
            self._send(q, text)

    def snapshot_text(self) -> str:
        snap = dict(self.state.snapshot(), **self.extra)
        return json.dumps({"type": "snapshot", "server_t": time.time(), "data": snap}, separators=(",", ":"))


# ------------------------------------------------------------------------------------------------- app
def create_app(cfg: MonitorConfig, hub: Hub, publish: Any, now: Any = time.time, on_startup: Any = None,
               users: UserStore | None = None, audit: AuditLog | None = None, history: Any = None,
               recordings: Any = None):
    """The ASGI app. ``publish(key, msg)`` puts a message on the bus; ``on_startup(loop)`` wires it.
    ``history``: an EventHistory (the timeline on disk, ``/api/events``); ``recordings``: a RecordingIndex."""
    auth = Auth(cfg, users if users is not None else UserStore(cfg.users_file))
    audit = audit if audit is not None else AuditLog(cfg.command_log)
    hub.audit = audit
    hub.auth = auth
    hub.history = history

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        hub.loop = asyncio.get_running_loop()
        if on_startup is not None:
            on_startup(hub.loop)
        ticker = asyncio.create_task(_tick())
        yield
        ticker.cancel()

    async def _tick() -> None:
        # 10 Hz: an agent whose status stopped goes offline within status_timeout_s + 0.1 s, a track not
        # republished turns stale; once a second tracks expire and rates refresh.
        k = 0
        while True:
            await asyncio.sleep(0.1)
            k += 1
            if k % 10 == 0:
                hub.state.expire(time.time())
            else:
                hub.state.check(time.time())
            hub.flush()

    app = FastAPI(title="DPS monitoring station", lifespan=lifespan, docs_url=None, redoc_url=None)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    cmd_key = f"dps/{cfg.site}/robot/{cfg.robot_id}/cmd"
    events_key = f"dps/{cfg.site}/events"

    app.include_router(auth.router())

    def _may_view(request: Request) -> None:
        if not cfg.anonymous_view and auth.caller(request).name is None:
            raise HTTPException(401, "log in to see the site (anonymous_view is off)")
    app.state.auth = auth

    @app.get("/")
    async def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    @app.get("/favicon.ico")
    async def favicon() -> Response:
        return Response(status_code=204)

    @app.get("/api/state")
    async def api_state(request: Request) -> JSONResponse:
        _may_view(request)
        return JSONResponse(dict(hub.state.snapshot(), robot=cfg.robot_id, nudge_step_m=cfg.nudge_step_m))

    @app.get("/api/health")
    async def api_health(request: Request) -> dict:
        _may_view(request)
        agents = {a: {k: r.get(k) for k in ("online", "state", "reason", "role", "last_status_rx_t")}
                  for a, r in hub.state.agents.items()}
        return {"t": time.time(), "items": list(hub.state.health), "agents": agents}

    @app.get("/api/audit")
    async def api_audit(request: Request, limit: int = 100) -> JSONResponse:
        """The audit log's recent lines, newest last: operators only."""
        if auth.caller(request).role != "operator":
            raise HTTPException(403, "the audit log is shown to operators")
        return JSONResponse({"items": audit.last(max(1, min(limit, 500)))}, headers={"Cache-Control": "no-store"})

    @app.get("/api/events")
    async def api_events(request: Request, kind: str | None = None, since: float | None = None,
                         until: float | None = None, limit: int = 200) -> JSONResponse:
        """The event history (on disk), newest ``limit`` matching, oldest first; each with the recording that
        covers its time when there is one. ``since`` / ``until``: UNIX s."""
        _may_view(request)
        for name, v in (("since", since), ("until", until)):
            if v is not None and not math.isfinite(v):
                raise BadRequest(400, f"{name}: not a finite time")
        if kind is not None and len(kind) > 64:
            raise BadRequest(400, "kind: too long")
        if history is None:
            items = [e for e in hub.state.events if (not kind or e["kind"] == kind)
                     and (since is None or e["t"] >= since) and (until is None or e["t"] <= until)]
            return JSONResponse({"items": items[-max(1, min(limit, 5000)):], "kinds": sorted(
                {e["kind"] for e in hub.state.events}), "stored": False}, headers={"Cache-Control": "no-store"})
        from fusion_server.monitor.history import history_kinds_and_items

        body = history_kinds_and_items(history, recordings, kind, since, until, max(1, min(limit, 5000)))
        return JSONResponse({**body, "stored": True}, headers={"Cache-Control": "no-store"})

    @app.get("/api/recordings/{name}")
    async def recording_file(request: Request, name: str) -> Response:
        """One MCAP file of the recordings directory (open it in Foxglove, or replay it with dps play)."""
        _may_view(request)
        path = recordings.path_of(name) if recordings is not None else None
        if path is None:
            raise HTTPException(404, "no such recording")
        return FileResponse(path, media_type="application/octet-stream", filename=name,
                            headers={"Cache-Control": "no-store"})

    @app.get("/api/image/{agent}/{kind}")
    async def image(request: Request, agent: str, kind: str) -> Response:
        _may_view(request)
        data = hub.state.image_bytes.get(f"{agent}/{kind}")
        if data is None:
            raise HTTPException(404, f"no {kind} image from {agent}")
        return Response(data, media_type="image/jpeg", headers={"Cache-Control": "no-store"})

    @app.get("/api/tracks/{track_id}/audio.wav")
    async def track_audio_wav(request: Request, track_id: int, agent: str | None = None,
                              seconds: float | None = None) -> Response:
        """The recent audio of a track (stream of ``agent``, default the one heard last) as 16-bit mono WAV."""
        _may_view(request)
        seconds = check_seconds(seconds, cfg.audio_ring_s)
        if agent is not None and len(agent) > 128:
            raise HTTPException(400, "field 'agent': too long")
        try:
            data, headers = wav_download(hub.state.audio, track_id, agent, seconds)
        except LookupError as e:
            raise HTTPException(404, str(e)) from None
        except ValueError as e:
            raise HTTPException(400, str(e)) from None
        return Response(data, media_type="audio/wav", headers=headers)

    @app.exception_handler(BadRequest)
    async def bad_request(request: Request, exc: BadRequest) -> JSONResponse:
        return JSONResponse({"detail": exc.detail}, status_code=exc.status)

    refusals = {"not logged in": "robot commands need an operator: log in (or send an operator token)",
                "viewer": "a viewer cannot command the robot: log in as an operator",
                "csrf": "header 'X-CSRF-Token': missing or wrong"}

    def _parse_command(body: Any) -> tuple[str, dict]:
        action = body.get("action") if isinstance(body, dict) else None
        if not isinstance(action, str) or action not in ROBOT_ACTIONS:
            raise BadRequest(400, f"field 'action': must be one of {list(ROBOT_ACTIONS)}")
        args = body.get("args") or {}
        if not isinstance(args, dict):
            raise BadRequest(400, "field 'args': must be an object")
        return action, check_command_args(
            action, args, bounds=hub.state.site.get("bounds"), margin_m=cfg.site_margin_m,
            nudge_max_m=cfg.nudge_max_m, tracks=hub.state.tracks,
            default_patrol=lambda: cfg.patrol_waypoints_m or hub.state.site.get("patrol") or _default_patrol(
                hub.state.site))

    @app.post("/api/robot/command")
    async def robot_command(request: Request) -> dict:
        # Who asks is decided from the headers and the cookie alone: nothing of the body is read before that.
        c = auth.caller(request)
        client = request.client.host if request.client else "?"
        who = {"operator": c.name, "role": c.role, "via": c.via, "client": client}
        why = auth.command_refusal(c, request.headers)
        if why is not None:
            log.warning("refused robot command from %s (%s): %s", c.name or "anonymous", client, why)
            audit.refused({"t": now(), **who, "result": "refused", "refused": why})
            raise HTTPException(403, refusals[why])
        try:
            action, args = _parse_command(await read_json_body(request, cfg.max_body_bytes))
        except BadRequest as e:
            audit.refused({"t": now(), **who, "result": "refused", "refused": f"bad request: {e.detail}"})
            raise
        rid = uuid.uuid4().hex
        t = now()
        # sender = this process (the robot checks it against its allowed senders); the operator is named in the
        # audit log, the monitor's log and a robot_command Event on the bus.
        cmd = RobotCommand(request_id=rid, sender=cfg.agent_id, t=t, action=action, args=args)
        publish(cmd_key, cmd)
        hub.state.on_command_sent(rid, action, args, c.name, cfg.robot_id, t)
        hub.flush()
        publish(events_key, Event(t=t, kind="robot_command", track_id=args.get("track_id"),
                                  text=command_text(c.name, action, args), source=cfg.agent_id,
                                  attrs={"request_id": rid, "operator": c.name, "action": action, "state": "sent"}))
        log.info("robot command %s by %s from %s: %s %s", rid, c.name, client, action, args)
        audit.append({"t": t, **who, "sender": cfg.agent_id, "action": action, "args": args, "request_id": rid,
                      "result": "sent"})
        return {"request_id": rid, "operator": c.name, "sender": cfg.agent_id, "action": action, "args": args}

    @app.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        if not cfg.anonymous_view and auth.caller(websocket).name is None:
            hub.state.reject("ws_not_logged_in")
            await websocket.close(code=1008)  # before accept: HTTP 403
            return
        if len(hub.clients) >= cfg.max_browsers:
            hub.state.reject("ws_too_many")
            await websocket.close(code=1013)  # before accept: HTTP 403; the page retries every second
            return
        await websocket.accept()
        q: asyncio.Queue = asyncio.Queue(maxsize=2000)
        snap = hub.snapshot_text()  # then register at once: no update between the two is missed
        hub.clients.add(q)
        await websocket.send_text(snap)

        async def sender() -> None:
            while True:
                item = await q.get()
                if q not in hub.clients:  # overflowed: resynchronise from a fresh snapshot
                    while not q.empty():
                        q.get_nowait()
                    item = hub.snapshot_text()
                    hub.clients.add(q)
                if isinstance(item, bytes):
                    await websocket.send_bytes(item)
                else:
                    await websocket.send_text(item)

        async def receiver() -> None:
            while True:
                try:
                    m = await asyncio.wait_for(websocket.receive(), cfg.ws_idle_s)
                except asyncio.TimeoutError:  # silent for ws_idle_s: not our page (it pings), or gone
                    hub.idle_dropped += 1
                    await websocket.close(code=1001)
                    return
                if m.get("type") == "websocket.disconnect":
                    return
                text = m.get("text")
                if text is None or len(text) > 4096:
                    hub.state.reject("ws_bad_message")
                    continue
                if text == '{"type":"ping"}':
                    continue
                if not hub.listeners.on_message(q, text, hub.state.audio):
                    hub.state.reject("ws_bad_message")

        tasks = [asyncio.create_task(sender()), asyncio.create_task(receiver())]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                exc = task.exception()
                if exc is not None and not isinstance(exc, WebSocketDisconnect):
                    # closed mid-send (the exception type depends on uvicorn's ws backend)
                    log.debug("browser connection ended: %r", exc)
        finally:
            for task in tasks:
                task.cancel()
            hub.clients.discard(q)
            hub.listeners.by_client.pop(q, None)

    allowed = allowed_host_set(cfg.bind, cfg.port, cfg.allowed_hosts, tls=cfg.tls is not None)
    return SiteGuard(app, allowed, tls=cfg.tls is not None, on_refused=hub.state.reject)


# ------------------------------------------------------------------------------------------------- main
def _default_patrol(site: dict) -> list[tuple[float, float]]:
    """A loop 20 % inside the site bounds (when neither the config nor the plan gives patrol points)."""
    x0, y0, x1, y1 = site["bounds"]
    dx, dy = 0.2 * (x1 - x0), 0.2 * (y1 - y0)
    return [(x0 + dx, y0 + dy), (x1 - dx, y0 + dy), (x1 - dx, y1 - dy), (x0 + dx, y1 - dy)]


def wire_bus(node: Node, hub: Hub) -> None:
    """Subscribe the monitor to everything it shows; callbacks only hop to the loop."""
    k = node.keys

    def sub(key: str, method: str, typ: type) -> None:
        node.subscribe(key, lambda msg: hub.from_thread(method, msg, time.time()), typ)

    sub(k.tracks, "on_track", Track)
    sub(k.events, "on_event", Event)
    sub(k.status_all, "on_status", AgentStatus)
    sub(k.images_all, "on_image", Image)
    sub(k.measurements_all, "on_measurement", Measurement)
    sub(k.robot_reply_all, "on_reply", RobotReply)
    sub(k.truth, "on_truth", GroundTruth)
    sub(k.audio_all, "on_audio", AudioChunk)
    node.watch_liveliness(k.alive_all, lambda agent, alive: hub.from_thread("on_alive", agent, alive, time.time()))


def bus_connected(node: Node) -> bool:
    """True when the session sees at least one router or peer."""
    try:
        info = node.session.info
        return bool(list(info.routers_zid()) or list(info.peers_zid()))
    except Exception:
        return False


def build_parser() -> argparse.ArgumentParser:
    from fusion_server.monitor.options import DESCRIPTION, add_arguments

    p = argparse.ArgumentParser(prog="dps monitor", description=DESCRIPTION)
    add_arguments(p)
    return p


def run(args: argparse.Namespace) -> int:
    from common.config import ConfigError, load_config

    over: dict[str, Any] = {}
    for name in ("port", "bind", "site_plan"):
        if getattr(args, name, None) is not None:
            over[name] = getattr(args, name)
    try:
        cfg = load_config(args.config, MonitorConfig, over)
        if getattr(args, "connect", None):
            cfg = cfg.model_copy(update={"bus": cfg.bus.model_copy(update={"connect": args.connect})})
    except ConfigError as e:
        print(f"dps monitor: {e}", flush=True)
        return 2
    return serve(resolve_paths(cfg, args.config))


def resolve_paths(cfg: MonitorConfig, config_path: str | None) -> MonitorConfig:
    """The users file and the audit log relative to the config's directory (their defaults beside it)."""
    users = users_path(config_path, cfg.users_file)
    audit = users_path(config_path, cfg.command_log) if cfg.command_log else (
        users.with_name("monitor_audit.jsonl") if config_path and users else None)
    base = Path(config_path).resolve().parent if config_path else Path.cwd()
    work = users_path(config_path, cfg.work_dir) if cfg.work_dir else base
    history = users_path(config_path, cfg.history_file or "monitor_events.sqlite") if (
        cfg.history_file or config_path) else None
    recordings = users_path(config_path, cfg.recordings_dir) if cfg.recordings_dir else None
    tls = cfg.tls
    if isinstance(tls, TlsFiles):
        tls = TlsFiles(cert=str(users_path(config_path, tls.cert) or tls.cert),
                       key=str(users_path(config_path, tls.key) or tls.key))
    return cfg.model_copy(update={"users_file": str(users) if users else None,
                                  "command_log": str(audit) if audit else None, "work_dir": str(work), "tls": tls,
                                  "history_file": str(history) if history else None,
                                  "recordings_dir": str(recordings) if recordings else None})


def serve(cfg: MonitorConfig) -> int:
    import uvicorn

    site = load_site_plan(cfg.site_plan)
    for w in site["warnings"]:
        log.warning("site plan: %s", w)
    robot_agents = tuple(cfg.robot_pose_agents if cfg.robot_pose_agents is not None
                         else (cfg.robot_id, f"{cfg.robot_id}_cam"))
    state = MonitorState(site=site, trail_len=cfg.trail_len, track_timeout_s=cfg.track_timeout_s,
                         track_stale_s=cfg.track_stale_s, status_timeout_s=cfg.status_timeout_s,
                         robot_agents=robot_agents, audio_ring_s=cfg.audio_ring_s)
    hub = Hub(state, {"robot": cfg.robot_id, "nudge_step_m": cfg.nudge_step_m,
                      "ws_ping_s": round(min(20.0, cfg.ws_idle_s / 4), 3)})
    users = UserStore(cfg.users_file)
    if cfg.operators:
        log.warning("legacy shared operator tokens configured (operators: ...): use named accounts "
                    "(dps monitor user add NAME --role operator)")
    if not cfg.operators and not any(u["role"] == "operator" for u in users.users.values()):
        log.warning("no operator account in %s: nobody can command the robot", cfg.users_file)
    if cfg.command_log is None:
        log.warning("no audit log file (command_log): robot commands are audited in memory only")
    from fusion_server.monitor.tls import cert_files

    names = ["127.0.0.1", "localhost", "::1", cfg.bind, *(h.rsplit(":", 1)[0] if h.count(":") == 1 else h
                                                          for h in cfg.allowed_hosts)]
    try:
        files = cert_files(cfg.tls, cfg.work_dir or ".", names)
    except (OSError, ValueError) as e:
        print(f"dps monitor: {e}", flush=True)
        return 2
    if files is None and cfg.bind not in ("127.0.0.1", "localhost", "::1"):
        log.warning("serving plain HTTP on %s: passwords and session cookies travel in clear; set tls: {cert, key} "
                    "or tls: self_signed", cfg.bind)
    from fusion_server.monitor.history import EventHistory, RecordingIndex

    history = None
    if cfg.history_file:
        try:
            history = EventHistory(cfg.history_file, max_rows=cfg.history_max_rows)
        except (OSError, ValueError, sqlite3.Error) as e:
            print(f"dps monitor: history_file: {e}", flush=True)
            return 2
        past = history.last(state.events.maxlen or 300)
        state.events.extend(past)  # the timeline of a restarted monitor starts with what happened before
        state._event_seq = max([int(e.get("seq") or 0) for e in past] + [0])
    else:
        log.warning("no event history file (history_file): the timeline lives in memory only")
    recordings = RecordingIndex(cfg.recordings_dir) if cfg.recordings_dir else None
    with Node(cfg, role="monitor", install_signals=False) as node:
        def status_extra() -> dict:  # runs on the status thread while the loop changes the audio rows
            try:
                audio = dict(state.audio.counters(), listeners=len(hub.listeners.by_client),
                             frames_sent=hub.listeners.frames_sent)
            except RuntimeError:
                audio = {}
            return {"browsers": len(hub.clients), "dropped_browsers": hub.dropped_clients,
                    "idle_dropped_browsers": hub.idle_dropped, "audio": audio,
                    "logins": dict(hub.auth.counters) if hub.auth else {},
                    "sessions": len(hub.auth.sessions.by_id) if hub.auth else 0,
                    "audit_write_errors": hub.audit.write_errors if hub.audit else 0,
                    "audit_refusals_suppressed": hub.audit.suppressed_total if hub.audit else 0}

        node.status_extra = status_extra

        def on_startup(loop: asyncio.AbstractEventLoop) -> None:
            wire_bus(node, hub)
            node.set_state("ready")  # serving the page and subscribed to the bus

            async def watch_bus() -> None:
                while True:
                    state.set_bus_connected(bus_connected(node))
                    try:
                        state.set_bus_rejected(dict(node.rejected))
                    except RuntimeError:  # the counter grew while copied (bus thread): next second
                        pass
                    hub.flush()
                    await asyncio.sleep(1.0)

            loop.create_task(watch_bus())

        app = create_app(cfg, hub, node.publish, now=node.clock.now, on_startup=on_startup, users=users,
                         history=history, recordings=recordings)
        ucfg = uvicorn.Config(app, host=cfg.bind, port=cfg.port, log_level="warning", lifespan="on",
                              ws_ping_interval=20, ws_ping_timeout=20,
                              **({"ssl_certfile": files[0], "ssl_keyfile": files[1]} if files else {}))
        server = uvicorn.Server(ucfg)
        scheme = "https" if files else "http"
        log.info("monitor on %s://%s:%d site '%s' plan '%s'", scheme, cfg.bind, cfg.port, cfg.site, site["name"])
        print(f"dps monitor: {scheme}://{cfg.bind}:{cfg.port}/ (site {cfg.site})"
              + (f", certificate {files[0]}" if files else ""), flush=True)
        # uvicorn handles SIGINT/SIGTERM while serving, then restores the previous handlers and re-raises the
        # signal: make those ours (stop the node) so the process leaves the bus cleanly and exits 0.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: node.stop_event.set())
        server.run()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
