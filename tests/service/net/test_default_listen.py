"""A session that is not told where to listen listens on loopback only (docs/security.md),
not on Zenoh's default of every interface: the config, and a real ``serve`` with only
``--connect`` or no flag at all, whose listening TCP sockets are read from /proc."""

from __future__ import annotations

import ipaddress
import json
import os
import socket
from pathlib import Path

import pytest

from service.net.config import LOOPBACK_LISTEN, ZenohSettings, zenoh_config
from tests.service.conftest import free_port
from tests.service.net.serve_process import serving

_TCP_LISTEN = "0A"  # the LISTEN state in /proc/net/tcp


def _listen(settings: ZenohSettings) -> object:
    return json.loads(zenoh_config(settings).get_json("listen/endpoints"))


def test_no_listen_endpoint_means_loopback_only(tmp_path: Path) -> None:
    loopback = {mode: list(eps) for mode, eps in LOOPBACK_LISTEN.items()}
    assert all(ep.startswith("tcp/127.0.0.1:") for eps in loopback.values() for ep in eps)
    assert _listen(ZenohSettings()) == loopback
    assert _listen(ZenohSettings(connect=("tcp/192.0.2.1:7447",), multicast=False)) == loopback
    assert _listen(ZenohSettings(listen=("tcp/0.0.0.0:7447",))) == ["tcp/0.0.0.0:7447"]  # asked for
    f = tmp_path / "z.json5"
    f.write_text('{ transport: { link: { tls: { enable_mtls: true } } } }')  # says nothing of listen
    assert _listen(ZenohSettings(config_file=str(f))) == loopback
    f.write_text('{ listen: { endpoints: ["tls/0.0.0.0:7447"] } }')  # the file's choice is kept
    assert _listen(ZenohSettings(config_file=str(f))) == ["tls/0.0.0.0:7447"]
    f.write_text('{ listen: { endpoints: [] } }')  # nowhere
    assert _listen(ZenohSettings(config_file=str(f))) == []


def _address(hex_address: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """An address of /proc/net/tcp{,6} (32-bit words in host order, little-endian here)."""
    raw = bytes.fromhex(hex_address)
    swapped = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return ipaddress.ip_address(swapped)


def listening_tcp(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket process ``pid`` listens on (Linux /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:["):-1])
    out = []
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[3] == _TCP_LISTEN and cols[9] in inodes:
                host, port = cols[1].split(":")
                out.append((str(_address(host)), int(port, 16)))
    return sorted(out)


def test_listening_sockets_are_read_from_proc() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        assert ("127.0.0.1", s.getsockname()[1]) in listening_tcp(os.getpid())


@pytest.mark.skipif(not Path("/proc/self/net/tcp").exists(), reason="reads Linux /proc")
@pytest.mark.parametrize("flags", [["--connect", "tcp/127.0.0.1:{port}", "--no-multicast"], []],
                         ids=["only --connect", "no flag"])
def test_default_serve_listens_on_loopback_only(flags: list[str]) -> None:
    flags = [f.format(port=free_port()) for f in flags]  # nothing listens there: it retries
    with serving(["--prefix", "tlisten", *flags]) as proc:
        sockets = listening_tcp(proc.pid)
    assert sockets, "serve listens nowhere: its peers could not connect to it"
    wide = [(host, port) for host, port in sockets if not ipaddress.ip_address(host).is_loopback]
    assert not wide, f"serve {' '.join(flags)} listens beyond loopback: {wide}"
