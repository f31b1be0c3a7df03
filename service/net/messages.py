"""The JSON messages the service publishes: detections of one frame, and errors.

Both are UTF-8 JSON objects with ``"version": 1`` (docs/protocol.md describes every key).
Non-finite numbers (NaN: no depth, no track speed yet...) are written as JSON ``null`` and
read back as NaN, so the messages are strict JSON any language can parse.  Parsing
checks every key and raises :class:`~service.net.wire.WireError` naming the offending one.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

import numpy as np

from segmentation.core.errors import ValidationError, describe
from service.detections import Detections, MotionState
from service.net.wire import WireError

__all__ = [
    "MESSAGE_VERSION",
    "WIRE_KIND",
    "detections_from_json",
    "detections_to_json",
    "error_from_json",
    "error_kind",
    "error_of",
    "error_to_json",
    "refusal_json",
    "with_frame_id",
]

WIRE_KIND = "wire"
"""The error kind of a message the protocol does not accept (a bad frame, a bad source name)."""

MESSAGE_VERSION = 1
_TOTAL = "total"
_XYZ = ("x", "y", "z")
_BOX2D = ("x", "y", "w", "h")
#: top-level keys that become Detections fields; every other key is a message-level extra
_DETECTIONS_KEYS = ("source", "sequence", "stamp_ns", "frame_id", "detections")
_INT64 = (-(2**63), 2**63 - 1)
_UINT64_MAX = 2**64 - 1


def _bad(field: str, got: object, accepted: str) -> WireError:
    return WireError(field, f"got {got}; accepted: {accepted}")


def _finite_or_none(v: float) -> float | None:
    f = float(v)
    return f if math.isfinite(f) else None


def _dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode("utf-8")


def _loads(data: bytes | bytearray | memoryview | str, what: str) -> dict[str, Any]:
    try:
        text = data if isinstance(data, str) else bytes(data).decode("utf-8")
        obj = json.loads(text)
    except (ValueError, RecursionError) as err:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise _bad(what, f"text that is not UTF-8 JSON ({err})", "a UTF-8 JSON object") from err
    if not isinstance(obj, dict):
        raise _bad(what, f"a JSON {type(obj).__name__}", "a JSON object")
    version = obj.get("version")
    if version != MESSAGE_VERSION or isinstance(version, bool):
        raise _bad("version", describe(version), f"versions {MESSAGE_VERSION}")
    return obj


def _get(obj: dict[str, Any], key: str, path: str) -> Any:
    if key not in obj:
        raise _bad(path, "no such key", "a required key")
    return obj[key]


def _int(obj: dict[str, Any], key: str, path: str, *, lo: int = 0, hi: int = _UINT64_MAX) -> int:
    v = _get(obj, key, path)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise _bad(path, describe(v), f"a JSON integer in [{lo}, {hi}]")
    return v


def _opt_int(obj: dict[str, Any], key: str, path: str) -> int | None:
    return None if obj.get(key) is None else _int(obj, key, path)


def _str(obj: dict[str, Any], key: str, path: str, *, empty: bool = False) -> str:
    v = _get(obj, key, path)
    if not isinstance(v, str) or (not empty and not v):
        raise _bad(path, describe(v), "a JSON string" if empty else "a non-empty JSON string")
    return v


def _opt_str(obj: dict[str, Any], key: str, path: str) -> str | None:
    return None if obj.get(key) is None else _str(obj, key, path, empty=True)


def _num(obj: dict[str, Any], key: str, path: str) -> float:
    """A JSON number, or null for NaN."""
    v = _get(obj, key, path)
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _bad(path, describe(v), "a JSON number or null")
    try:
        return float(v)
    except OverflowError as err:
        raise _bad(path, "a number too large", "a JSON number or null") from err


def _obj(obj: dict[str, Any], key: str, path: str) -> dict[str, Any]:
    v = _get(obj, key, path)
    if not isinstance(v, dict):
        raise _bad(path, describe(v), "a JSON object")
    return v


def _xyz(values: list[float]) -> dict[str, float | None]:
    return {k: _finite_or_none(v) for k, v in zip(_XYZ, values, strict=True)}


def _latency(timings_ms: dict[str, float]) -> dict[str, float | None]:
    """Per-stage milliseconds plus ``total`` (the sum of the stages unless given)."""
    out = {str(k): _finite_or_none(v) for k, v in timings_ms.items()}
    if _TOTAL not in out:
        out[_TOTAL] = float(sum(v for v in out.values() if v is not None))
    return out


def detections_to_json(d: Detections, *, received_ns: int, published_ns: int) -> bytes:
    """The detections message of one frame.

    ``received_ns`` is when the service took the frame off the network, ``published_ns``
    when it publishes this message (both wall-clock ns since the Unix epoch).
    """
    for name, v in (("received_ns", received_ns), ("published_ns", published_ns)):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= _UINT64_MAX:
            raise ValidationError(name, describe(v), "an integer ns timestamp >= 0")
    cols = {name: getattr(d, name).tolist() for name in (
        "boxes", "class_ids", "scores", "centers", "sizes", "distances", "depths", "valid_depth",
        "track_ids", "speeds", "displacements")}
    objects = [
        {
            "id": cols["track_ids"][i],
            "class_id": cols["class_ids"][i],
            "class_name": d.class_names[i],
            "score": _finite_or_none(cols["scores"][i]),
            "bbox3d": {"center": _xyz(cols["centers"][i]), "size": _xyz(cols["sizes"][i])},
            "distance_m": _finite_or_none(cols["distances"][i]),
            "z_m": _finite_or_none(cols["depths"][i]),
            "box2d": dict(zip(_BOX2D, cols["boxes"][i], strict=True)),
            "state": d.states[i],
            "speed_mps": _finite_or_none(cols["speeds"][i]),
            "displacement_m": _finite_or_none(cols["displacements"][i]),
            "valid_depth": _finite_or_none(cols["valid_depth"][i]),
        }
        for i in range(len(d))
    ]
    return _dumps({
        "version": MESSAGE_VERSION, "source": d.source, "sequence": int(d.sequence),
        "stamp_ns": int(d.stamp_ns), "frame_id": d.frame_id, "received_ns": received_ns,
        "published_ns": published_ns, "latency_ms": _latency(d.timings_ms), "detections": objects,
    })


_STATES = tuple(m.value for m in MotionState)


def _state(o: dict[str, Any], path: str) -> str:
    v = _get(o, "state", path)
    if v not in _STATES:
        raise _bad(path, describe(v), "one of " + ", ".join(_STATES))
    return str(v)


def _parse_object(o: object, path: str) -> dict[str, Any]:
    """One entry of ``detections`` as typed Python values (NaN for null)."""
    if not isinstance(o, dict):
        raise _bad(path, describe(o), "a JSON object")
    bbox = _obj(o, "bbox3d", f"{path}.bbox3d")
    center, size = (_obj(bbox, k, f"{path}.bbox3d.{k}") for k in ("center", "size"))
    box = _obj(o, "box2d", f"{path}.box2d")
    lo32, hi32 = -(2**31), 2**31 - 1
    return {
        "track_ids": _int(o, "id", f"{path}.id", lo=_INT64[0], hi=_INT64[1]),
        "class_ids": _int(o, "class_id", f"{path}.class_id", lo=lo32, hi=hi32),
        "class_names": _str(o, "class_name", f"{path}.class_name", empty=True),
        "scores": _num(o, "score", f"{path}.score"),
        "centers": [_num(center, k, f"{path}.bbox3d.center.{k}") for k in _XYZ],
        "sizes": [_num(size, k, f"{path}.bbox3d.size.{k}") for k in _XYZ],
        "distances": _num(o, "distance_m", f"{path}.distance_m"),
        "depths": _num(o, "z_m", f"{path}.z_m"),
        "boxes": [_int(box, k, f"{path}.box2d.{k}", lo=lo32, hi=hi32) for k in _BOX2D],
        "states": _state(o, f"{path}.state"),
        "speeds": _num(o, "speed_mps", f"{path}.speed_mps"),
        "displacements": _num(o, "displacement_m", f"{path}.displacement_m"),
        "valid_depth": _num(o, "valid_depth", f"{path}.valid_depth"),
    }


_DTYPES: dict[str, type] = {
    "boxes": np.int32, "class_ids": np.int32, "scores": np.float32, "centers": np.float64,
    "sizes": np.float64, "distances": np.float64, "depths": np.float64, "valid_depth": np.float32,
    "track_ids": np.int64, "speeds": np.float64, "displacements": np.float64,
}
_TAILS: dict[str, tuple[int, ...]] = {"boxes": (4,), "centers": (3,), "sizes": (3,)}


def detections_from_json(data: bytes | bytearray | memoryview | str) -> tuple[Detections, dict[str, Any]]:
    """Parse a detections message: the :class:`Detections` and the message-level extras.

    The extras are every top-level key that is not a Detections field: ``version``,
    ``received_ns``, ``published_ns``, ``latency_ms`` and any key a later minor revision
    adds.  ``Detections.timings_ms`` is ``latency_ms`` (with ``total``; null stages as NaN).
    """
    msg = _loads(data, "detections message")
    received_ns = _int(msg, "received_ns", "received_ns")
    published_ns = _int(msg, "published_ns", "published_ns")
    latency = _obj(msg, "latency_ms", "latency_ms")
    timings = {str(k): _num(latency, k, f"latency_ms.{k}") for k in latency}
    items = _get(msg, "detections", "detections")
    if not isinstance(items, list):
        raise _bad("detections", describe(items), "a JSON list of detection objects")
    rows = [_parse_object(o, f"detections[{i}]") for i, o in enumerate(items)]
    cols: dict[str, Any] = {
        name: np.array([r[name] for r in rows], dtype).reshape((len(rows), *_TAILS.get(name, ())))
        for name, dtype in _DTYPES.items()
    }
    try:
        det = Detections(
            source=_str(msg, "source", "source"), sequence=_int(msg, "sequence", "sequence"),
            stamp_ns=_int(msg, "stamp_ns", "stamp_ns"),
            class_names=tuple(r["class_names"] for r in rows), states=tuple(r["states"] for r in rows),
            frame_id=_str(msg, "frame_id", "frame_id", empty=True), timings_ms=timings, **cols)
    except ValidationError as err:
        raise _bad(err.field, err.got, err.accepted) from err
    extras = {k: v for k, v in msg.items() if k not in _DETECTIONS_KEYS}
    extras.update(received_ns=received_ns, published_ns=published_ns, latency_ms=timings)
    return det, extras


def error_to_json(*, source: str, sequence: int | None, kind: str, field: str | None, message: str,
                  stamp_ns: int) -> bytes:
    """The error message for a rejected frame (published on ``<prefix>/<source>/errors``).

    ``kind`` classifies the error (``"wire"`` for an undecodable frame message), ``field``
    names the offending field when there is one, ``message`` is for humans, ``sequence`` is
    the frame's when it could be read, and ``stamp_ns`` is when the service rejected it.
    """
    checks = (("source", source, isinstance(source, str) and bool(source)),
              ("kind", kind, isinstance(kind, str) and bool(kind)),
              ("message", message, isinstance(message, str)),
              ("field", field, field is None or isinstance(field, str)),
              ("sequence", sequence, sequence is None
               or (isinstance(sequence, int) and not isinstance(sequence, bool) and sequence >= 0)),
              ("stamp_ns", stamp_ns, isinstance(stamp_ns, int) and not isinstance(stamp_ns, bool)
               and stamp_ns >= 0))
    for name, value, ok in checks:
        if not ok:
            raise ValidationError(name, describe(value), "see docs/protocol.md, error message")
    return _dumps({"version": MESSAGE_VERSION, "source": source, "sequence": sequence, "kind": kind,
                   "field": field, "message": message, "stamp_ns": stamp_ns})


def error_from_json(data: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    """Parse an error message into a dict with at least the keys :func:`error_to_json` writes."""
    msg = _loads(data, "error message")
    out = dict(msg)
    out.update(source=_str(msg, "source", "source"), sequence=_opt_int(msg, "sequence", "sequence"),
               kind=_str(msg, "kind", "kind"), field=_opt_str(msg, "field", "field"),
               message=_str(msg, "message", "message", empty=True),
               stamp_ns=_int(msg, "stamp_ns", "stamp_ns"))
    return out


def error_kind(err: Exception) -> str:
    """The error kind of the protocol: "wire" for undecodable frames, else the error's class."""
    return WIRE_KIND if isinstance(err, WireError) else type(err).__name__


def with_frame_id(det: Detections, frame_id: str) -> Detections:
    """The message's frame_id on camera-frame detections (world-frame ones keep "world")."""
    return det.replace(frame_id=frame_id) if frame_id and det.frame_id == "camera" else det


def error_of(err: Exception, *, source: str, kind: str = "") -> bytes:
    """The error message for ``err``: its field and the frame's sequence when it carries them,
    ``kind`` or the one :func:`error_kind` gives, stamped now."""
    return error_to_json(source=source, sequence=getattr(err, "sequence", None),
                         kind=kind or error_kind(err), field=getattr(err, "field", None),
                         message=str(err), stamp_ns=time.time_ns())


def refusal_json(source: str, kind: str, message: str, *, field: str | None = None) -> bytes:
    """An error message the service gives of its own (no exception behind it), stamped now."""
    return error_to_json(source=source, sequence=None, kind=kind, field=field, message=message,
                         stamp_ns=time.time_ns())
