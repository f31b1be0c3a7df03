"""Integration: a real ``serve`` process and a client, over Zenoh on 127.0.0.1, multicast off."""

from __future__ import annotations

import json
import signal
import socket
import struct
import uuid
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.net.client import (
    ServiceError,
    detect,
    list_services,
    open_session,
    publish_frame,
    status,
    wait_for,
)
from service.net.config import SessionError, ZenohSettings
from service.net.messages import detections_from_json, error_from_json
from service.net.wire import encode_frame
from tests.service.conftest import Collector, Served, start_service, wait_alive

CFG = SceneConfig(n_objects=(3, 5))


def _frame(seed: int, source: str, sequence: int) -> Frame:
    f, _ = generate_scene(CFG, seed=seed)
    return Frame(f.color, f.depth, f.intrinsics, f.channel_order, 1000 + sequence, sequence,
                 source, f.pose)


def _classes_right(det_classes: tuple[str, ...], truth: tuple[str, ...]) -> int:
    """How many of the truth's classes the detections name (as multisets)."""
    return sum((Counter(det_classes) & Counter(truth)).values())


def test_two_sources_get_their_own_detections(served: Served) -> None:
    got = Collector()
    sub = served.session.declare_subscriber(f"{served.prefix}/**/detections", got)
    try:
        sources = ["robot1/head_cam", "robot2"]
        truth = {src: generate_scene(CFG, seed=10 + j)[1].classes for j, src in enumerate(sources)}
        for k in range(3):
            for j, src in enumerate(sources):
                f = _frame(10 + j, src, k)
                publish_frame(served.session, f, prefix=served.prefix)
                got.wait(2 * k + j + 1)  # one at a time: nothing is dropped as stale
        samples = got.wait(6)
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
    assert len(samples) == 6
    for key, payload in samples:
        det, extras = detections_from_json(payload)
        assert key == f"{served.prefix}/{det.source}/detections"
        assert det.source in sources
        assert abs(len(det) - len(truth[det.source])) <= 1
        assert _classes_right(det.class_names, truth[det.source]) >= len(truth[det.source]) - 1
        assert ((det.distances > 0.3) & (det.distances < 3.0)).all()
        assert extras["published_ns"] >= extras["received_ns"] > 0
    by_source = {s: sorted(detections_from_json(p)[0].sequence for k, p in samples
                           if k.startswith(f"{served.prefix}/{s}/")) for s in sources}
    assert by_source == {s: [0, 1, 2] for s in sources}


def test_detect_request_reply(served: Served) -> None:
    f = _frame(21, "query_cam", 7)
    det, _ = detect(served.session, f, prefix=served.prefix, timeout=20)
    assert det.source == "query_cam" and det.sequence == 7
    truth = generate_scene(CFG, seed=21)[1].classes
    assert len(det) == len(truth) and _classes_right(det.class_names, truth) >= len(truth) - 1
    replies = list(served.session.get(f"{served.prefix}/detect?source=x", payload=b"garbage!",
                                      timeout=20))
    errs = [error_from_json(r.err.payload.to_bytes()) for r in replies if r.err is not None]
    assert len(errs) == 1 and "magic" in json.dumps(errs[0])
    with pytest.raises(ServiceError, match="no service answered"):
        detect(served.session, f, prefix=served.prefix + "-nobody", timeout=1)


