"""JSON schemas of the recorded channels, and the Foxglove views of tracks and images.

Every DPS message type gets one JSON schema (``dps.<Type>``, draft 2020-12), generated from its dataclass in
:mod:`common.messages`: the same field names as on the bus and in JSON Lines (``bytes`` are base64 strings,
``contentEncoding: base64``, as Foxglove expects), plus ``type`` and ``v``. A schema that cannot describe a
field (an annotation it does not know) raises at generation, so a new field cannot be recorded untyped.

Foxglove renders two of them natively on derived channels beside the raw ones:

- images as ``foxglove.CompressedImage`` (``timestamp``, ``frame_id``, ``data`` base64 JPEG, ``format``);
- tracks as ``foxglove.SceneUpdate``: one entity per track in the ``site`` frame (x east, y north, metres),
  a sphere whose diameter is the 2-sigma position extent and a text with its id and status; a deleted track
  becomes a deletion of its entity.

The Foxglove schemas below are written from the published field lists of those message types (only the parts
DPS fills in).
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from typing import Any, Union

import numpy as np

from common import messages as m

#: frame of every Foxglove entity DPS writes (the site frame of common/PROTOCOL.md)
SITE_FRAME = "site"

#: shape rank of each ndarray field: (dataclass, field) -> 1 (vector) or 2 (matrix)
ARRAY_RANK: dict[tuple[type, str], int] = {
    (m.Detection, "z"): 1,
    (m.Detection, "R"): 2,
    (m.Measurement, "sensor_cov"): 2,
    (m.Track, "x"): 1,
    (m.Track, "P"): 2,
}

_JSON_SCHEMA = "https://json-schema.org/draft/2020-12/schema"


def _number_array(rank: int) -> dict[str, Any]:
    s: dict[str, Any] = {"type": "number"}
    for _ in range(rank):
        s = {"type": "array", "items": s}
    return s


def _type_schema(tp: Any, owner: type, name: str) -> dict[str, Any]:
    """JSON schema of one annotation (``owner.name`` only names the field in errors and array ranks)."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        inner = [_type_schema(a, owner, name) for a in args]
        if len(args) < len(typing.get_args(tp)):
            inner.append({"type": "null"})
        return inner[0] if len(inner) == 1 else {"anyOf": inner}
    if tp is Any:
        return {}
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer"}
    if tp is float:
        return {"type": "number"}
    if tp is str:
        return {"type": "string"}
    if tp is bytes:
        return {"type": "string", "contentEncoding": "base64"}
    if tp is np.ndarray:
        rank = ARRAY_RANK.get((owner, name))
        if rank is None:
            raise TypeError(f"{owner.__name__}.{name}: ndarray field without a rank in ARRAY_RANK")
        return _number_array(rank)
    if origin is list:
        (item,) = typing.get_args(tp)
        return {"type": "array", "items": _type_schema(item, owner, name)}
    if origin is dict:
        key, val = typing.get_args(tp)
        if key is not str:
            raise TypeError(f"{owner.__name__}.{name}: map keys must be str")
        out: dict[str, Any] = {"type": "object"}
        if val is not Any:
            out["additionalProperties"] = _type_schema(val, owner, name)
        return out
    if dataclasses.is_dataclass(tp):
        return _object_schema(tp)
    raise TypeError(f"{owner.__name__}.{name}: no JSON schema for annotation {tp!r}")


def _object_schema(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls, globalns=vars(m))
    props: dict[str, Any] = {}
    required: list[str] = []
    for f in dataclasses.fields(cls):
        s = _type_schema(hints[f.name], cls, f.name)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
        props[f.name] = s
    out: dict[str, Any] = {"title": cls.__name__, "type": "object", "properties": props,
                           "additionalProperties": False}
    if cls.__doc__:
        out["description"] = " ".join(cls.__doc__.split())
    if required:
        out["required"] = required
    return out


def message_schema(cls: type) -> dict[str, Any]:
    """The JSON schema of top-level message type ``cls`` (its wire map: fields + ``type`` + ``v``)."""
    s = _object_schema(cls)
    s["$schema"] = _JSON_SCHEMA
    s["title"] = schema_name(cls.TYPE)
    s["properties"] = {"type": {"const": cls.TYPE}, "v": {"type": "integer", "const": m.SCHEMA_VERSION},
                       **s["properties"]}
    s["required"] = ["type", "v", *s.get("required", [])]
    return s


def schema_name(type_name: str) -> str:
    """The MCAP schema name of a DPS message type (``Track`` -> ``dps.Track``)."""
    return f"dps.{type_name}"


#: every DPS message type's schema, by wire type name
MESSAGE_SCHEMAS: dict[str, dict[str, Any]] = {name: message_schema(cls) for name, cls in m.MESSAGE_TYPES.items()}


