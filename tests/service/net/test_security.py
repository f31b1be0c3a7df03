"""docs/zenoh-tls-acl.example.json5 holds (docs/security.md): a real ``serve`` with mutual TLS
and the example's access control, on 127.0.0.1 with multicast off. Camera robot1 gets its
detections; a client without a certificate, one over plain tcp and one whose certificate the
ACL does not allow get nothing (not even robot1's detections), each watched for a bounded time
while robot1 is being answered."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.net.client import open_session, publish_frame, wait_for
from service.net.config import ZenohSettings
from tests.service.conftest import ROOT, free_port
from tests.service.net.serve_process import serving
from tests.service.net.tls_certs import CertPair, TestCA

EXAMPLE = ROOT / "docs" / "zenoh-tls-acl.example.json5"
EXAMPLE_CERTS = "/etc/rgbd-detect/tls/"  # the example's certificate folder, replaced here
PREFIX = "rgbd"  # the example's ACL names rgbd/robot1/...
ANSWER_TIMEOUT_S = 15.0  # an allowed camera's first detection, the service being up
NOTHING_WAIT_S = 3.0  # how long a refused client is watched for anything at all
SEND_EVERY_S = 0.25  # frames sent meanwhile, by the refused client and by robot1


@dataclass
class Received:
    """Keys of the samples a session received."""

    keys: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.keys.append(str(sample.key_expr))

    def count(self) -> int:
        with self.lock:
            return len(self.keys)


@dataclass(frozen=True, slots=True, kw_only=True)
class TlsService:
    endpoint: str  # tls/127.0.0.1:PORT
    ca: TestCA
    folder: Path


def _frame(source: str, sequence: int) -> Frame:
    f, _ = generate_scene(SceneConfig(n_objects=(2, 3)), seed=5)
    return Frame(f.color, f.depth, f.intrinsics, f.channel_order, 1000 + sequence, sequence,
                 source, f.pose)


@pytest.fixture(scope="module")
def tls_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TlsService]:
    folder = tmp_path_factory.mktemp("tls")
    ca = TestCA(folder)
    ca.issue("service", common_name="rgbd-detect", server=True)
    text = EXAMPLE.read_text().replace(EXAMPLE_CERTS, f"{folder}/")
    assert text.count(f"{folder}/") == 3  # the CA, the service's certificate and key
    config = folder / "service.json5"
    config.write_text(text)
    endpoint = f"tls/127.0.0.1:{free_port()}"  # --listen replaces the example's tls/0.0.0.0:7447
    with serving(["--zenoh-config", str(config), "--listen", endpoint, "--no-multicast"]):
        yield TlsService(endpoint=endpoint, ca=ca, folder=folder)


def _settings(svc: TlsService, name: str, *, cert: CertPair | None) -> ZenohSettings:
    """A peer (as ``replay`` is by default) connecting to the service only, listening nowhere
    (so that no other peer connects to it past the service's ACL), with ``cert`` if any."""
    tls: dict[str, object] = {"root_ca_certificate": str(svc.ca.certificate)}
    if cert is not None:
        tls |= {"enable_mtls": True, "connect_certificate": str(cert.certificate),
                "connect_private_key": str(cert.private_key)}
    path = svc.folder / f"{name}.json5"
    path.write_text(json.dumps({"listen": {"endpoints": []}, "transport": {"link": {"tls": tls}}}))
    return ZenohSettings(config_file=str(path), mode="peer", connect=(svc.endpoint,),
                         multicast=False)


@pytest.fixture(scope="module")
def robot1(tls_service: TlsService) -> Iterator[tuple[zenoh.Session, Received]]:
    """Camera robot1's session, subscribed to its detections."""
    cert = tls_service.ca.issue("robot1", common_name="robot1")
    got = Received()
    with open_session(_settings(tls_service, "robot1", cert=cert)) as session:
        sub = session.declare_subscriber(f"{PREFIX}/robot1/detections", got)
        try:
            yield session, got
        finally:
            sub.undeclare()  # type: ignore[no-untyped-call]


def _until_answered(robot1: tuple[zenoh.Session, Received]) -> None:
    """Send robot1's frames until one is answered (the links are up then)."""
    session, got = robot1
    before, sequence = got.count(), 0
    end = time.monotonic() + ANSWER_TIMEOUT_S
    while got.count() == before and time.monotonic() < end:
        publish_frame(session, _frame("robot1", sequence), prefix=PREFIX)
        sequence += 1
        wait_for(lambda: got.count() > before, timeout=1.0)
    assert got.count() > before, f"robot1 got no detections within {ANSWER_TIMEOUT_S:g} s"


def test_the_allowed_camera_gets_its_detections(robot1: tuple[zenoh.Session, Received]) -> None:
    _until_answered(robot1)
    assert set(robot1[1].keys) == {f"{PREFIX}/robot1/detections"}


def _refused(svc: TlsService, case: str) -> ZenohSettings:
    if case == "no certificate":
        return _settings(svc, "anonymous", cert=None)
    if case == "plain tcp":
        return ZenohSettings(mode="peer", connect=(svc.endpoint.replace("tls/", "tcp/", 1),),
                             multicast=False)
    return _settings(svc, "robot2", cert=svc.ca.issue("robot2", common_name="robot2"))


@pytest.mark.parametrize("case", ["no certificate", "plain tcp", "a certificate the ACL denies"])
def test_other_clients_get_nothing(tls_service: TlsService, robot1: tuple[zenoh.Session, Received],
                                   case: str) -> None:
    camera, answered = robot1
    _until_answered(robot1)  # the service answers robot1 now
    got = Received()
    with open_session(_refused(tls_service, case)) as session:
        subs = [session.declare_subscriber(f"{PREFIX}/**/{kind}", got)
                for kind in ("detections", "errors", "annotated", "objects")]
        before = answered.count()
        end, sequence = time.monotonic() + NOTHING_WAIT_S, 0
        while time.monotonic() < end:  # its own frames and robot1's, under both names
            for source in ("robot1", "robot2"):
                publish_frame(session, _frame(source, sequence), prefix=PREFIX)
            publish_frame(camera, _frame("robot1", 10_000 + sequence), prefix=PREFIX)
            sequence += 1
            time.sleep(SEND_EVERY_S)
        wait_for(lambda: answered.count() > before, timeout=ANSWER_TIMEOUT_S)
        for sub in subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
        peers = session.info.peers_zid()
    assert answered.count() > before, "robot1 was not answered meanwhile: the test proves nothing"
    assert got.keys == [], f"{case}: received {got.keys[:5]}"
    if case == "a certificate the ACL denies":
        assert peers, "robot2's session never reached the service: the ACL was not tested"
    else:
        assert not peers, f"{case}: a session was established with {peers}"