def _bad_payloads(good: bytes) -> dict[str, bytes]:
    header_len = struct.unpack_from("<I", good, 6)[0]
    header = json.loads(good[10:10 + header_len])
    def with_header(h: dict[str, object]) -> bytes:
        hb = json.dumps(h).encode()
        return good[:6] + struct.pack("<I", len(hb)) + hb + good[10 + header_len:]
    big = json.loads(json.dumps(header))
    big["color"]["width"] = 100000
    other_size = json.loads(json.dumps(header))
    other_size["depth"]["width"] = header["depth"]["width"] // 2
    bad_k = json.loads(json.dumps(header))
    bad_k["intrinsics"]["fx"] = "nan"
    rng = np.random.default_rng(0)
    return {
        "truncated": good[: len(good) // 3],
        "random": rng.integers(0, 256, 5000, dtype=np.uint8).tobytes(),
        "version": good[:4] + struct.pack("<H", 99) + good[6:],
        "encoding": with_header({**header, "color": {**header["color"], "encoding": "yuv422"}}),
        "oversized": with_header(big),
        "sizes": with_header(other_size),
        "intrinsics": with_header(bad_k),
    }


def test_bad_input_is_reported_counted_and_does_not_stop_the_service(served: Served) -> None:
    good_frame = _frame(31, "bad_cam", 0)
    good = encode_frame(good_frame)
    # no depth reading at all is not bad input: the color path answers it (issue 14)
    zero = encode_frame(Frame(good_frame.color, np.zeros_like(good_frame.depth),
                              good_frame.intrinsics, source="bad_cam", sequence=1))
    bad = _bad_payloads(good)
    errors = Collector()
    dets = Collector()
    s1 = served.session.declare_subscriber(f"{served.prefix}/bad_cam/errors", errors)
    s2 = served.session.declare_subscriber(f"{served.prefix}/bad_cam/detections", dets)
    try:
        publish_frame(served.session, good_frame, prefix=served.prefix)  # admits bad_cam: a valid frame
        assert len(dets.wait(1)) == 1
        for i, payload in enumerate(bad.values()):
            served.session.put(f"{served.prefix}/bad_cam/frame", payload)
            errors.wait(i + 1)
        served.session.put(f"{served.prefix}/bad_cam/frame", zero)  # still serving
        assert len(dets.wait(2)) == 2
    finally:
        s1.undeclare()  # type: ignore[no-untyped-call]
        s2.undeclare()  # type: ignore[no-untyped-call]
    messages = [error_from_json(p) for _, p in errors.samples]
    assert len(messages) == len(bad)
    text = [json.dumps(m) for m in messages]
    expectations = {"truncated": "", "random": "magic", "version": "version",
                    "encoding": "yuv422", "oversized": "100000", "sizes": "depth",
                    "intrinsics": "fx"}
    for (name, needle), t in zip(expectations.items(), text, strict=True):
        assert needle in t, (name, t)
    st = status(served.session, prefix=served.prefix, timeout=10)
    mine = next(s for s in st if s["instance"] == served.instance)
    assert mine["sources"]["bad_cam"]["rejected"] == len(bad)
    assert mine["sources"]["bad_cam"]["frames_out"] >= 2


def test_status_and_liveliness(served: Served) -> None:
    st = status(served.session, prefix=served.prefix, timeout=10)
    mine = [s for s in st if s["instance"] == served.instance]
    assert mine, st
    s = mine[0]
    assert s["uptime_s"] > 0 and s["model"]["architecture"]
    assert (s["version"], s["id"], s["prefix"]) == (1, served.instance, served.prefix)  # §7
    assert s["config"]["prefix"] == served.prefix and s["queries_waiting"] == 0
    assert served.instance in list_services(served.session, prefix=served.prefix, timeout=5)
    # a second instance appears, then disappears when it stops
    proc, endpoint = start_service(served.prefix, instance="svc-b",
                                   extra=["--connect", served.endpoint])
    try:
        wait_alive(served.session, served.prefix, "svc-b", proc)
        assert "svc-b" in list_services(served.session, prefix=served.prefix, timeout=5)
    finally:
        proc.terminate()
        assert proc.wait(timeout=30) == 0
    with open_session(ZenohSettings(mode="peer", connect=(served.endpoint,), multicast=False)) as s2:
        assert "svc-b" not in list_services(s2, prefix=served.prefix, timeout=5)
    del endpoint


def test_sigterm_exits_zero_and_reports_totals(served: Served) -> None:
    proc, _ = start_service(served.prefix + "x", instance="svc-c")
    with open_session(ZenohSettings(mode="peer", connect=(_,), multicast=False)) as s:
        wait_alive(s, served.prefix + "x", "svc-c", proc)
    proc.terminate()
    out, _err = proc.communicate(timeout=30)
    assert proc.returncode == 0
    assert '"frames_in": 0' in out


def test_serve_log_workbook_matches_what_zenoh_published(tmp_path: Path) -> None:
    from tests.service.test_sinks import check_rows_match_message, sheet

    prefix = f"log{uuid.uuid4().hex[:6]}"
    log = tmp_path / "run.xlsx"
    proc, endpoint = start_service(prefix, instance="svc-log", extra=["--log", str(log)])
    got = Collector()
    try:
        with open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as s:
            wait_alive(s, prefix, "svc-log", proc)
            sub = s.declare_subscriber(f"{prefix}/**/detections", got)
            try:
                for k in range(4):
                    publish_frame(s, _frame(40 + k % 2, "logged_cam", k), prefix=prefix)
                    got.wait(k + 1)
            finally:
                sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
    messages = {detections_from_json(p)[0].sequence: p for _, p in got.samples}
    assert sorted(messages) == [0, 1, 2, 3]
    headers, rows = sheet(log, "Detections")
    assert "Distance (m)" in headers
    for seq, payload in messages.items():
        check_rows_match_message([r for r in rows if r["Frame No."] == seq], payload)
    _, run_rows = sheet(log, "Run")
    assert any("frames" in str(r) for r in run_rows)
    assert (tmp_path / "run.xlsx.config.toml").is_file()


def test_replay_watch_and_status_commands(served: Served) -> None:
    import subprocess
    import sys

    from tests.service.conftest import ROOT

    got = Collector()
    sub = served.session.declare_subscriber(f"{served.prefix}/synthetic/detections", got)
    common = ["--connect", served.endpoint, "--no-multicast", "--prefix", served.prefix]
    try:
        watch = subprocess.Popen([sys.executable, "-m", "service", "watch", "--seconds", "4", *common],
                                 cwd=ROOT, stdout=subprocess.PIPE, text=True)
        replay = subprocess.run([sys.executable, "-m", "service", "replay", "synthetic:2:5",
                                 "--fps", "10", *common], cwd=ROOT, capture_output=True, text=True,
                                timeout=120)
        assert replay.returncode == 0, replay.stderr
        assert "published 5 frames" in replay.stdout
        assert len(got.wait(3, timeout=30)) >= 3  # newest-wins may drop a stale frame or two
        out, _ = watch.communicate(timeout=60)
        assert watch.returncode == 0 and "synthetic" in out and "dist m" in out
        heads = [line.split("  service")[0] for line in out.splitlines()
                 if line.startswith("synthetic  seq")]
        assert heads and len(heads) == len(set(heads))  # piped: each message once, no snapshots
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
    st = subprocess.run([sys.executable, "-m", "service", "status", *common], cwd=ROOT,
                        capture_output=True, text=True, timeout=60)
    assert st.returncode == 0, st.stderr
    assert served.instance in st.stdout and "synthetic" in st.stdout
    assert f"live instance(s) under {served.prefix} at connect {served.endpoint}:" in st.stdout


def test_objects_queryable_returns_the_latest_detections(served: Served) -> None:
    got = Collector()
    sub = served.session.declare_subscriber(f"{served.prefix}/objcam/detections", got)
    try:
        publish_frame(served.session, _frame(12, "objcam", 5), prefix=served.prefix)
        (_, published), = got.wait(1)
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
    replies = list(served.session.get(f"{served.prefix}/objcam/objects", timeout=10))
    oks = [r.ok for r in replies if r.ok is not None]
    assert len(oks) == 1 and str(oks[0].key_expr) == f"{served.prefix}/objcam/objects"
    det, _ = detections_from_json(oks[0].payload.to_bytes())
    sent, _ = detections_from_json(published)
    assert det.sequence == 5 and len(det) == len(sent)
    np.testing.assert_allclose(det.distances, sent.distances)


def test_the_zenoh_config_file_carries_authentication(tmp_path: Path) -> None:
    """``--zenoh-config`` is passed straight through: here zenoh's user/password
    authentication, so only a client with the right password reaches the service."""
    users = tmp_path / "users.txt"
    users.write_text("robot:secret\n")
    auth = '{{ transport: {{ auth: {{ usrpwd: {{ user: "{u}", password: "{p}"{extra} }} }} }} }}'
    svc_cfg = tmp_path / "service.json5"
    svc_cfg.write_text(auth.format(u="service", p="svc-pw", extra=f', dictionary_file: "{users}"'))
    prefix = f"auth{uuid.uuid4().hex[:6]}"
    proc, endpoint = start_service(prefix, instance="svc-auth", extra=["--zenoh-config", str(svc_cfg)])

    def client(password: str) -> ZenohSettings:
        f = tmp_path / f"client-{password}.json5"
        f.write_text(auth.format(u="robot", p=password, extra=""))
        return ZenohSettings(config_file=str(f), mode="client", connect=(endpoint,), multicast=False)

    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)

    def listening() -> bool:  # a client-mode session fails at once if nothing listens yet
        try:
            socket.create_connection((host, int(port)), timeout=1).close()
        except OSError:
            return proc.poll() is not None  # exited: stop waiting, the session will say why
        return True

    try:
        assert wait_for(listening, timeout=60, interval=0.05)
        with open_session(client("secret")) as s:
            wait_alive(s, prefix, "svc-auth", proc)
            det, _ = detect(s, _frame(21, "auth_cam", 1), prefix=prefix, timeout=20)
            assert det.source == "auth_cam" and len(det) == len(generate_scene(CFG, seed=21)[1].ids)
        with pytest.raises(SessionError, match=r"could not open a client session \(connect "
                                               r"tcp/127.0.0.1:\d+, listen -, config file "
                                               r".*client-wrong.json5\): Unable to connect"):
            open_session(client("wrong"))
    finally:
        proc.terminate()
        assert proc.wait(timeout=30) == 0


@pytest.mark.parametrize("name", ["**", "@admin", "a//b", "two words", "cam*", "x" * 201])
def test_forbidden_source_names_are_refused(served: Served, name: str) -> None:
    """Issue 18: a `detect?source=` name the protocol forbids is refused, with the field named,
    before it takes one of the service's source slots (an empty `source=` reads as none given:
    the "query" source)."""
    payload = encode_frame(_frame(21, "query_cam", 1))
    replies = list(served.session.get(f"{served.prefix}/detect?source={name}", payload=payload,
                                      timeout=20))
    errs = [error_from_json(r.err.payload.to_bytes()) for r in replies if r.err is not None]
    oks = [r for r in replies if r.ok is not None]
    assert len(errs) == 1 and not oks
    assert errs[0]["field"] == "source" and "accepted" in errs[0]["message"]
    assert errs[0]["kind"] == "wire"  # a protocol error, not a failure of the service
    st = status(served.session, prefix=served.prefix, timeout=10)
    mine = next(s for s in st if s["instance"] == served.instance)
    assert name not in mine["sources"]
