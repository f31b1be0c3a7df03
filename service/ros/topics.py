"""Small helpers to look at a bag's topics: grouping, first messages and name matching."""

from __future__ import annotations

from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection

__all__ = ["AVOID_HINTS", "COLOR_HINTS", "DEPTH_HINTS", "by_topic", "common_prefix", "first_message",
           "name_score"]

COLOR_HINTS, DEPTH_HINTS = ("color", "rgb"), ("depth",)  # topic-name words preferred per role
AVOID_HINTS = ("infra", "/ir", "confidence", "mono")  # topic-name words that lose ties


def first_message(reader: AnyReader, conns: list[Connection]) -> Any:
    """The first message (deserialised) on ``conns``, or None."""
    gen = reader.messages(connections=conns)
    try:
        for conn, _t, raw in gen:
            return reader.deserialize(raw, conn.msgtype)
    finally:
        gen.close()
    return None


def by_topic(reader: AnyReader) -> dict[str, list[Connection]]:
    """The bag's connections grouped by topic (a ROS 1 topic may have several)."""
    topics: dict[str, list[Connection]] = {}
    for c in reader.connections:
        topics.setdefault(c.topic, []).append(c)
    return topics


def name_score(topic: str, hints: tuple[str, ...]) -> tuple[int, int]:
    """How well a topic name fits a role: (hint words present, -avoided words present)."""
    t = topic.lower()
    return (sum(h in t for h in hints), -sum(h in t for h in AVOID_HINTS))


def common_prefix(a: str, b: str) -> int:
    """Number of leading path segments two topic names share."""
    n = 0
    for x, y in zip(a.strip("/").split("/"), b.strip("/").split("/"), strict=False):
        if x != y:
            break
        n += 1
    return n
