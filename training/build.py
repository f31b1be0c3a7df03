"""``dataset build``: raw photos to square object crops, the original procedure.

Per photo: the seed watershed segmentation; each contour's box becomes a square from its
larger side, grown by a margin; squares below a minimum side are dropped; the one whose
centre is closest to the photo centre is cropped and resized.  Margin and minimum side
are fractions of the photo size.  The output folder gets the crops (one folder per
class), ``manifest.csv`` (every photo, kept or rejected and why), ``contact_sheet.png``
for review, ``build.toml`` and ``reject.txt`` (edit it and build again: listed crops are
left out).  The folder is built beside the target and swapped in at the end, so a failed
build leaves the previous one untouched.
"""

from __future__ import annotations

import csv
import io
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from models.metadata import UNKNOWN
from segmentation.core.settings import make_dirs, save_toml, to_mapping
from segmentation.regions import crop_square, square_from_box
from segmentation.seed import SeedSettings, seed_watershed
from training.augment import offline_variants
from training.config import BuildConfig, DatasetError
from training.data import list_class_images, negatives_dir, read_image
from training.negatives import photo_files
from training.reports import contact_sheet_png, encode_png
from training.workdirs import remove_leftovers, work_dir

__all__ = ["REJECT_FILE", "BuildReport", "build_dataset", "pick_square", "read_reject_list"]

REJECT_FILE = "reject.txt"
MANIFEST = "manifest.csv"
_REJECT_HEADER = ("# One crop per line (class/name.png, name, or the source photo path) to leave\n"
                  "# out of the next `rgbd-detect dataset build` into this folder.\n")


@dataclass(frozen=True, slots=True)
class BuildReport:
    """What a build did: rows of the manifest and the counts."""

    out_dir: Path
    rows: tuple[dict[str, str], ...]
    classes: tuple[str, ...]
    kept: int
    rejected: int
    reasons: dict[str, int] = field(default_factory=dict)
    negatives: int = 0
    """Photos copied from the raw folders' ``unknown/`` (your negatives) to ``out/unknown/``."""
    leftovers: tuple[Path, ...] = ()
    """Work folders of earlier builds killed outright, removed before this one."""


def pick_square(bgr: NDArray[np.uint8], cfg: BuildConfig) -> tuple[NDArray[np.int32] | None, str]:
    """The crop square (x, y, side) of a photo, or None and why not."""
    h, w = bgr.shape[:2]
    if cfg.thicken_dark_px:
        kernel = np.ones((2 * cfg.thicken_dark_px + 1,) * 2, np.uint8)
        bgr = np.asarray(cv2.erode(bgr, kernel), dtype=np.uint8)
    regions = seed_watershed(bgr, settings=SeedSettings(
        foreground_fraction=cfg.foreground_fraction, margin_fraction=0.0))
    if len(regions) == 0:
        return None, "no region found"
    margin = round(cfg.margin_fraction * max(h, w))
    squares = square_from_box(regions.boxes, margin=margin)
    min_side = max(1, round(cfg.min_side_fraction * min(h, w)))
    big = np.flatnonzero(squares[:, 2] >= min_side)
    if len(big) == 0:
        return None, f"no square of at least {min_side} px"
    centres = squares[big, :2] + squares[big, 2:3] / 2.0
    dist = np.hypot(centres[:, 0] - w / 2.0, centres[:, 1] - h / 2.0)
    # a line drawing's strokes are all the object's (an outline broken where it touched the
    # photo's border comes out as separate arcs); a photo's regions only when they are close
    gap = max(h, w) if cfg.thicken_dark_px else round(cfg.join_gap_fraction * max(h, w))
    box = _joined_box(regions.boxes, int(big[int(np.argmin(dist))]), gap=gap)
    return square_from_box(box[None, :], margin=margin)[0], ""


