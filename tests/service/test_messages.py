"""The detections and error JSON messages: round trips, strict JSON, and bad messages."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from service.detections import Detections
from service.net.messages import detections_from_json, detections_to_json, error_from_json, error_to_json
from service.net.wire import WireError

PROTOCOL_MD = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
NAN = math.nan
RECEIVED, PUBLISHED = 1_700_000_000_004_000_000, 1_700_000_000_021_000_000


def sample_detections() -> Detections:
    """Three objects: one fully measured and tracked, one without depth, one unknown class."""
    return Detections(
        source="robot1/head_cam", sequence=7, stamp_ns=1_700_000_000_000_000_000,
        boxes=np.array([[301, 212, 64, 40], [10, 20, 30, 40], [0, 0, 5, 6]], np.int32),
        class_ids=np.array([1, 0, -1], np.int32),
        class_names=("banana", "apple_red", "unknown"),
        scores=np.array([0.93, 0.51, 0.12], np.float32),
        centers=np.array([[0.061, 0.162, 1.186], [NAN, NAN, NAN], [-0.2, 0.1, 0.9]]),
        sizes=np.array([[0.18, 0.05, 0.07], [NAN, NAN, NAN], [0.05, 0.05, 0.05]]),
        distances=np.array([1.214, NAN, 0.93]),
        depths=np.array([1.186, NAN, 0.9]),
        valid_depth=np.array([0.93, 0.0, 0.5], np.float32),
        track_ids=np.array([3, 2**40, 5], np.int64),
        states=("static", "unknown", "dynamic"),
        speeds=np.array([0.0, NAN, 0.31]),
        displacements=np.array([0.004, NAN, 0.2]),
        frame_id="head_cam_optical",
        timings_ms={"segment": 9.1, "measure": 1.2, "classify": 4.9, "total": 15.2},
    )


def assert_same(a: Detections, b: Detections) -> None:
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, name
            np.testing.assert_array_equal(x, y, err_msg=name)  # NaN equals NaN here
        elif name != "timings_ms":
            assert x == y, name


def strict_loads(data: bytes) -> Any:
    """json.loads that refuses the NaN/Infinity extensions."""
    def refuse(literal: str) -> None:
        raise AssertionError(f"non-standard JSON literal {literal}")
    return json.loads(data, parse_constant=refuse)


def test_detections_round_trip_with_nan_as_null() -> None:
    d = sample_detections()
    data = detections_to_json(d, received_ns=RECEIVED, published_ns=PUBLISHED)
    msg = strict_loads(data)
    second = msg["detections"][1]
    assert second["bbox3d"]["center"] == {"x": None, "y": None, "z": None}
    assert second["distance_m"] is None and second["speed_mps"] is None
    first = msg["detections"][0]
    assert first["id"] == 3 and first["class_name"] == "banana" and first["state"] == "static"
    assert first["box2d"] == {"x": 301, "y": 212, "w": 64, "h": 40}
    assert first["bbox3d"]["center"] == {"x": 0.061, "y": 0.162, "z": 1.186}
    assert (msg["version"], msg["source"], msg["frame_id"]) == (1, "robot1/head_cam", "head_cam_optical")
    assert msg["latency_ms"]["total"] == 15.2

    back, extras = detections_from_json(data)
    assert_same(back, d)
    assert back.scores[0] == np.float32(0.93)  # float32 survives exactly
    assert extras["received_ns"] == RECEIVED and extras["published_ns"] == PUBLISHED
    assert extras["latency_ms"] == d.timings_ms == back.timings_ms
    assert extras["version"] == 1
    assert detections_from_json(data.decode())[0].track_ids[1] == 2**40  # str input too


def test_total_latency_is_the_sum_of_stages_when_absent() -> None:
    d = sample_detections().replace(timings_ms={"segment": 2.0, "classify": 3.5})
    msg = strict_loads(detections_to_json(d, received_ns=1, published_ns=2))
    assert msg["latency_ms"] == {"segment": 2.0, "classify": 3.5, "total": 5.5}


def test_empty_detections_round_trip() -> None:
    d = Detections.empty(source="cam", sequence=0, stamp_ns=0)
    back, extras = detections_from_json(detections_to_json(d, received_ns=0, published_ns=0))
    assert len(back) == 0 and back.boxes.shape == (0, 4) and back.centers.shape == (0, 3)
    assert_same(back, d)
    assert extras["latency_ms"] == {"total": 0.0}


def test_unknown_top_level_keys_become_extras() -> None:
    msg = strict_loads(detections_to_json(sample_detections(), received_ns=1, published_ns=2))
    msg["instance"] = "host-abc123"
    _, extras = detections_from_json(json.dumps(msg))
    assert extras["instance"] == "host-abc123"


def test_documented_examples_parse() -> None:
    text = PROTOCOL_MD.read_text(encoding="utf-8")
    blocks = [b.split("```", 1)[0] for b in text.split("```json\n")[1:]]
    det = next(b for b in blocks if '"detections"' in b)
    d, extras = detections_from_json(det)
    assert len(d) == 1 and d.class_names == ("banana",) and d.track_ids[0] == 3
    assert extras["latency_ms"]["total"] == 15.7
    err = next(b for b in blocks if '"kind"' in b)
    assert error_from_json(err)["field"] == "depth.bytes"


def _message(**changes: Any) -> str:
    msg = strict_loads(detections_to_json(sample_detections(), received_ns=1, published_ns=2))
    for dotted, value in changes.items():
        obj = msg
        *parents, last = dotted.split("__")
        for p in parents:
            obj = obj[int(p)] if isinstance(obj, list) else obj[p]
        obj[last] = value
    return json.dumps(msg)


@pytest.mark.parametrize(("changes", "pattern"), [
    ({"version": 2}, r"^version: got 2; accepted: versions 1"),
    ({"source": ""}, r"^source: got ''; accepted: a non-empty JSON string"),
    ({"sequence": -1}, r"^sequence: got -1"),
    ({"received_ns": "now"}, r"^received_ns: got 'now'"),
    ({"latency_ms": [1]}, r"^latency_ms: got \[1\]; accepted: a JSON object"),
    ({"detections": {}}, r"^detections: got \{\}; accepted: a JSON list"),
    ({"detections__1__state": "moving"}, r"^detections\[1\]\.state: got 'moving'; accepted: one of "),
    ({"detections__0__bbox3d__center__y": "1"}, r"^detections\[0\]\.bbox3d\.center\.y: got '1'"),
    ({"detections__2__box2d__w": 1.5}, r"^detections\[2\]\.box2d\.w: got 1\.5"),
    ({"detections__0__id": True}, r"^detections\[0\]\.id: got True"),
])
def test_bad_detections_messages_name_the_field(changes: dict[str, Any], pattern: str) -> None:
    with pytest.raises(WireError, match=pattern):
        detections_from_json(_message(**changes))


def test_detections_that_are_not_json() -> None:
    with pytest.raises(WireError, match=r"^detections message: got text that is not UTF-8 JSON"):
        detections_from_json(b"\xff{")
    with pytest.raises(WireError, match=r"^detections message: got a JSON list"):
        detections_from_json("[]")
    msg = strict_loads(detections_to_json(sample_detections(), received_ns=1, published_ns=2))
    del msg["detections"][0]["bbox3d"]
    with pytest.raises(WireError, match=r"^detections\[0\]\.bbox3d: got no such key"):
        detections_from_json(json.dumps(msg))


def test_detections_to_json_checks_its_timestamps() -> None:
    with pytest.raises(ValidationError, match="received_ns"):
        detections_to_json(sample_detections(), received_ns=-1, published_ns=0)


def test_error_round_trip() -> None:
    data = error_to_json(source="robot1/head_cam", sequence=7, kind="wire", field="depth.bytes",
                         message="depth.bytes: got 1000; accepted: width*height*2 = 614400 for 16UC1",
                         stamp_ns=RECEIVED)
    msg = strict_loads(data)
    assert msg == {"version": 1, "source": "robot1/head_cam", "sequence": 7, "kind": "wire",
                   "field": "depth.bytes", "message": msg["message"], "stamp_ns": RECEIVED}
    assert error_from_json(data) == msg
    unreadable = error_to_json(source="cam", sequence=None, kind="wire", field=None,
                               message="magic: got b'GIF8'", stamp_ns=0)
    back = error_from_json(unreadable.decode())
    assert back["sequence"] is None and back["field"] is None and back["message"] == "magic: got b'GIF8'"


def test_bad_error_messages() -> None:
    with pytest.raises(ValidationError, match="sequence"):
        error_to_json(source="cam", sequence=-1, kind="wire", field=None, message="m", stamp_ns=0)
    with pytest.raises(ValidationError, match="source"):
        error_to_json(source="", sequence=None, kind="wire", field=None, message="m", stamp_ns=0)
    with pytest.raises(WireError, match=r"^kind: got no such key"):
        error_from_json('{"version": 1, "source": "cam", "message": "m", "stamp_ns": 0}')
    with pytest.raises(WireError, match=r"^version: got None"):
        error_from_json('{"source": "cam"}')
