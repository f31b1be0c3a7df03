"""Object trajectories of a sequence: straight lines or gentle curves that stay valid.

A moving object advances by ``velocity / fps`` each frame.  A step that would leave the
table, the view or the distance range, or push into another object, is replaced by the
first valid reflection (x flipped, y flipped, reversed); if none is valid the object waits
a frame.  The recorded velocity of frame k is exactly the displacement to frame k + 1
times fps, so ``center[k + 1] = center[k] + velocity[k] / fps`` holds for every frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from segmentation.synthetic.geometry import Shape, footprint_polygon, polygon_distance
from segmentation.synthetic.layout import TOUCH_TOLERANCE_M, SceneSpec

__all__ = ["Trajectories", "simulate", "touching_pairs"]

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Trajectories:
    """positions: (F, m, 2) table xy per frame and object; velocities: (F, m, 2) m/s."""

    positions: F64
    velocities: F64

    def shapes(self, scene: SceneSpec, frame: int) -> list[Shape]:
        """The objects' shapes at ``frame``."""
        return [o.shape.moved(float(self.positions[frame, i, 0]),
                              float(self.positions[frame, i, 1]))
                for i, o in enumerate(scene.objects)]


def _rotate(v: F64, angle: float) -> F64:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def simulate(scene: SceneSpec, n_frames: int, fps: float) -> Trajectories:
    """Positions and velocities of every object over ``n_frames`` frames."""
    ws = scene.workspace
    m = len(scene.objects)
    dt = 1.0 / fps
    positions = np.zeros((n_frames, m, 2))
    velocities = np.zeros((n_frames, m, 2))
    pos = np.array([o.shape.center[:2] for o in scene.objects], dtype=np.float64).reshape(m, 2)
    intent = np.array([[o.speed * math.cos(o.heading), o.speed * math.sin(o.heading)]
                       if o.moving else [0.0, 0.0] for o in scene.objects]).reshape(m, 2)
    shapes = [o.shape for o in scene.objects]
    for k in range(n_frames):
        positions[k] = pos
        step = np.zeros((m, 2))
        for i, obj in enumerate(scene.objects):
            if not obj.moving:
                continue
            others = shapes[:i] + shapes[i + 1:]
            v = intent[i]
            chosen: F64 | None = None
            for cand in (v, np.array([-v[0], v[1]]), np.array([v[0], -v[1]]), -v):
                p = pos[i] + cand * dt
                trial = shapes[i].moved(float(p[0]), float(p[1]))
                if ws.fits(trial) and ws.clear_of(trial, others, 0.0):
                    chosen = cand
                    break
            if chosen is None:
                intent[i] = -v  # blocked: wait, and try the other way next frame
                continue
            step[i] = chosen
            pos[i] = pos[i] + chosen * dt
            shapes[i] = shapes[i].moved(float(pos[i, 0]), float(pos[i, 1]))
            intent[i] = _rotate(chosen, obj.turn_rate * dt)
        velocities[k] = step  # on the last frame: the step it would take next
    return Trajectories(positions, velocities)


def touching_pairs(shapes: list[Shape]) -> NDArray[np.bool_]:
    """(m,) True for shapes whose footprint is within TOUCH_TOLERANCE_M of another's."""
    m = len(shapes)
    out = np.zeros(m, dtype=bool)
    polys = [footprint_polygon(s) for s in shapes]
    for i in range(m):
        for j in range(i + 1, m):
            reach = shapes[i].circumradius_xy + shapes[j].circumradius_xy + TOUCH_TOLERANCE_M
            if math.dist(shapes[i].center[:2], shapes[j].center[:2]) > reach:
                continue
            if polygon_distance(polys[i], polys[j]) <= TOUCH_TOLERANCE_M:
                out[i] = out[j] = True
    return out
