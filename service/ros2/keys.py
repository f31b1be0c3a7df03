"""Zenoh key expressions and attachments of ROS 2 topics, in both ways ROS 2 reaches Zenoh.

``rmw_zenoh`` (the ROS 2 middleware over Zenoh, Jazzy and later; Humble via its backport)
publishes each topic on ``<domain_id>/<fully qualified name without outer slashes>/<DDS type
name>/<type hash>``, e.g.::

    0/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_d31d41a9...

(``TopicInfo`` in rmw_zenoh_cpp's ``liveliness_utils.cpp``: inner slashes stay, one leading
and one trailing slash are stripped; the type hash is the REP-2011 ``RIHS01_<sha256>`` or
``TypeHashNotSupported`` on Humble.)  Every sample carries an attachment in the Zenoh
serialization format: int64 sequence number, int64 source timestamp (ns), then the 16-byte
publisher GID as a sequence (LEB128 length 16, then the bytes) -- 33 bytes.  Early rmw_zenoh
releases put a string key before each of the three values; :meth:`Attachment.decode` reads both.

``zenoh-bridge-ros2dds`` routes a DDS topic ``/a/b`` to the key ``a/b``, prefixed by the
bridge's ``namespace`` when one is set (``bot1/a/b``); samples carry the same CDR bytes and
no attachment.
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass
from enum import StrEnum

from segmentation.core.errors import FormatError, ValidationError

__all__ = [
    "ADMIN_SPACE",
    "GID_SIZE",
    "HUMBLE_TYPE_HASH",
    "Attachment",
    "KeyStyle",
    "dds_type_name",
    "default_qos_string",
    "fully_qualified",
    "gid_for",
    "liveliness_key",
    "mangle",
    "subscription_key",
    "topic_key",
]

GID_SIZE = 16
"""Bytes of an rmw GID (RMW_GID_STORAGE_SIZE)."""
HUMBLE_TYPE_HASH = "TypeHashNotSupported"
"""What rmw_zenoh puts in the type-hash chunk on Humble, which has no type hashes."""
ADMIN_SPACE = "@ros2_lv"
"""First chunk of rmw_zenoh's graph (liveliness) tokens."""
_SLASH_REPLACEMENT = "%"
_INT64 = struct.Struct("<q")
_ATTACHMENT_LEN = 2 * _INT64.size + 1 + GID_SIZE
_KEYED_NAMES = (b"sequence_number", b"source_timestamp", b"source_gid")
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
_TYPE_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)/msg/([A-Za-z_][A-Za-z0-9_]*)$")


class KeyStyle(StrEnum):
    """How ROS 2 topics are mapped to Zenoh keys."""

    RMW_ZENOH = "rmw_zenoh"
    BRIDGE = "bridge"


def _chunks(name: str, what: str) -> str:
    """``name`` without outer slashes, checked to be a ROS name (no wildcards, no ``//``)."""
    inner = name.strip("/")
    if inner and not _NAME_RE.match(inner):
        raise ValidationError(what, repr(name), "a ROS 2 name like /camera/color/image_raw "
                              "(letters, digits, _ and single /)")
    return inner


def fully_qualified(topic: str, namespace: str = "") -> str:
    """``/<namespace>/<topic>``: the namespace is put in front of every topic, relative or not."""
    t = _chunks(topic, "topic")
    if not t:
        raise ValidationError("topic", repr(topic), "a non-empty ROS 2 topic name")
    ns = _chunks(namespace, "namespace")
    return f"/{ns}/{t}" if ns else f"/{t}"


def dds_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_`` (the rmw type name)."""
    m = _TYPE_RE.match(msgtype)
    if not m:
        raise ValidationError("msgtype", repr(msgtype), "a message type like sensor_msgs/msg/Image")
    return f"{m.group(1)}::msg::dds_::{m.group(2)}_"


def topic_key(topic: str, msgtype: str, *, style: KeyStyle | str, domain_id: int = 0,
              namespace: str = "", type_hash: str = "") -> str:
    """The key a publisher of ``topic`` puts on (``type_hash`` is needed for rmw_zenoh)."""
    name = fully_qualified(topic, namespace)[1:]
    if KeyStyle(style) is KeyStyle.BRIDGE:
        return name
    if not type_hash or any(c in type_hash for c in "/*$?#"):
        raise ValidationError("type_hash", repr(type_hash),
                              f"RIHS01_<64 hex digits> or {HUMBLE_TYPE_HASH}")
    return f"{_domain(domain_id)}/{name}/{dds_type_name(msgtype)}/{type_hash}"


def subscription_key(topic: str, msgtype: str, *, style: KeyStyle | str, domain_id: int = 0,
                     namespace: str = "") -> str:
    """The key expression to subscribe ``topic`` with; any type hash matches (``*``)."""
    name = fully_qualified(topic, namespace)[1:]
    if KeyStyle(style) is KeyStyle.BRIDGE:
        return name
    return f"{_domain(domain_id)}/{name}/{dds_type_name(msgtype)}/*"


def _domain(domain_id: int) -> int:
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise ValidationError("domain_id", repr(domain_id), "an integer 0 to 232 (ROS_DOMAIN_ID)")
    return domain_id


def mangle(name: str) -> str:
    """A name as one liveliness key chunk: ``/`` becomes ``%`` (the empty namespace ``/`` is ``%``)."""
    return name.replace("/", _SLASH_REPLACEMENT) or _SLASH_REPLACEMENT


def default_qos_string() -> str:
    """rmw_zenoh's QoS chunk of a token whose QoS equals its default profile (all fields empty)."""
    return "::,:,:,:,,"


