"""A labelled crop folder harvested from generated tabletop scenes.

The service classifies crops the segmentation cuts from a table scene: an object seen
from above at some distance, with table around it.  The shipped fruit model is trained
on 100x100 outline drawings and does not see such crops.  This builds a data folder (one
sub-folder per class) from generated scenes: every region the ``rgbd`` preset finds that
matches a ground-truth object (mask IoU >= 0.5) is cut with the service's own crop square
and saved under the object's class.  ``rgbd-detect train`` then trains on it like on any
folder of photos.  Scene seeds are disjoint from the demo's and the tests'.

    python -m training.scenes OUT_DIR [--scenes 400] [--first-seed 100000]
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from tqdm import tqdm

from segmentation.annotate import encode_png
from segmentation.core.settings import atomic_write_bytes
from segmentation.evaluate import score_frame
from segmentation.segment import segment
from segmentation.synthetic import PhotoSplit, SceneConfig, generate_scene

__all__ = ["harvest"]

FIRST_SEED = 100_000  # far from the seeds the demo (4), tests (0-99) and benches (99-300) use
CROP_SIZE = 128  # saved crop side; the fast model resizes to 64


def harvest(out: Path, *, scenes: int, first_seed: int = FIRST_SEED,
            photo_split: PhotoSplit = PhotoSplit.TRAINING) -> Counter[str]:
    """Write crops of ``scenes`` generated scenes under ``out/<class>/``; returns class counts."""
    cfg = SceneConfig(n_objects=(2, 8), photo_split=photo_split)
    counts: Counter[str] = Counter()
    for seed in tqdm(range(first_seed, first_seed + scenes), desc="harvest", unit="scene"):
        frame, truth = generate_scene(cfg, seed=seed)
        regions = segment(frame)
        fs = score_frame(regions.labels, len(regions), truth.labels, len(truth.ids))
        crops = regions.crops(frame.bgr(), size=CROP_SIZE)
        for i, j in zip(fs.matched_pred.tolist(), fs.matched_truth.tolist(), strict=True):
            cls = truth.classes[j]
            if (png := encode_png(crops[i])) is not None:
                atomic_write_bytes(out / cls / f"s{seed}_{i}.png", png)
                counts[cls] += 1
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description="harvest a labelled crop folder from generated scenes")
    ap.add_argument("out", type=Path)
    ap.add_argument("--scenes", type=int, default=400)
    ap.add_argument("--first-seed", type=int, default=FIRST_SEED)
    ap.add_argument("--photos", choices=[p.value for p in PhotoSplit], default="training",
                    help="which fruit photo folder textures the fruits (validation for testing)")
    args = ap.parse_args()
    counts = harvest(args.out, scenes=args.scenes, first_seed=args.first_seed,
                     photo_split=PhotoSplit(args.photos))
    for cls, n in sorted(counts.items()):
        print(f"{cls:<14} {n:>5} crops")  # noqa: T201 - a command-line tool


if __name__ == "__main__":
    main()
