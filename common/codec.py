"""Encoding and validated decoding of DPS messages (msgpack on the bus, JSON Lines offline).

``encode(msg)`` gives the msgpack bytes of a message; ``decode(data)`` turns bytes back into a message or
raises :class:`MessageError` naming the reason (a short stable token, used as a counter key) and the field.
The JSON Lines helpers use the same field names; ``bytes`` fields are base64 strings there.
"""

from __future__ import annotations

import base64
import json
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from common import messages as m

#: Reasons a message can be rejected (counter keys; documented in PROTOCOL.md).
REASONS = (
    "oversized",
    "malformed",
    "schema_version",
    "unknown_type",
    "unexpected_type",
    "missing_field",
    "unknown_field",
    "wrong_type",
    "bad_shape",
    "non_finite",
    "not_spd",
    "bad_value",
    "unknown_kind",
    "time_out_of_range",
)


class MessageError(ValueError):
    """A payload that is not a valid message. ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, field: str, detail: str = ""):
        self.reason = reason
        self.field = field
        self.detail = detail
        super().__init__(f"{reason} in field '{field}': {detail}" if detail else f"{reason} in field '{field}'")


@dataclass(frozen=True)
class Limits:
    """Bounds applied while decoding.

    ``max_payload_bytes``: larger payloads are refused before unpacking.
    ``max_time_skew_s``: a message time farther than this from ``now`` is refused (None: no check, for files).
    ``max_depth``, ``max_nodes``: a free-form field (``attrs``, ``extra``, ...) nested deeper, or holding more
    values, is refused as ``bad_shape`` (checked without recursion: no payload can exhaust the stack).
    """

    max_payload_bytes: int = 4 * 1024 * 1024
    max_time_skew_s: float | None = 120.0
    max_detections: int = 256
    spd_tolerance: float = 1e-9
    max_depth: int = 32  # nesting of free-form maps and lists (attrs, extra)
    max_nodes: int = 200_000  # values in one free-form field


DEFAULT_LIMITS = Limits()
FILE_LIMITS = Limits(max_payload_bytes=64 * 1024 * 1024, max_time_skew_s=None)


# ----------------------------------------------------------------------------------------------- encode
def _plain(value: Any, json_mode: bool) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, bytes):
        return base64.b64encode(value).decode("ascii") if json_mode else value
    if isinstance(value, dict):
        return {str(k): _plain(v, json_mode) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, json_mode) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        return {f.name: _plain(getattr(value, f.name), json_mode) for f in fields(value)}
    return value


def to_dict(msg: Any, json_mode: bool = False) -> dict[str, Any]:
    """The wire map of a top-level message: its fields plus ``type`` and ``v``."""
    body = _plain(msg, json_mode)
    return {"type": type(msg).TYPE, "v": m.SCHEMA_VERSION, **body}


def encode(msg: Any) -> bytes:
    """msgpack bytes of a top-level message."""
    return msgpack.packb(to_dict(msg), use_bin_type=True)


# ----------------------------------------------------------------------------------------------- decode
Conv = Callable[[Any, str], Any]


def _wrong(field: str, want: str, got: Any) -> MessageError:
    return MessageError("wrong_type", field, f"expected {want}, got {type(got).__name__}")


def _float(v: Any, f: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _wrong(f, "number", v)
    x = float(v)
    if not math.isfinite(x):
        raise MessageError("non_finite", f, repr(v))
    return x


def _int(v: Any, f: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _wrong(f, "integer", v)
    return v


def _str(v: Any, f: str) -> str:
    if not isinstance(v, str):
        raise _wrong(f, "string", v)
    return v


def _opt(conv: Conv) -> Conv:
    return lambda v, f: None if v is None else conv(v, f)


def _bool(v: Any, f: str) -> bool:
    if not isinstance(v, bool):
        raise _wrong(f, "boolean", v)
    return v


def _finite_tree(v: Any, f: str, max_depth: int = 32, max_nodes: int = 200_000) -> Any:
    """Free-form attrs: any msgpack/JSON value, but floats must be finite, map keys strings, nesting at most
    ``max_depth`` and at most ``max_nodes`` values (iterative: a deep payload cannot exhaust the stack)."""
    stack = [(v, f, 0)]
    n = 0
    while stack:
        x, path, depth = stack.pop()
        n += 1
        if n > max_nodes:
            raise MessageError("bad_shape", f, f"more than {max_nodes} values")
        if isinstance(x, float):
            if not math.isfinite(x):
                raise MessageError("non_finite", path, repr(x))
        elif isinstance(x, dict):
            if depth >= max_depth:
                raise MessageError("bad_shape", path, f"nested deeper than {max_depth}")
            for k, y in x.items():
                if not isinstance(k, str):
                    raise _wrong(path, "string keys", k)
                stack.append((y, f"{path}.{k}", depth + 1))
        elif isinstance(x, list):
            if depth >= max_depth:
                raise MessageError("bad_shape", path, f"nested deeper than {max_depth}")
            stack.extend((y, f"{path}[{i}]", depth + 1) for i, y in enumerate(x))
    return v


def _dict(v: Any, f: str, limits: Limits = DEFAULT_LIMITS) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise _wrong(f, "map", v)
    return _finite_tree(v, f, limits.max_depth, limits.max_nodes)


def _counts(v: Any, f: str) -> dict[str, int]:
    d = _dict(v, f)
    return {k: _int(x, f"{f}.{k}") for k, x in d.items()}


def _rates(v: Any, f: str) -> dict[str, float]:
    d = _dict(v, f)
    return {k: _float(x, f"{f}.{k}") for k, x in d.items()}


def _one_of(values: tuple[str, ...]) -> Conv:
    def conv(v: Any, f: str) -> str:
        s = _str(v, f)
        if s not in values:
            raise MessageError("bad_value", f, f"'{s}' not in {values}")
        return s

    return conv


def _list(conv: Conv, max_len: int = 100_000) -> Conv:
    def c(v: Any, f: str) -> list[Any]:
        if not isinstance(v, list):
            raise _wrong(f, "list", v)
        if len(v) > max_len:
            raise MessageError("bad_shape", f, f"{len(v)} items > {max_len}")
        return [conv(x, f"{f}[{i}]") for i, x in enumerate(v)]

    return c


def _array(v: Any, f: str, shape: tuple[int, ...]) -> np.ndarray:
    if not isinstance(v, list):
        raise _wrong(f, f"array of shape {shape}", v)
    try:
        a = np.array(v, dtype=np.float64)
    except (ValueError, TypeError) as e:
        raise MessageError("wrong_type", f, f"not a numeric array ({e})") from None
    if a.shape != shape:
        raise MessageError("bad_shape", f, f"expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise MessageError("non_finite", f, "NaN or Inf")
    return a


def check_spd(P: np.ndarray, f: str, tol: float = 1e-9) -> np.ndarray:
    """Raise ``not_spd`` unless ``P`` is symmetric (relative tol) and positive definite (Cholesky)."""
    scale = max(1.0, float(np.max(np.abs(P))))
    if not np.allclose(P, P.T, rtol=0.0, atol=tol * scale * 1e3):
        raise MessageError("not_spd", f, "not symmetric")
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        raise MessageError("not_spd", f, "not positive definite") from None
    return 0.5 * P + 0.5 * P.T  # (halves first: no overflow near the float limit)


def _bytes(json_mode: bool) -> Conv:
    def c(v: Any, f: str) -> bytes:
        if isinstance(v, bytes):
            return v
        if json_mode and isinstance(v, str):
            try:
                return base64.b64decode(v, validate=True)
            except ValueError as e:
                raise MessageError("wrong_type", f, f"bad base64 ({e})") from None
        raise _wrong(f, "bytes", v)

    return c


def _fields(d: Any, f: str, spec: dict[str, tuple[Conv, bool]]) -> dict[str, Any]:
    """Convert map ``d`` by ``spec``: name -> (converter, required)."""
    if not isinstance(d, dict):
        raise _wrong(f, "map", d)
    out: dict[str, Any] = {}
    for name in d:
        if name not in spec:
            raise MessageError("unknown_field", f"{f}.{name}" if f else str(name), "not in schema")
    for name, (conv, required) in spec.items():
        path = f"{f}.{name}" if f else name
        if name in d:
            out[name] = conv(d[name], path)
        elif required:
            raise MessageError("missing_field", path)
    return out


def _pose(v: Any, f: str) -> m.Pose2D:
    return m.Pose2D(**_fields(v, f, {"x_m": (_float, True), "y_m": (_float, True), "heading_rad": (_float, False)}))


def _detection(limits: Limits) -> Conv:
    def c(v: Any, f: str) -> m.Detection:
        if not isinstance(v, dict):
            raise _wrong(f, "map", v)
        kind = _str(v.get("kind"), f"{f}.kind") if "kind" in v else None
        if kind is None:
            raise MessageError("missing_field", f"{f}.kind")
        if kind not in m.DETECTION_DIMS:
            raise MessageError("unknown_kind", f"{f}.kind", f"'{kind}' not in {sorted(m.DETECTION_DIMS)}")
        n = m.DETECTION_DIMS[kind]
        d = _fields(
            v,
            f,
            {
                "kind": (_str, True),
                "z": (lambda x, p: _array(x, p, (n,)), True),
                "R": (lambda x, p: _array(x, p, (n, n)), True),
                "attrs": (lambda x, p: _dict(x, p, limits), False),
                "entity": (_opt(_str), False),
            },
        )
        d["R"] = check_spd(d["R"], f"{f}.R", limits.spd_tolerance)
        if kind == "bearing" and abs(d["z"][0]) > math.pi + 1e-9:
            raise MessageError("bad_value", f"{f}.z", "bearing outside [-pi, pi]")
        return m.Detection(**d)

    return c


def _spec(cls: type, limits: Limits, json_mode: bool) -> dict[str, tuple[Conv, bool]]:
    F, I, S = _float, _int, _str

    def D(x: Any, p: str) -> dict[str, Any]:
        return _dict(x, p, limits)

    if cls is m.Measurement:

        def sensor_cov(x: Any, p: str) -> np.ndarray | None:
            return None if x is None else check_spd(_array(x, p, (3, 3)), p, limits.spd_tolerance)

        return {
            "agent": (S, True),
            "seq": (I, True),
            "t": (F, True),
            "sensor": (_pose, True),
            "detections": (_list(_detection(limits), limits.max_detections), True),
            "attrs": (D, False),
            "sensor_cov": (sensor_cov, False),
        }
    if cls is m.Track:

        def status(x: Any, p: str) -> str:
            s = _str(x, p)
            if s not in m.TRACK_STATUSES:
                raise MessageError("bad_value", p, f"'{s}' not in {m.TRACK_STATUSES}")
            return s

        return {
            "id": (I, True),
            "t": (F, True),
            "x": (lambda x, p: _array(x, p, (4,)), True),
            "P": (lambda x, p: check_spd(_array(x, p, (4, 4)), p, limits.spd_tolerance), True),
            "status": (status, True),
            "sources": (_list(S), False),
            "attrs": (D, False),
            "entity": (_opt(S), False),
        }
    if cls is m.AgentStatus:

        def clock(x: Any, p: str) -> m.ClockState:
            return m.ClockState(
                **_fields(
                    x,
                    p,
                    {
                        "synced": (_bool, True),
                        "offset_s": (F, True),
                        "delay_s": (F, True),
                        "server": (S, False),
                        "last_sync_t": (F, False),
                        "error": (S, False),
                    },
                )
            )

        return {
            "agent": (S, True),
            "role": (S, True),
            "t": (F, True),
            "clock": (clock, True),
            "rates_hz": (_rates, False),
            "counters": (_counts, False),
            "rejected": (_counts, False),
            "extra": (D, False),
            "state": (_one_of(m.AGENT_STATES), False),
            "reason": (S, False),
        }
    if cls is m.ScenarioStart:

        def speed(x: Any, p: str) -> float:
            v = F(x, p)
            if not 0.0 < v <= 100.0:
                raise MessageError("bad_value", p, f"{v} not in (0, 100]")
            return v

        return {
            "t": (F, True),
            "scenario": (S, True),
            "seed": (I, True),
            "t0_unix": (F, True),
            "speed": (speed, False),
            "source": (S, False),
        }
    if cls is m.Event:
        return {
            "t": (F, True),
            "kind": (S, True),
            "track_id": (_opt(I), False),
            "text": (S, False),
            "attrs": (D, False),
            "source": (S, False),
        }
    if cls is m.RobotCommand:

        def action(x: Any, p: str) -> str:
            s = _str(x, p)
            if s not in m.ROBOT_ACTIONS:
                raise MessageError("bad_value", p, f"'{s}' not in {m.ROBOT_ACTIONS}")
            return s

        return {
            "request_id": (S, True),
            "sender": (S, True),
            "t": (F, True),
            "action": (action, True),
            "args": (D, False),
        }
    if cls is m.RobotReply:

        def state(x: Any, p: str) -> str:
            s = _str(x, p)
            if s not in m.REPLY_STATES:
                raise MessageError("bad_value", p, f"'{s}' not in {m.REPLY_STATES}")
            return s

        return {
            "request_id": (S, True),
            "t": (F, True),
            "state": (state, True),
            "detail": (S, False),
            "progress": (F, False),
            "robot": (S, False),
        }
    if cls is m.GroundTruth:

        def obj(x: Any, p: str) -> m.TruthObject:
            return m.TruthObject(
                **_fields(
                    x,
                    p,
                    {
                        "id": (S, True),
                        "kind": (S, True),
                        "x_m": (F, True),
                        "y_m": (F, True),
                        "vx_mps": (F, False),
                        "vy_mps": (F, False),
                        "attrs": (D, False),
                    },
                )
            )

        return {"t": (F, True), "objects": (_list(obj, 10_000), True), "source": (S, False)}
    if cls is m.Image:
        return {
            "agent": (S, True),
            "t": (F, True),
            "kind": (S, True),
            "jpeg": (_bytes(json_mode), True),
            "width": (I, True),
            "height": (I, True),
            "attrs": (D, False),
        }
    if cls is m.AudioChunk:
        return {
            "agent": (S, True),
            "t": (F, True),
            "track_id": (_opt(I), False),
            "rate_hz": (I, True),
            "pcm": (_bytes(json_mode), True),
            "attrs": (D, False),
        }
    raise MessageError("unknown_type", "type", cls.__name__)  # pragma: no cover - registry and spec agree


def from_dict(
    d: Any,
    expected: type | tuple[type, ...] | None = None,
    limits: Limits = DEFAULT_LIMITS,
    now: float | None = None,
    json_mode: bool = False,
) -> Any:
    """Validate a wire map and build its message. Raises :class:`MessageError`.

    ``expected``: the type(s) the receiver accepts (others: ``unexpected_type``).
    ``now``: UNIX s for the time-skew check (defaults to ``time.time()`` when ``limits.max_time_skew_s`` is set).
    """
    if not isinstance(d, dict):
        raise MessageError("malformed", "", f"top level is {type(d).__name__}, not a map")
    v = d.get("v")
    if v != m.SCHEMA_VERSION:
        raise MessageError("schema_version", "v", f"got {v!r}, this receiver speaks {m.SCHEMA_VERSION}")
    type_name = d.get("type")
    cls = m.MESSAGE_TYPES.get(type_name) if isinstance(type_name, str) else None
    if cls is None:
        raise MessageError("unknown_type", "type", repr(type_name)[:80])
    if expected is not None:
        exp = expected if isinstance(expected, tuple) else (expected,)
        if cls not in exp:
            raise MessageError("unexpected_type", "type", f"{type_name}, expected {[e.TYPE for e in exp]}")
    body = {k: val for k, val in d.items() if k not in ("type", "v")}
    msg = cls(**_fields(body, "", _spec(cls, limits, json_mode)))
    if limits.max_time_skew_s is not None:
        ref = time.time() if now is None else now
        if abs(msg.t - ref) > limits.max_time_skew_s:
            raise MessageError("time_out_of_range", "t", f"{msg.t - ref:+.1f} s from now (bound {limits.max_time_skew_s} s)")
    return msg


def decode(
    data: bytes | bytearray | memoryview,
    expected: type | tuple[type, ...] | None = None,
    limits: Limits = DEFAULT_LIMITS,
    now: float | None = None,
) -> Any:
    """Validate msgpack ``data`` and build its message. Raises :class:`MessageError`."""
    if len(data) > limits.max_payload_bytes:
        raise MessageError("oversized", "", f"{len(data)} bytes > {limits.max_payload_bytes}")
    try:
        d = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, max_bin_len=limits.max_payload_bytes)
    except Exception as e:  # msgpack raises several unrelated types for garbage
        raise MessageError("malformed", "", f"not msgpack ({type(e).__name__})") from None
    try:
        return from_dict(d, expected, limits, now)
    except MessageError:
        raise
    except Exception as e:  # a validation path that a payload broke: still a refused message, never a crash
        raise MessageError("malformed", "", f"{type(e).__name__} while validating") from None


# ----------------------------------------------------------------------------------------------- JSON Lines
def to_json_line(msg: Any) -> str:
    """One JSON object (no newline) with the message's wire fields."""
    return json.dumps(to_dict(msg, json_mode=True), separators=(",", ":"), allow_nan=False)


def from_json_line(line: str, expected: type | tuple[type, ...] | None = None, limits: Limits = FILE_LIMITS) -> Any:
    """Parse one JSON Lines record into a message. Raises :class:`MessageError`."""
    try:
        d = json.loads(line, parse_constant=lambda c: float(c))
    except json.JSONDecodeError as e:
        raise MessageError("malformed", "", f"not JSON ({e.msg} at column {e.colno})") from None
    return from_dict(d, expected, limits, json_mode=True)


def read_jsonl(
    path: str | Path, expected: type | tuple[type, ...] | None = None, strict: bool = True
) -> Iterator[Any]:
    """Yield the messages of a JSON Lines file. With ``strict``, a bad line raises naming its line number."""
    with open(path, encoding="utf-8") as fh:
        for no, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                yield from_json_line(line, expected)
            except MessageError as e:
                if strict:
                    raise MessageError(e.reason, e.field, f"{path}:{no}: {e.detail}") from None


def write_jsonl(path: str | Path, msgs: Iterable[Any]) -> int:
    """Write messages as JSON Lines; returns how many."""
    n = 0
    with open(path, "w", encoding="utf-8") as fh:
        for msg in msgs:
            fh.write(to_json_line(msg) + "\n")
            n += 1
    return n
