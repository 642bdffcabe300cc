"""The monitor's door: which Host and Origin it answers, the security headers, bounded request bodies, and the
checks every robot-command argument passes before it reaches the bus.

- :class:`SiteGuard` is a pure ASGI middleware in front of the whole app (HTTP and WebSocket): a request whose
  ``Host`` is not one of the configured site addresses (DNS rebinding), or whose ``Origin`` (sent by browsers on
  every WebSocket and every cross-site POST) names another site, is refused with 403 before any route runs;
  every HTTP answer carries the security headers (:data:`SECURITY_HEADERS`: a Content-Security-Policy without
  inline script, nosniff, no framing, no referrer).
- :func:`read_json_body` reads at most ``max_bytes`` of a body and parses it with bounded nesting (a deep
  payload is a 400 naming the body, never a ``RecursionError`` and a 500).
- :func:`check_command_args` validates a robot command's arguments (types, finite, inside the site plan's
  bounds, bounded lists) and returns the exact arguments published; an error names the field.
"""

from __future__ import annotations

import json
import math
import socket
from collections.abc import Iterable
from typing import Any

LOOPBACK = ("127.0.0.1", "localhost", "::1")
WILDCARD = ("0.0.0.0", "::", "")

# No inline script or style anywhere in static/: the page's code is /static/app.js and /static/audio.js.
# 'self' in connect-src covers the page's own ws:/wss: origin (CSP level 3).
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
       "media-src 'self' blob:; connect-src 'self'; font-src 'self'; object-src 'none'; base-uri 'none'; "
       "form-action 'self'; frame-ancestors 'none'")
SECURITY_HEADERS: tuple[tuple[bytes, bytes], ...] = (
    (b"content-security-policy", CSP.encode()),
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-opener-policy", b"same-origin"),
    (b"cross-origin-resource-policy", b"same-origin"),
    (b"permissions-policy", b"camera=(), microphone=(), geolocation=()"),
)