def _joined_box(boxes: NDArray[np.int32], first: int, *, gap: int) -> NDArray[np.int32]:
    """The box (x, y, w, h) of region ``first`` grown by every region whose box comes within
    ``gap`` pixels of it, until none does: the pieces of one object (the arcs of an outline
    broken where it touched the photo's border, the halves of a banana) make one crop."""
    x0, y0 = boxes[:, 0], boxes[:, 1]
    x1, y1 = x0 + boxes[:, 2], y0 + boxes[:, 3]
    taken = np.zeros(len(boxes), bool)
    taken[first] = True
    bx0, by0, bx1, by1 = int(x0[first]), int(y0[first]), int(x1[first]), int(y1[first])
    while True:
        near = ~taken & (x0 <= bx1 + gap) & (x1 >= bx0 - gap) & (y0 <= by1 + gap) & (y1 >= by0 - gap)
        if not near.any():
            return np.array([bx0, by0, bx1 - bx0, by1 - by0], np.int32)
        taken |= near
        bx0, by0 = min(bx0, int(x0[near].min())), min(by0, int(y0[near].min()))
        bx1, by1 = max(bx1, int(x1[near].max())), max(by1, int(y1[near].max()))


def read_reject_list(path: Path) -> set[str]:
    """Entries of a reject list (comments and blank lines skipped)."""
    if not path.is_file():
        return set()
    lines = path.read_text(encoding="utf-8").splitlines()
    return {s.strip() for s in lines if s.strip() and not s.strip().startswith("#")}


def _collect(raw_dirs: Sequence[Path]) -> list[tuple[str, Path, str]]:
    """(class, photo, output stem) for every photo; stems prefixed by the folder when several."""
    items: list[tuple[str, Path, str]] = []
    for raw in raw_dirs:
        prefix = f"{raw.name.lower()}_" if len(raw_dirs) > 1 else ""
        for cls, files in list_class_images(raw).items():
            items += [(cls, f, prefix + f.stem) for f in files]
    seen: dict[str, Path] = {}
    for cls, f, stem in items:
        key = f"{cls}/{stem}"
        if key in seen:
            raise DatasetError(f"photos {seen[key]} and {f} would both become {key}.png; "
                               "rename one")
        seen[key] = f
    if len({c for c, _, _ in items}) < 2:
        raise DatasetError(f"raw folder(s) {', '.join(map(str, raw_dirs))}: one class only; "
                           "a classifier needs at least two class folders")
    return items


def _check_out_dir(out_dir: Path, raw_dirs: Sequence[Path]) -> None:
    for raw in raw_dirs:
        if out_dir.resolve() == raw.resolve() or raw.resolve() in out_dir.resolve().parents:
            raise DatasetError(f"output folder {out_dir} is inside the raw folder {raw}")
    if out_dir.exists() and (not out_dir.is_dir() or (any(out_dir.iterdir())
                                                       and not (out_dir / MANIFEST).is_file())):
        raise DatasetError(f"output folder {out_dir} exists and is not a dataset build "
                           f"(no {MANIFEST}); choose a new or empty folder")


