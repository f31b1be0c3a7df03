"""What handing a frame to a worker process and its prepared frame back costs (service.worker_processes).

A ``spawn`` process echoes, without any pipeline work: a 640x480 frame message in (1.5 MB,
bgr8 + 16UC1) and a prepared frame back (the decoded color and float32 depth, 2.1 MB, plus the
crops and regions), each way either as bytes over the process's pipe (``send_bytes``, the
reply pickled) or through a ``multiprocessing.shared_memory`` block per direction (the data
copied in by the sender, copied out by the receiver, only a small header over the pipe).  It
prints the median round trip and the CPU the service's side spends on it, per frame::

    python bench/process_handoff.py [--frames 300]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import pickle
import statistics
import time
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory

import numpy as np

IN_BYTES = 640 * 480 * 3 + 640 * 480 * 2 + 300  # the frame message: bgr8, 16UC1, header
OUT_SHAPES = ((480, 640, 3), (480, 640), (8, 64, 64, 3))  # color, depth (float32), crops


def _reply() -> list[np.ndarray]:
    return [np.zeros(OUT_SHAPES[0], np.uint8), np.zeros(OUT_SHAPES[1], np.float32),
            np.zeros(OUT_SHAPES[2], np.uint8)]


def _echo(conn: Connection, shm_in: str, shm_out: str) -> None:
    a, b = SharedMemory(name=shm_in), SharedMemory(name=shm_out)
    arrays = _reply()
    try:
        while (msg := conn.recv_bytes()) != b"stop":
            if msg == b"shm":
                n = int.from_bytes(conn.recv_bytes(), "little")
                payload = bytes(a.buf[:n])  # the decoder gets its own bytes
                off = 0
                for arr in arrays:
                    b.buf[off: off + arr.nbytes] = arr.tobytes()
                    off += arr.nbytes
                conn.send_bytes(off.to_bytes(8, "little"))
            else:
                payload = conn.recv_bytes()
                conn.send(arrays)
            del payload
    finally:
        a.close()
        b.close()


def _round_trips(conn: Connection, how: str, frames: int, a: SharedMemory,
                 b: SharedMemory) -> tuple[float, float]:
    payload = bytes(IN_BYTES)
    wall, cpu = [], []
    for _ in range(frames):
        t, c = time.perf_counter(), time.thread_time()
        if how == "shm":
            a.buf[:IN_BYTES] = payload
            conn.send_bytes(b"shm")
            conn.send_bytes(IN_BYTES.to_bytes(8, "little"))
            conn.recv_bytes()
            out, off = [], 0
            for shape, dt in zip(OUT_SHAPES, (np.uint8, np.float32, np.uint8), strict=True):
                arr = np.ndarray(shape, dt, buffer=b.buf, offset=off).copy()
                off += arr.nbytes
                out.append(arr)
        else:
            conn.send_bytes(b"pipe")
            conn.send_bytes(payload)
            out = conn.recv()
        wall.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
        del out
    return statistics.median(wall) * 1e3, statistics.median(cpu) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="round trips per way")
    args = ap.parse_args()
    out_bytes = sum(int(np.prod(s)) * (4 if i == 1 else 1) for i, s in enumerate(OUT_SHAPES))
    a, b = SharedMemory(create=True, size=IN_BYTES), SharedMemory(create=True, size=out_bytes)
    ctx = mp.get_context("spawn")
    ours, theirs = ctx.Pipe()
    proc = ctx.Process(target=_echo, args=(theirs, a.name, b.name), daemon=True)
    proc.start()
    theirs.close()
    try:
        print(f"in {IN_BYTES / 1e6:.2f} MB, back {out_bytes / 1e6:.2f} MB (+ pickle framing), "
              f"{args.frames} round trips each, median")
        for how in ("pipe", "shm", "pipe", "shm"):  # twice each, interleaved: the drift
            ms, cpu = _round_trips(ours, how, args.frames, a, b)
            print(f"{how:<5} round trip {ms:6.2f} ms, service-side CPU {cpu:5.2f} ms")
        print(f"pickle of the reply alone: {len(pickle.dumps(_reply(), protocol=5)) / 1e6:.2f} MB")
    finally:
        ours.send_bytes(b"stop")
        proc.join(10)
        a.close()
        a.unlink()
        b.close()
        b.unlink()


if __name__ == "__main__":
    main()
