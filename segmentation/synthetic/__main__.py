"""``python -m segmentation.synthetic OUT_DIR [--seed N] [--frames F] [--every K]``: dump PNGs."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from segmentation.synthetic.config import SceneConfig
from segmentation.synthetic.preview import dump_preview


def main(argv: list[str] | None = None) -> int:
    """Write preview panels (colour | depth | labels) and truth JSON for a few frames."""
    parser = argparse.ArgumentParser(prog="python -m segmentation.synthetic",
                                     description=__doc__)
    parser.add_argument("out_dir")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenes", type=int, default=1, help="consecutive seeds to dump")
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--every", type=int, default=1)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    args = parser.parse_args(argv)
    cfg = dataclasses.replace(SceneConfig(), n_frames=args.frames, width=args.width,
                              height=args.height)
    for seed in range(args.seed, args.seed + args.scenes):
        for path in dump_preview(args.out_dir, seed=seed, config=cfg, every=args.every):
            sys.stdout.write(f"{path}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
