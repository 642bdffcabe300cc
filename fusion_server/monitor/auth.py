"""Who is asking: named accounts with sessions (login, logout, whoami), CSRF, the login rate limit, and the
legacy shared operator tokens.

- ``POST /api/login`` ``{"name", "password"}``: checks the password against the users file
  (:mod:`fusion_server.monitor.accounts`, argon2id, in a worker thread, at most two at once), after the rate
  limit (``login_max_failures`` per client address and per name in ``login_window_s``: 429 with
  ``Retry-After``, no password checked); sets the session cookie (:mod:`fusion_server.monitor.sessions`) and
  answers ``{"role", "name", "csrf"}``. A legacy operator of ``operators: [{name, token}]`` logs in with its
  token as password (name empty or its name).
- ``POST /api/logout`` (session + ``X-CSRF-Token``) ends the session.
- ``GET /api/whoami`` ``{"role": "operator"|"viewer", "name", "via", "csrf", "may_view"}``: the CSRF token of
  the session (the page keeps it in memory only); anonymous callers are viewers with ``name`` null, who see the
  site unless ``anonymous_view`` is off (``may_view`` false).

A request carrying ``X-DPS-Token`` / ``Authorization: Bearer`` with a legacy token is an operator without
a session: browsers never add such headers by themselves, so it needs no CSRF token (scripts, tests).
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import time
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import JSONResponse

from fusion_server.monitor.accounts import UserStore
from fusion_server.monitor.security import read_json_body
from fusion_server.monitor.sessions import COOKIE, LoginLimiter, Session, Sessions

log = logging.getLogger("dps.monitor")


@dataclass
class Caller:
    name: str | None
    role: str  # "operator" | "viewer"
    via: str | None  # "password" | "token" (session from a legacy token) | "header" | None (anonymous)
    session: Session | None = None


def token_operator(operators: Any, headers: Any) -> str | None:
    """Name of the legacy operator whose token the request carries (``X-DPS-Token`` or Bearer), else None."""
    tok = headers.get("x-dps-token") or ""
    auth = headers.get("authorization") or ""
    if not tok and auth.lower().startswith("bearer "):
        tok = auth[7:].strip()
    if not tok or len(tok) > 512:
        return None
    for op in operators:
        if hmac.compare_digest(op.token.encode(), tok.encode()):
            return op.name
    return None


class Auth:
    def __init__(self, cfg: Any, users: UserStore, now: Any = time.time) -> None:
        self.cfg = cfg
        self.users = users
        self.now = now
        self.sessions = Sessions(cfg.session_idle_s, cfg.session_max_s)
        self.limiter = LoginLimiter(cfg.login_max_failures, cfg.login_window_s)
        self.secure_cookie = getattr(cfg, "tls", None) is not None  # HTTPS: the cookie only travels over TLS
        self._verifying: asyncio.Semaphore | None = None
        self.counters = {"login_ok": 0, "login_failed": 0, "login_limited": 0}

    # ---------------------------------------------------------------------------------------- who
    def caller(self, request: Any) -> Caller:
        s = self.sessions.get(request.cookies.get(COOKIE), time.time())
        if s is not None:
            return Caller(s.name, s.role, s.via, s)
        name = token_operator(self.cfg.operators, request.headers)
        if name is not None:
            return Caller(name, "operator", "header")
        return Caller(None, "viewer", None)

    def command_refusal(self, c: Caller, headers: Any) -> str | None:
        """Why this caller may not command the robot (None: it may)."""
        if c.name is None:
            return "not logged in"
        if c.role != "operator":
            return "viewer"
        if c.session is not None and not c.session.csrf_ok(headers.get("x-csrf-token")):
            return "csrf"
        return None

    # ---------------------------------------------------------------------------------------- login
    def _legacy(self, name: str, password: str) -> str | None:
        for op in self.cfg.operators:
            if (not name or name == op.name) and hmac.compare_digest(op.token.encode(), password.encode()):
                return op.name
        return None

    async def login(self, request: Request) -> JSONResponse:
        client = request.client.host if request.client else "?"
        body = await read_json_body(request, 4096, 2)
        name = body.get("name") if isinstance(body, dict) else None
        password = body.get("password") if isinstance(body, dict) else None
        name = "" if name is None else name
        if not isinstance(name, str) or len(name) > 64:
            raise HTTPException(400, "field 'name': a user name is required")
        if not isinstance(password, str) or not 0 < len(password) <= 1024:
            raise HTTPException(400, "field 'password': required (at most 1024 characters)")
        keys = [f"client:{client}", f"name:{name}"]
        wait = self.limiter.retry_after(keys, time.time())
        if wait is not None:
            self.counters["login_limited"] += 1
            log.warning("login of %r from %s refused: too many failures", name, client)
            return JSONResponse({"detail": f"too many failed logins: try again in {wait:.0f} s"}, status_code=429,
                                headers={"Retry-After": str(max(1, int(wait + 0.999)))})
        role, via, who = None, "password", name
        legacy = self._legacy(name, password)
        if legacy is not None:
            role, via, who = "operator", "token", legacy
        elif name:
            if self._verifying is None:
                self._verifying = asyncio.Semaphore(2)  # argon2id costs 64 MiB and ~0.1 s per check
            async with self._verifying:
                role = await asyncio.to_thread(self.users.verify, name, password)
        if role is None:
            self.limiter.failed(keys, time.time())
            self.counters["login_failed"] += 1
            log.warning("failed login of %r from %s", name, client)
            raise HTTPException(401, "unknown name or wrong password")
        self.limiter.succeeded(keys)
        self.counters["login_ok"] += 1
        s = self.sessions.create(who, role, via, time.time())
        log.info("login of %s (%s) from %s", who, role, client)
        resp = JSONResponse({"role": role, "name": who, "via": via, "csrf": s.csrf})
        resp.set_cookie(COOKIE, s.sid, httponly=True, samesite="strict", secure=self.secure_cookie, path="/",
                        max_age=int(self.cfg.session_max_s))
        return resp

    def router(self) -> APIRouter:
        r = APIRouter()

        @r.get("/api/whoami")
        async def whoami(request: Request) -> JSONResponse:
            c = self.caller(request)
            return JSONResponse({"role": c.role, "name": c.name, "via": c.via,
                                 "csrf": c.session.csrf if c.session else None,
                                 "may_view": bool(self.cfg.anonymous_view or c.name is not None)},
                                headers={"Cache-Control": "no-store"})

        @r.post("/api/login")
        async def login(request: Request) -> JSONResponse:
            return await self.login(request)

        @r.post("/api/logout")
        async def logout(request: Request) -> JSONResponse:
            c = self.caller(request)
            if c.session is None:
                raise HTTPException(401, "not logged in")
            if not c.session.csrf_ok(request.headers.get("x-csrf-token")):
                raise HTTPException(403, "header 'X-CSRF-Token': missing or wrong")
            self.sessions.drop(c.session.sid)
            resp = JSONResponse({"role": "viewer", "name": None})
            resp.delete_cookie(COOKIE, path="/", httponly=True, samesite="strict", secure=self.secure_cookie)
            return resp

        return r
