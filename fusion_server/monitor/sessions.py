"""Login sessions of the monitor (cookie ``dps_session``) with their CSRF token, and the login rate limit.

A session is a random 256-bit id in an HttpOnly, SameSite=Strict cookie (Secure over HTTPS); it carries the
user's name and role and a second random token, the CSRF token, which the page receives from
``/api/login`` or ``/api/whoami`` and sends back as ``X-CSRF-Token`` on every state-changing request. A session
ends after ``idle_s`` without use, ``max_s`` after login, or on logout. Everything is in memory: a restarted
monitor logs everyone out.
"""

from __future__ import annotations

import hmac
import secrets
from collections import deque
from dataclasses import dataclass, field

COOKIE = "dps_session"


@dataclass
class Session:
    sid: str
    name: str
    role: str
    via: str  # "password" (a named account) or "token" (a legacy shared operator token)
    csrf: str
    created_t: float
    last_t: float

    def csrf_ok(self, value: str | None) -> bool:
        return bool(value) and hmac.compare_digest(self.csrf.encode(), value.encode())


@dataclass
class Sessions:
    idle_s: float = 4 * 3600.0
    max_s: float = 12 * 3600.0
    max_sessions: int = 1000
    by_id: dict[str, Session] = field(default_factory=dict)

    def create(self, name: str, role: str, via: str, now: float) -> Session:
        self.expire(now)
        while len(self.by_id) >= self.max_sessions:  # the oldest goes
            self.by_id.pop(next(iter(self.by_id)))
        s = Session(secrets.token_urlsafe(32), name, role, via, secrets.token_urlsafe(32), now, now)
        self.by_id[s.sid] = s
        return s

    def get(self, sid: str | None, now: float) -> Session | None:
        if not sid or len(sid) > 100:
            return None
        s = self.by_id.get(sid)
        if s is None:
            return None
        if now - s.last_t > self.idle_s or now - s.created_t > self.max_s:
            self.by_id.pop(sid, None)
            return None
        s.last_t = now
        return s

    def drop(self, sid: str) -> None:
        self.by_id.pop(sid, None)

    def expire(self, now: float) -> None:
        for sid, s in list(self.by_id.items()):
            if now - s.last_t > self.idle_s or now - s.created_t > self.max_s:
                del self.by_id[sid]


class LoginLimiter:
    """At most ``max_failures`` failed logins per key (client address, user name) in ``window_s``; beyond, the
    login is refused (429) before any password is checked, until the oldest failure leaves the window."""

    def __init__(self, max_failures: int = 5, window_s: float = 300.0, max_keys: int = 10000) -> None:
        self.max_failures = max_failures
        self.window_s = window_s
        self.max_keys = max_keys
        self.failures: dict[str, deque] = {}

    def retry_after(self, keys: list[str], now: float) -> float | None:
        """Seconds until a login with these keys may be tried again, None if it may now."""
        wait = None
        for k in keys:
            q = self.failures.get(k)
            if not q:
                continue
            while q and now - q[0] > self.window_s:
                q.popleft()
            if len(q) >= self.max_failures:
                w = self.window_s - (now - q[0])
                wait = w if wait is None else max(wait, w)
        return wait

    def failed(self, keys: list[str], now: float) -> None:
        if len(self.failures) > self.max_keys:  # forget the quiet ones first
            for k in [k for k, q in self.failures.items() if not q or now - q[-1] > self.window_s]:
                del self.failures[k]
        for k in keys:
            self.failures.setdefault(k, deque(maxlen=self.max_failures + 1)).append(now)

    def succeeded(self, keys: list[str]) -> None:
        for k in keys:
            self.failures.pop(k, None)
