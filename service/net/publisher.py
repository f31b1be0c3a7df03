"""Publishing a camera's frames, each written once into Zenoh shared memory.

``session.put(bytes)`` copies a 1.5 MB message twice before it leaves: into a Zenoh buffer,
then, for a subscriber on the same machine, into shared memory.  A :class:`FramePublisher`
writes the encoded parts of each frame straight into a shared-memory buffer of its own and
puts that: the ``put`` returns ~0.4 ms sooner at 640x480 and the encoding costs no more than
joining the parts into ``bytes`` (docs/performance.md).  A subscriber on another machine gets
the same bytes over the network.  Where shared memory cannot be had (no ``/dev/shm``, the
pool full of frames receivers still hold, ``shm_mb = 0``) the frame goes as plain bytes.
A publisher killed outright leaves its pool in ``/dev/shm`` until the next Zenoh process on the
machine starts and removes it (zenoh 1.10); a receiver is not disturbed (its copy is its own).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import zenoh
import zenoh.shm as zshm

from segmentation.core.errors import ValidationError
from segmentation.frame import Frame
from service.net.wire import encode_frame_parts

__all__ = ["SHM_POOL_MB", "EncodedFrame", "FramePublisher"]

log = logging.getLogger("rgbd_detect.client")

SHM_POOL_MB = 32
"""Shared memory a publisher sets aside for frames in flight: more holds more (or larger: a
1920x1080 frame is 10.4 MB) frames that receivers have not released yet; less takes less of
``/dev/shm`` (64 MB in a default Docker container).  0 = always plain bytes."""

MAX_SHM_POOL_MB = 4096  # far above any sensible pool; a typo of 10x does not take the machine's memory


@dataclass(frozen=True, slots=True)
class EncodedFrame:
    """A frame message and the key it goes to; ``payload`` is plain bytes or shared memory."""

    key: str
    payload: bytes | zenoh.ZBytes
    nbytes: int


class FramePublisher:
    """Publishes frames on ``<prefix>/<frame.source>/frame`` through one session.

    Keep one per camera for its lifetime (the pool is created on the first frame and freed
    with the publisher), used from one thread at a time.  ``shm_frames`` and
    ``plain_frames`` count how each frame went.
    """

    def __init__(self, session: zenoh.Session, *, prefix: str = "rgbd",
                 shm_mb: int = SHM_POOL_MB) -> None:
        if isinstance(shm_mb, bool) or not isinstance(shm_mb, int) \
                or not 0 <= shm_mb <= MAX_SHM_POOL_MB:
            raise ValidationError("shm_mb", repr(shm_mb),
                                  f"an integer 0 to {MAX_SHM_POOL_MB} (0 = no shared memory)")
        self.session = session
        self.prefix = prefix
        self.shm_mb = shm_mb
        self.shm_frames = 0
        self.plain_frames = 0
        self._provider: zshm.ShmProvider | None = None
        self._tried = shm_mb == 0  # the pool is made once, on the first frame
        self._full = False  # told once each time the pool fills up

    def publish(self, frame: Frame, **encoding: Any) -> int:
        """Encode ``frame`` (``encoding`` as for :func:`~service.net.wire.encode_frame`) and
        publish it; returns the bytes sent."""
        return self.send(self.encode(frame, **encoding))

    def encode(self, frame: Frame, **encoding: Any) -> EncodedFrame:
        """The message of ``frame``, in shared memory when there is room, ready to send."""
        parts = encode_frame_parts(frame, **encoding)
        size = sum(len(p) for p in parts)
        shared = self._shared(parts, size)
        return EncodedFrame(f"{self.prefix}/{frame.source}/frame",
                            b"".join(parts) if shared is None else shared, size)

    def send(self, message: EncodedFrame) -> int:
        """Put an encoded frame (each once: a shared-memory payload is handed over)."""
        self.session.put(message.key, message.payload)
        if isinstance(message.payload, bytes):
            self.plain_frames += 1
        else:
            self.shm_frames += 1
        return message.nbytes

    def _shared(self, parts: tuple[bytes, ...], size: int) -> zenoh.ZBytes | None:
        """The message written into a shared-memory buffer, or None where there is none."""
        provider = self._pool()
        if provider is None:
            return None
        if size > self.shm_mb * 2**20:  # never fits: no collecting and compacting every frame
            self._no_room(f"a {size}-byte frame is larger than the {self.shm_mb} MB pool; frames "
                          "this size go as plain bytes")
            return None
        try:  # collect buffers receivers released, compact, then give up for this frame
            buf = provider.alloc(size, zshm.GarbageCollect(zshm.Defragment()))
        except zenoh.ZError as err:
            self._no_room(f"no {size} bytes free in the {self.shm_mb} MB pool ({err}); frames "
                          "go as plain bytes until there are")
            return None
        self._full = False
        offset = 0
        for part in parts:
            buf[offset: offset + len(part)] = part
            offset += len(part)
        return zenoh.ZBytes(buf)

    def _no_room(self, why: str) -> None:
        """Plain bytes for this frame; told once each time the pool stops taking frames."""
        if not self._full:
            log.info("shared memory: %s", why)
        self._full = True

    def _pool(self) -> zshm.ShmProvider | None:
        if not self._tried:
            self._tried = True
            try:
                self._provider = zshm.ShmProvider.default_backend(self.shm_mb * 2**20)
            except zenoh.ZError as err:
                log.info("shared memory: no %d MB pool (%s); frames go as plain bytes",
                         self.shm_mb, err)
        return self._provider
