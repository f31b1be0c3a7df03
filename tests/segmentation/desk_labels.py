"""Boxes (x, y, w, h) labelled by hand once on the two TUM freiburg2 desk frames (ch7/1.png, 2.png).

Labelled on 4-6x zoomed crops with a 5 px grid; each box is the object's visible extent
in the color image (the mug includes its handle side, the cans their full height).
"""

from __future__ import annotations

DESK_OBJECTS: dict[int, dict[str, tuple[int, int, int, int]]] = {
    1: {
        "computer_mouse": (378, 322, 29, 38),
        "mug": (448, 296, 40, 58),
        "tape_roll": (537, 292, 71, 56),
        "can_front": (44, 259, 38, 55),
        "can_back": (420, 132, 16, 39),
    },
    2: {
        "computer_mouse": (337, 329, 30, 39),
        "mug": (405, 312, 37, 58),
        "tape_roll": (494, 317, 67, 52),
        "can_front": (32, 255, 38, 59),
        "can_back": (415, 150, 15, 39),
    },
}
