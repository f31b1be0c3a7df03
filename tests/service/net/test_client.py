"""``wait_for_peer``: a session that reaches nobody fails naming its endpoint, in bounded time
(real Zenoh sessions on 127.0.0.1, multicast off)."""

from __future__ import annotations

import time

import pytest

from service.net.client import open_session, reached_session, wait_for_peer, where
from service.net.config import SessionError, ZenohSettings
from tests.service.conftest import free_port

TIMEOUT_S = 0.5  # how long the tests let a session look for a peer
SLACK_S = 5.0  # what a busy shared machine may add to that before the failure is "unbounded"


def _connecting(endpoint: str) -> ZenohSettings:
    return ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)


def test_a_session_that_reaches_nobody_fails_naming_the_endpoint_in_time() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = _connecting(endpoint)
    with open_session(settings) as session:
        t0 = time.monotonic()
        with pytest.raises(SessionError, match=f"nothing answered at connect {endpoint} "
                           f"within {TIMEOUT_S:g} s"):
            wait_for_peer(session, settings, timeout=TIMEOUT_S)
        assert time.monotonic() - t0 < TIMEOUT_S + SLACK_S


def test_a_session_that_reaches_a_listener_returns() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohSettings(mode="peer", listen=(endpoint,), multicast=False)), \
            reached_session(_connecting(endpoint), timeout=10.0) as session:
        assert session.info.peers_zid()


def test_where_names_what_the_session_reaches_out_on() -> None:
    assert where(ZenohSettings(connect=("tcp/a:1", "tcp/b:2"))) == "connect tcp/a:1 tcp/b:2"
    assert where(ZenohSettings(listen=("tcp/0.0.0.0:7447",))) == "listen tcp/0.0.0.0:7447"
    assert where(ZenohSettings()) == "multicast scouting"
    assert where(ZenohSettings(multicast=False)) == "no endpoint (multicast off)"