def build_dataset(raw_dirs: Sequence[str | Path], out_dir: str | Path, *,
                  config: BuildConfig | None = None, reject_file: str | Path | None = None,
                  seed: int = 0, progress: bool = True) -> BuildReport:
    """Build a crop data folder in ``out_dir`` from class folders of photos in ``raw_dirs``.

    ``reject_file`` defaults to ``out_dir/reject.txt`` from the previous build.
    """
    cfg = config or BuildConfig()
    raws = [Path(r) for r in raw_dirs]
    out = Path(out_dir)
    _check_out_dir(out, raws)
    items = _collect(raws)
    reject_path = Path(reject_file) if reject_file else out / REJECT_FILE
    if reject_file and not reject_path.is_file():
        raise DatasetError(f"reject list {reject_path}: not found")
    rejects = read_reject_list(reject_path)
    rng = np.random.default_rng(seed)
    make_dirs(out.parent)
    leftovers = remove_leftovers(out.parent, out.name, "build")  # of builds killed outright
    tmp = work_dir(out.parent, out.name, "build")
    try:
        rows, sheet = _build_into(tmp, items, raws, cfg, rejects, rng, progress)
        negatives = _copy_negatives(raws, tmp / UNKNOWN)
        classes = tuple(sorted({c for c, _, _ in items}))
        _write_extras(tmp, rows, sheet, cfg, raws, reject_path, rejects)
        _swap(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    reasons: dict[str, int] = {}
    for r in rows:
        if r["status"] == "rejected":
            key = r["reason"].split(" (")[0]
            reasons[key] = reasons.get(key, 0) + 1
    kept = sum(r["status"] == "kept" for r in rows)
    return BuildReport(out, tuple(rows), classes, kept, len(rows) - kept, reasons, negatives,
                       tuple(leftovers))


def _copy_negatives(raws: Sequence[Path], dest: Path) -> int:
    """Copy the photos of every raw folder's ``unknown/`` (negatives: scenes with none of the
    classes; ``train`` crops them, with the shipped ones) to ``dest``, byte for byte."""
    n = 0
    for raw in raws:
        neg = negatives_dir(raw)
        if neg is None:
            continue
        prefix = f"{raw.name.lower()}_" if len(raws) > 1 else ""
        for f in photo_files([neg]):
            make_dirs(dest)
            shutil.copyfile(f, dest / (prefix + f.relative_to(neg).as_posix().replace("/", "_")))
            n += 1
    return n


def _build_into(tmp: Path, items: list[tuple[str, Path, str]], raws: Sequence[Path],
                cfg: BuildConfig, rejects: set[str], rng: np.random.Generator, progress: bool,
                ) -> tuple[list[dict[str, str]], dict[str, list[tuple[NDArray[np.uint8], str]]]]:
    rows: list[dict[str, str]] = []
    sheet: dict[str, list[tuple[NDArray[np.uint8], str]]] = {}
    for cls, photo, stem in tqdm(items, desc="dataset build", unit="photo", disable=not progress):
        source = _relative(photo, raws)
        crop_rel = f"{cls}/{stem}.png"
        row = {"source": source, "class": cls, "crop": "", "status": "rejected", "reason": "",
               "x": "", "y": "", "side": "", "width": "", "height": ""}
        rows.append(row)
        if rejects & {crop_rel, f"{stem}.png", stem, source}:
            row["reason"] = f"in reject list ({crop_rel})"
            continue
        img = read_image(photo)
        if img is None:
            row["reason"] = "unreadable image"
            continue
        h, w = img.shape[:2]
        row.update(width=str(w), height=str(h))
        if min(h, w) < cfg.min_image_side:
            row["reason"] = f"too small ({w}x{h} px, minimum side {cfg.min_image_side})"
            continue
        square, why = pick_square(img, cfg)
        if square is None:
            row["reason"] = why
            continue
        border = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]])
        pad = int(np.median(border))
        crop = crop_square(img, square, size=cfg.size, pad_value=pad)
        (tmp / cls).mkdir(exist_ok=True)
        (tmp / crop_rel).write_bytes(encode_png(crop))
        if cfg.augment:
            for op, variant in offline_variants(crop, rng=rng).items():
                (tmp / cls / f"{stem}__{op}.png").write_bytes(encode_png(variant))
        row.update(crop=crop_rel, status="kept", x=str(square[0]), y=str(square[1]),
                   side=str(square[2]))
        sheet.setdefault(cls, []).append((crop, stem))
    return rows, sheet


def _relative(photo: Path, raws: Sequence[Path]) -> str:
    for raw in raws:
        if raw in photo.parents:
            rel = photo.relative_to(raw).as_posix()
            return f"{raw.name}/{rel}" if len(raws) > 1 else rel
    return photo.as_posix()


def _write_extras(tmp: Path, rows: list[dict[str, str]],
                  sheet: dict[str, list[tuple[NDArray[np.uint8], str]]], cfg: BuildConfig,
                  raws: Sequence[Path], reject_path: Path, rejects: set[str]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else ["source"])
    writer.writeheader()
    writer.writerows(rows)
    (tmp / MANIFEST).write_text(buf.getvalue(), encoding="utf-8")
    (tmp / "contact_sheet.png").write_bytes(contact_sheet_png(sorted(sheet.items())))
    save_toml(tmp / "build.toml", {"build": to_mapping(cfg),
                                   "sources": {"raw_dirs": [str(r) for r in raws]}})
    text = reject_path.read_text(encoding="utf-8") if rejects else _REJECT_HEADER
    (tmp / REJECT_FILE).write_text(text, encoding="utf-8")


def _swap(tmp: Path, out: Path) -> None:
    """Replace ``out`` by ``tmp`` (the old build is removed only once the new one is in place)."""
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{tmp.name[-8:]}")
        out.rename(old)
    tmp.rename(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