class BadRequest(ValueError):
    """A request refused with ``status`` and a message naming the field."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


# ------------------------------------------------------------------------------------------ host / origin
def split_host(value: str) -> tuple[str, int | None] | None:
    """``"name:8080"`` -> ("name", 8080); ``"[::1]:80"`` -> ("::1", 80); ``"name"`` -> ("name", None).
    None for junk (an empty name, a port that is not a number, characters no host name has)."""
    v = value.strip().lower()
    if not v or len(v) > 260 or any(c in v for c in " /\\@?#\t\r\n"):
        return None
    if v.startswith("["):
        end = v.find("]")
        if end < 0:
            return None
        host, rest = v[1:end], v[end + 1:]
        if rest and not rest.startswith(":"):
            return None
        port_s = rest[1:] if rest else None
    elif v.count(":") == 1:
        host, port_s = v.split(":")
    elif ":" in v:  # a bare IPv6 address
        host, port_s = v, None
    else:
        host, port_s = v, None
    if not host:
        return None
    if port_s is None:
        return host, None
    if not port_s.isdigit() or not 0 < int(port_s) < 65536:
        return None
    return host, int(port_s)


def allowed_host_set(bind: str, port: int, extra: Iterable[str], tls: bool) -> set[tuple[str, int]]:
    """The (host, port) pairs the monitor answers: its bind address (loopback names when bound to loopback;
    this machine's name and addresses when bound to every interface) and the configured site addresses
    (``"name"`` = on the monitor's port, ``"name:port"`` as given, e.g. behind a reverse proxy)."""
    names: set[str] = set()
    b = bind.strip().lower().strip("[]")
    if b in LOOPBACK:
        names.update(LOOPBACK)
    elif b in WILDCARD:
        names.update(LOOPBACK)
        try:
            hn = socket.gethostname()
            names.update({hn.lower(), socket.getfqdn().lower()})
            names.update(a.lower() for a in socket.gethostbyname_ex(hn)[2])
        except OSError:
            pass
    else:
        names.add(b)
    out = {(n, port) for n in names}
    for e in extra:
        hp = split_host(e)
        if hp is None:
            raise ValueError(f"allowed_hosts: {e!r} is not a host or host:port")
        out.add((hp[0], hp[1] if hp[1] is not None else port))
    return out


def host_ok(value: str | None, allowed: set[tuple[str, int]], tls: bool) -> bool:
    """Is a ``Host`` header (or an Origin's host part) one of ``allowed``? A missing port is the scheme's."""
    if not value:
        return False
    hp = split_host(value)
    if hp is None:
        return False
    host, port = hp
    return (host, port if port is not None else (443 if tls else 80)) in allowed


def origin_ok(origin: str | None, allowed: set[tuple[str, int]]) -> bool:
    """A browser's ``Origin`` (``scheme://host[:port]``) names one of ``allowed``. Absent: not a browser."""
    if origin is None:
        return True
    scheme, sep, rest = origin.partition("://")
    if not sep or scheme not in ("http", "https") or "/" in rest:
        return False
    hp = split_host(rest)
    if hp is None:
        return False
    return (hp[0], hp[1] if hp[1] is not None else (443 if scheme == "https" else 80)) in allowed


class SiteGuard:
    """ASGI middleware: Host and Origin checked on every HTTP request and WebSocket, security headers added."""

    def __init__(self, app: Any, allowed: set[tuple[str, int]], tls: bool, on_refused: Any = None) -> None:
        self.app = app
        self.allowed = allowed
        self.tls = tls
        self.on_refused = on_refused  # callable(reason) for the monitor's rejected counters
        self.headers = SECURITY_HEADERS + (
            ((b"strict-transport-security", b"max-age=31536000"),) if tls else ())

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        kind = scope.get("type")
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        hdr: dict[str, str] = {}
        for k, v in scope.get("headers") or ():
            hdr.setdefault(k.decode("latin-1").lower(), v.decode("latin-1"))
        reason = None
        if not host_ok(hdr.get("host"), self.allowed, self.tls):
            reason = "bad_host"
        elif (kind == "websocket" or scope.get("method") not in ("GET", "HEAD")) \
                and not origin_ok(hdr.get("origin"), self.allowed):
            reason = "bad_origin"
        if reason is not None:
            if self.on_refused is not None:
                self.on_refused(reason)
            if kind == "websocket":
                await receive()  # websocket.connect
                await send({"type": "websocket.close", "code": 1008})  # before accept: HTTP 403
                return
            body = json.dumps({"detail": f"refused: {reason.replace('_', ' ')}"}).encode()
            await send({"type": "http.response.start", "status": 403,
                        "headers": [(b"content-type", b"application/json"),
                                    (b"content-length", str(len(body)).encode()), *self.headers]})
            await send({"type": "http.response.body", "body": body})
            return
        if kind == "websocket":
            return await self.app(scope, receive, send)

        async def send_with_headers(msg: dict) -> None:
            if msg.get("type") == "http.response.start":
                have = {k.lower() for k, _ in msg.get("headers") or ()}
                msg = dict(msg, headers=[*(msg.get("headers") or ()),
                                         *((k, v) for k, v in self.headers if k not in have)])
            await send(msg)

        await self.app(scope, receive, send_with_headers)


# ------------------------------------------------------------------------------------------ bodies
def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows here")


def parse_json(raw: bytes, max_depth: int = 8) -> Any:
    """JSON with at most ``max_depth`` nested arrays/objects (checked on the bytes before parsing), no NaN or
    Infinity; BadRequest(400) naming the body otherwise."""
    depth = 0
    in_str = esc = False
    for b in raw:
        if in_str:
            if esc:
                esc = False
            elif b == 0x5C:  # backslash
                esc = True
            elif b == 0x22:
                in_str = False
        elif b == 0x22:
            in_str = True
        elif b in (0x5B, 0x7B):  # [ {
            depth += 1
            if depth > max_depth:
                raise BadRequest(400, f"body: JSON nested deeper than {max_depth}")
        elif b in (0x5D, 0x7D):
            depth -= 1
    try:
        return json.loads(raw, parse_constant=_reject_constant)
    except (ValueError, UnicodeDecodeError, RecursionError) as e:
        raise BadRequest(400, f"body: not valid JSON ({str(e)[:80]})") from None


async def read_json_body(request: Any, max_bytes: int = 16384, max_depth: int = 8) -> Any:
    """Read at most ``max_bytes`` of the request's body (413 beyond, without reading the rest) and parse it."""
    declared = request.headers.get("content-length")
    if declared is not None:
        if not declared.isdigit():
            raise BadRequest(400, "Content-Length: not a number")
        if int(declared) > max_bytes:
            raise BadRequest(413, f"body: larger than {max_bytes} bytes")
    buf = bytearray()
    async for chunk in request.stream():
        buf += chunk
        if len(buf) > max_bytes:
            raise BadRequest(413, f"body: larger than {max_bytes} bytes")
    return parse_json(bytes(buf), max_depth)


# ------------------------------------------------------------------------------------------ command args
MAX_TRACK_ID = 2**53


def _num(v: Any, field: str, action: str) -> float:
    if isinstance(v, str):  # "2.5" typed into a form: accepted, "nan"/"inf" are not
        try:
            v = float(v)
        except ValueError:
            raise BadRequest(400, f"field '{field}': a number is required for {action}") from None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadRequest(400, f"field '{field}': a number is required for {action}")
    try:
        v = float(v)
    except OverflowError:  # an integer beyond a double
        raise BadRequest(400, f"field '{field}': must be finite") from None
    if not math.isfinite(v):
        raise BadRequest(400, f"field '{field}': must be finite")
    return v


def _number(args: dict, name: str, action: str) -> float:
    if name not in args:
        raise BadRequest(400, f"field 'args.{name}': a number is required for {action}")
    return _num(args[name], f"args.{name}", action)


def _inside(x: float, y: float, bounds: Any, margin: float, field: str) -> None:
    if bounds is None:
        return
    x0, y0, x1, y1 = bounds
    if not (x0 - margin <= x <= x1 + margin and y0 - margin <= y <= y1 + margin):
        raise BadRequest(400, f"field '{field}': ({x:g}, {y:g}) is outside the site "
                              f"[{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] m")


def _track_id(args: dict) -> int:
    v = args.get("track_id")
    if isinstance(v, bool) or not isinstance(v, int):
        if isinstance(v, str) and v.strip().isdigit() and len(v) < 20:
            v = int(v)
        else:
            raise BadRequest(400, "field 'args.track_id': an integer track id is required")
    if not 0 <= v < MAX_TRACK_ID:
        raise BadRequest(400, "field 'args.track_id': out of range")
    return v


def check_command_args(action: str, args: dict, *, bounds: Any, margin_m: float, nudge_max_m: float,
                       tracks: Any, default_patrol: Any, max_waypoints: int = 200) -> dict:
    """The arguments published for ``action`` (BadRequest naming the field otherwise; 409 for a track that is
    not on the map). ``bounds`` = (x0, y0, x1, y1) of the site plan, or None when the plan has none."""
    if action in ("goto_track", "verify_voice"):
        tid = _track_id(args)
        if tid not in tracks:
            raise BadRequest(409, f"field 'args.track_id': track {tid} is not on the map")
        return {"track_id": tid}  # the robot follows the fused track itself (agents/robot/commands.py)
    if action == "goto_point":
        x, y = _number(args, "x_m", action), _number(args, "y_m", action)
        _inside(x, y, bounds, margin_m, "args.x_m/y_m")
        return {"x_m": x, "y_m": y}
    if action == "nudge":
        dx, dy = _number(args, "dx_m", action), _number(args, "dy_m", action)
        if abs(dx) > 1e3 or abs(dy) > 1e3:
            raise BadRequest(400, "field 'args.dx_m/dy_m': a nudge is at most a few metres")
        n = math.hypot(dx, dy)
        if n > nudge_max_m:
            dx, dy = dx * nudge_max_m / n, dy * nudge_max_m / n
        return {"dx_m": dx, "dy_m": dy}
    if action == "patrol":
        pts = args.get("waypoints")
        if pts is None:
            pts = default_patrol()
        if not isinstance(pts, (list, tuple)) or not pts:
            raise BadRequest(400, "field 'args.waypoints': a list of [x_m, y_m] is required")
        if len(pts) > max_waypoints:
            raise BadRequest(400, f"field 'args.waypoints': at most {max_waypoints} points")
        wps = []
        for i, p in enumerate(pts):
            if not isinstance(p, (list, tuple)) or len(p) != 2:
                raise BadRequest(400, f"field 'args.waypoints[{i}]': an [x_m, y_m] pair is required")
            x = _num(p[0], f"args.waypoints[{i}]", action)
            y = _num(p[1], f"args.waypoints[{i}]", action)
            _inside(x, y, bounds, margin_m, f"args.waypoints[{i}]")
            wps.append([x, y])
        return {"waypoints": wps, "loop": True}
    if action == "look_at":  # the robot's head: a track on the map, or a site-frame bearing
        if "track_id" in args:
            tid = _track_id(args)
            if tid not in tracks:
                raise BadRequest(409, f"field 'args.track_id': track {tid} is not on the map")
            return {"track_id": tid}
        b = _number(args, "bearing_deg", action)
        if abs(b) > 360.0:
            raise BadRequest(400, "field 'args.bearing_deg': a bearing in degrees, -360..360")
        return {"bearing_deg": b}
    return {}


def check_seconds(seconds: float | None, max_s: float) -> float | None:
    """The WAV download's ``seconds``: None, or finite in (0, max_s] (400 naming it otherwise)."""
    if seconds is None:
        return None
    if not (math.isfinite(seconds) and 0 < seconds <= max_s):
        raise BadRequest(400, f"field 'seconds': must be a number in (0, {max_s:g}]")
    return seconds