def liveliness_key(*, domain_id: int, zid: str, node_id: int, entity_id: int, kind: str,
                   node_name: str, namespace: str = "", enclave: str = "/",
                   topic: str = "", msgtype: str = "", type_hash: str = "") -> str:
    """An rmw_zenoh graph token: ``@ros2_lv/<domain>/<zid>/<nid>/<id>/<kind>/<enclave>/<ns>/<node>``
    then, for ``kind`` MP (publisher) or MS (subscription), ``/<topic>/<type>/<hash>/<qos>``."""
    if kind not in ("NN", "MP", "MS"):
        raise ValidationError("kind", repr(kind), "NN, MP or MS")
    ns = "/" + _chunks(namespace, "namespace")
    parts = [ADMIN_SPACE, str(_domain(domain_id)), zid, str(node_id), str(entity_id), kind,
             mangle(enclave), mangle(ns), mangle(_chunks(node_name, "node_name"))]
    if kind != "NN":
        parts += [mangle(topic), dds_type_name(msgtype), type_hash, default_qos_string()]
    return "/".join(parts)


def gid_for(key: str) -> bytes:
    """A 16-byte GID derived from an entity's liveliness key (rmw_zenoh hashes it the same way,
    with XXH3-128; any stable unique 16 bytes serve a listener)."""
    return hashlib.blake2b(key.encode(), digest_size=GID_SIZE).digest()


@dataclass(frozen=True, slots=True)
class Attachment:
    """The metadata rmw_zenoh attaches to every published sample."""

    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes

    def __post_init__(self) -> None:
        if len(self.source_gid) != GID_SIZE:
            raise ValidationError("source_gid", f"{len(self.source_gid)} bytes", f"{GID_SIZE} bytes")

    def encode(self) -> bytes:
        """The current format: int64 LE, int64 LE, LEB128(16) and the GID (33 bytes)."""
        return (_INT64.pack(self.sequence_number) + _INT64.pack(self.source_timestamp_ns)
                + bytes([GID_SIZE]) + self.source_gid)

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        """Read the current 33-byte format or the early keyed one (a string before each value)."""
        if len(data) == _ATTACHMENT_LEN and data[2 * _INT64.size] == GID_SIZE:
            seq, = _INT64.unpack_from(data, 0)
            stamp, = _INT64.unpack_from(data, _INT64.size)
            return cls(seq, stamp, bytes(data[2 * _INT64.size + 1:]))
        return cls._decode_keyed(data)

    @classmethod
    def _decode_keyed(cls, data: bytes) -> Attachment:
        pos = 0
        ints: list[int] = []
        gid = b""
        for i, name in enumerate(_KEYED_NAMES):
            if pos >= len(data) or data[pos] != len(name) or data[pos + 1: pos + 1 + len(name)] != name:
                raise FormatError(f"rmw_zenoh attachment: {len(data)} bytes, neither the 33-byte "
                                  "format nor the keyed one (sequence_number, source_timestamp, "
                                  "source_gid)")
            pos += 1 + len(name)
            if i < 2:
                if pos + _INT64.size > len(data):
                    raise FormatError("rmw_zenoh attachment: truncated")
                ints.append(_INT64.unpack_from(data, pos)[0])
                pos += _INT64.size
            else:
                if pos >= len(data) or data[pos] != GID_SIZE or pos + 1 + GID_SIZE != len(data):
                    raise FormatError("rmw_zenoh attachment: source_gid is not 16 bytes")
                gid = bytes(data[pos + 1:])
        seq, stamp = ints
        return cls(seq, stamp, gid)
