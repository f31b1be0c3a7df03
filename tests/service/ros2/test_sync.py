"""The approximate-time synchronisation of color, depth and camera info."""

from __future__ import annotations

from service.ros2.sync import ApproximateSync, Stamped, Stream


def test_approximate_sync() -> None:
    ms = 1_000_000
    sync = ApproximateSync(slop_ns=10 * ms, queue_size=4)
    item = {t: Stamped(t * ms, b"") for t in (0, 33, 40, 66, 100)}
    sync.add(Stream.COLOR, item[0])
    sync.add(Stream.COLOR, item[33])
    sync.add(Stream.INFO, item[0])
    sync.add(Stream.INFO, item[33])
    assert sync.pop() is None  # no depth yet
    sync.add(Stream.DEPTH, item[40])  # 7 ms after color 33: within the slop
    m = sync.pop()
    assert m is not None and (m.color, m.depth, m.info) == (item[33], item[40], item[33])
    assert sync.dropped == 1 and sync.pending(Stream.COLOR) == 0  # color 0 was skipped
    sync.add(Stream.COLOR, item[66])
    sync.add(Stream.DEPTH, Stamped(80 * ms, b""))  # 14 ms off: too far
    assert sync.pop() is None
    latest = ApproximateSync(slop_ns=10 * ms, queue_size=4, info_latest=True)
    latest.add(Stream.INFO, item[0])
    latest.add(Stream.COLOR, item[100])
    latest.add(Stream.DEPTH, item[100])
    m = latest.pop()
    assert m is not None and m.info == item[0]
    latest.add(Stream.COLOR, item[33])  # time went backwards: start over
    assert latest.resets == 1 and latest.pending(Stream.INFO) == 0