# ----------------------------------------------------------------------------------------------- Foxglove
def _time() -> dict[str, Any]:
    return {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                             "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}


def _duration() -> dict[str, Any]:
    return {"type": "object", "properties": {"sec": {"type": "integer"},
                                             "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}


def _xyz(*names: str) -> dict[str, Any]:
    return {"type": "object", "properties": {n: {"type": "number"} for n in names}}


def _pose() -> dict[str, Any]:
    return {"type": "object", "properties": {"position": _xyz("x", "y", "z"), "orientation": _xyz("x", "y", "z", "w")}}


def _color() -> dict[str, Any]:
    return _xyz("r", "g", "b", "a")


FOXGLOVE_COMPRESSED_IMAGE = "foxglove.CompressedImage"
FOXGLOVE_SCENE_UPDATE = "foxglove.SceneUpdate"

FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    FOXGLOVE_COMPRESSED_IMAGE: {
        "title": FOXGLOVE_COMPRESSED_IMAGE,
        "description": "A compressed image",
        "type": "object",
        "properties": {
            "timestamp": _time(),
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"},
        },
    },
    FOXGLOVE_SCENE_UPDATE: {
        "title": FOXGLOVE_SCENE_UPDATE,
        "description": "An update to the entities displayed in a 3D scene",
        "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {
                "title": "foxglove.SceneEntityDeletion", "type": "object",
                "properties": {"timestamp": _time(), "type": {"type": "integer", "enum": [0, 1]},
                               "id": {"type": "string"}}}},
            "entities": {"type": "array", "items": {
                "title": "foxglove.SceneEntity", "type": "object",
                "properties": {
                    "timestamp": _time(), "frame_id": {"type": "string"}, "id": {"type": "string"},
                    "lifetime": _duration(), "frame_locked": {"type": "boolean"},
                    "metadata": {"type": "array", "items": {"type": "object", "properties": {
                        "key": {"type": "string"}, "value": {"type": "string"}}}},
                    "spheres": {"type": "array", "items": {
                        "title": "foxglove.SpherePrimitive", "type": "object",
                        "properties": {"pose": _pose(), "size": _xyz("x", "y", "z"), "color": _color()}}},
                    "texts": {"type": "array", "items": {
                        "title": "foxglove.TextPrimitive", "type": "object",
                        "properties": {"pose": _pose(), "billboard": {"type": "boolean"},
                                       "font_size": {"type": "number"}, "scale_invariant": {"type": "boolean"},
                                       "color": _color(), "text": {"type": "string"}}}},
                }}},
        },
    },
}


def foxglove_time(t_s: float) -> dict[str, int]:
    """UNIX seconds as Foxglove's ``{sec, nsec}`` (negative times clamp to 0: the schema's minimum)."""
    ns = max(0, int(round(t_s * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def image_view(img: m.Image) -> dict[str, Any]:
    """The ``foxglove.CompressedImage`` of an :class:`~common.messages.Image` (JPEG bytes as base64)."""
    import base64

    return {"timestamp": foxglove_time(img.t), "frame_id": img.agent, "format": "jpeg",
            "data": base64.b64encode(img.jpeg).decode("ascii")}


_STATUS_RGBA = {"tentative": (1.0, 0.8, 0.0, 0.6), "confirmed": (0.1, 0.7, 0.2, 0.8),
                "coasting": (0.5, 0.5, 0.5, 0.6), "deleted": (0.8, 0.1, 0.1, 0.5)}


def track_view(tr: m.Track, lifetime_s: float = 2.0) -> dict[str, Any]:
    """The ``foxglove.SceneUpdate`` of one :class:`~common.messages.Track`: its entity (``track-<id>``) in the
    site frame, a sphere of diameter 2 sigma per axis (sqrt of ``P``'s position diagonal) at ``x[:2]`` and a
    label; a ``deleted`` track deletes its entity. ``lifetime_s``: a track not republished within it fades."""
    ent_id = f"track-{tr.id}"
    stamp = foxglove_time(tr.t)
    if tr.status == "deleted":
        return {"deletions": [{"timestamp": stamp, "type": 0, "id": ent_id}], "entities": []}
    x_m, y_m = float(tr.x[0]), float(tr.x[1])
    sx = 2.0 * math.sqrt(max(float(tr.P[0, 0]), 0.0))
    sy = 2.0 * math.sqrt(max(float(tr.P[1, 1]), 0.0))
    r, g, b, a = _STATUS_RGBA.get(tr.status, (0.2, 0.4, 1.0, 0.7))
    where = {"position": {"x": x_m, "y": y_m, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    label = {"position": {"x": x_m, "y": y_m, "z": 1.0}, "orientation": where["orientation"]}
    life_ns = int(lifetime_s * 1e9)
    return {"deletions": [], "entities": [{
        "timestamp": stamp, "frame_id": SITE_FRAME, "id": ent_id,
        "lifetime": {"sec": life_ns // 1_000_000_000, "nsec": life_ns % 1_000_000_000}, "frame_locked": False,
        "metadata": [{"key": "status", "value": tr.status}, {"key": "entity", "value": tr.entity or ""},
                     {"key": "sources", "value": ",".join(tr.sources)}],
        "spheres": [{"pose": where, "size": {"x": max(sx, 0.05), "y": max(sy, 0.05), "z": 0.1},
                     "color": {"r": r, "g": g, "b": b, "a": a}}],
        "texts": [{"pose": label, "billboard": True, "font_size": 14.0, "scale_invariant": True,
                   "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
                   "text": f"{tr.entity or 'track'} {tr.id} ({tr.status})"}],
    }]}


def schema_bytes(schema: dict[str, Any]) -> bytes:
    return json.dumps(schema, separators=(",", ":"), sort_keys=True).encode()
