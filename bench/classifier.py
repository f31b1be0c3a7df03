"""Classifier benchmark: fast vs seed architecture, in one run.

Prints, for both architectures: parameters, ONNX size, per-crop latency at batch 1 and 16
under onnxruntime and under torch eager; then the epoch time of each architecture at its
own input size on a generated 3-class x 1800-image set (made from the shipped fruit photos
by the training augmentation: random backgrounds, zoom, rotation, colour), and the held-out
accuracy each reaches on that set within the same training budget (early stopping,
at most ``--epochs`` epochs or ``--budget`` seconds: the issue's "trained in minutes").

Then, with the defaults a user gets (``rgbd-detect train DATA --out RUN`` and ``rgbd-detect
evaluate RUN/model.onnx TEST``, augmentation ``auto``), the wall time and held-out accuracy
on three small real sets, each split 75/25 stratified with seed 0 into a training folder
and a test folder: scikit-learn's ``load_digits`` (1,797 8x8 digits, dark on white, upscaled
to 32x32), the fruit outline drawings (``dataset build --thicken-dark-px 2``) and
scikit-image's ``lfw_subset`` (100 faces + 100 non-faces, 25x25, upscaled to 32x32).  A set
whose package is missing is skipped with a note.

    python -m bench.classifier [--epochs 40] [--budget 180] [--threads 1] [--skip-training]
                               [--skip-archs] [--sets digits,outlines,faces]

``--path`` instead times the service's classifier path on the labelled real frames
(``tests/segmentation/real_scenes.py``), each segmented once by ``service.pipeline.Pipeline``:
the path before issue 17 (full-size crops, each resized and normalised on its own) against
the current one (crops cut at the input side into one batch, normalised at once, one
onnxruntime call), in ms per frame and per crop with their ratio, and the network alone; then
two threads running the whole pipeline back to back on those frames (the service's two
workers, saturated), with onnxruntime on 1 and on 2 intra-op threads:

    python -m bench.classifier --path [--rounds 30]

(run from the repository root).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

# run as a script, bench/ comes first on sys.path and bench/segmentation.py would shadow the
# ``segmentation`` package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import cv2
import numpy as np
import onnxruntime as ort
import torch

from models.archs import ARCH_SPECS, Arch
from models.export import export_onnx
from models.metadata import ModelMetadata
from models.nets import build, count_parameters
from segmentation.regions import crop_square
from service.cli import main as cli
from training.augment import augment
from training.build import build_dataset, pick_square
from training.config import AugmentConfig, BuildConfig, TrainConfig
from training.data import list_class_images, read_image
from training.splits import Split, save_split
from training.train import train

PHOTO_ROOT = Path(__file__).resolve().parents[1] / "segmentation" / "synthetic" / "photos" \
    / "fruits360_subset"
BENCH_CLASSES = ("apple_red_1", "lemon", "orange")
SET_SIZE = 1800
SETS = ("digits", "outlines", "faces")
#: the held-out accuracy each set must reach with the defaults (issue 15), and the wall time
SET_GOALS = {"digits": 0.97, "outlines": 0.95, "faces": 0.95}
SET_TIME_GOAL_S = 180.0
SPLIT_SEED = 0


def _meta(arch: Arch, n: int) -> ModelMetadata:
    s = ARCH_SPECS[arch]
    return ModelMetadata(arch=arch.value, class_names=tuple(f"c{i}" for i in range(n)),
                         input_size=s.input_size, channel_order=s.channel_order,
                         mean=s.mean, std=s.std)


def _time(fn: Callable[[], object], *, repeat: int, min_s: float = 0.5) -> float:
    """Median seconds of one call of ``fn`` (called at least ``repeat`` times and ``min_s``)."""
    for _ in range(3):
        fn()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < repeat or time.perf_counter() - start < min_s:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _ort_call(sess: ort.InferenceSession, x: np.ndarray) -> object:
    return sess.run(None, {"input": x})


@torch.no_grad()
def _torch_call(net: torch.nn.Module, x: torch.Tensor) -> object:
    return net(x)


def latency(threads: int, tmp: Path) -> dict[Arch, dict[str, float]]:
    torch.set_num_threads(threads)
    out: dict[Arch, dict[str, float]] = {}
    for arch in (Arch.FAST, Arch.SEED):
        torch.manual_seed(0)
        net = build(arch, len(BENCH_CLASSES)).eval()
        path = tmp / f"{arch.value}.onnx"
        export_onnx(net, _meta(arch, len(BENCH_CLASSES)), path)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads, opts.inter_op_num_threads = threads, 1
        sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        s = ARCH_SPECS[arch].input_size
        row: dict[str, float] = {"params": count_parameters(net),
                                 "onnx_mb": path.stat().st_size / 1e6}
        for bs in (1, 16):
            x = np.random.default_rng(bs).normal(size=(bs, 3, s, s)).astype(np.float32)
            rep = 30 if arch is Arch.FAST else 8
            row[f"ort_b{bs}"] = _time(partial(_ort_call, sess, x), repeat=rep) / bs
            row[f"torch_b{bs}"] = _time(partial(_torch_call, net, torch.from_numpy(x)),
                                        repeat=rep) / bs
        out[arch] = row
    return out


def generate(root: Path, *, seed: int = 0) -> Split:
    """Write the 3-class x 1800-image set (600 per class) to ``root``; its split by photo."""
    rng = np.random.default_rng(seed)
    build_cfg = BuildConfig(thicken_dark_px=2)
    aug = AugmentConfig(background_prob=0.3)  # as the shipped model's training
    photos = list_class_images(PHOTO_ROOT / "Training")
    photos_val = list_class_images(PHOTO_ROOT / "Validation")
    sides: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    per_class = SET_SIZE // len(BENCH_CLASSES)
    for cls in BENCH_CLASSES:
        files = photos[cls] + photos_val[cls]
        order = rng.permutation(len(files))
        n_test = n_val = round(0.2 * len(files))
        side_of = {int(j): ("test" if k < n_test else "val" if k < n_test + n_val else "train")
                   for k, j in enumerate(order)}
        crops = []
        for f in files:
            img = read_image(f)
            if img is None:
                raise SystemExit(f"bench: cannot read {f}")
            square, why = pick_square(img, build_cfg)
            if square is None:
                raise SystemExit(f"bench: {f}: {why}")
            crops.append(crop_square(img, square, size=160, pad_value=255))
        (root / cls).mkdir(parents=True)
        for k in range(per_class):
            j = k % len(files)
            name = f"{cls}/{Path(files[j]).parent.parent.name[0]}{Path(files[j]).stem}_g{k}.png"
            cv2.imwrite(str(root / name), augment(crops[j], aug, rng))
            sides[side_of[j]].append(name)
    return Split(classes=BENCH_CLASSES, train=tuple(sides["train"]), val=tuple(sides["val"]),
                 test=tuple(sides["test"]), seed=seed, val_fraction=0.2, test_fraction=0.2)


def training_bench(epochs: int, budget_s: float, threads: int,
                   tmp: Path) -> dict[Arch, dict[str, float]]:
    data = tmp / "bench_set"
    split = generate(data)
    save_split(split, tmp / "split.json")
    print(f"\ngenerated set: {SET_SIZE} images, classes {', '.join(BENCH_CLASSES)}; split by photo: "
          f"{len(split.train)} train / {len(split.val)} val / {len(split.test)} test")
    out: dict[Arch, dict[str, float]] = {}
    for arch in (Arch.FAST, Arch.SEED):
        cfg = TrainConfig(arch=arch, epochs=epochs, patience=5, offline_augment=False,
                          threads=threads, time_budget_s=budget_s)
        res = train(data, tmp / f"run_{arch.value}", cfg, split_file=tmp / "split.json",
                    progress=False)
        rows = list(csv.DictReader((tmp / f"run_{arch.value}" / "history.csv").open()))
        epoch_s = float(np.median([float(r["epoch_s"]) for r in rows]))
        out[arch] = {"epoch_s": epoch_s, "epoch_1800_s": epoch_s * SET_SIZE / len(split.train),
                     "accuracy": float(res.metrics["accuracy"]), "n_test": res.metrics["n"],
                     "epochs_run": res.epochs_run, "best_epoch": res.best_epoch,
                     "train_s": res.train_seconds}
    return out


def _write_split(images: np.ndarray, labels: np.ndarray, names: tuple[str, ...], root: Path, *,
                 side: int, seed: int = SPLIT_SEED) -> tuple[Path, Path]:
    """Gray images (float, 0 = paper ... 1 = ink, or uint8) split 75/25 stratified into
    ``root/train`` and ``root/test`` class folders of ``side`` x ``side`` PNGs."""
    from sklearn.model_selection import train_test_split

    idx = np.arange(len(labels))
    tr, te = train_test_split(idx, test_size=0.25, stratify=labels, random_state=seed)
    for part, ids in (("train", tr), ("test", te)):
        for i in ids:
            img = np.asarray(images[i])
            if img.dtype != np.uint8:
                img = np.clip(255.0 - img * 255.0, 0, 255).astype(np.uint8)
            img = cv2.resize(img, (side, side), interpolation=cv2.INTER_LINEAR)
            folder = root / part / names[int(labels[i])]
            folder.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / f"{names[int(labels[i])]}_{i:04d}.png"), img)
    return root / "train", root / "test"


def write_digits(root: Path, *, side: int = 32, seed: int = SPLIT_SEED) -> tuple[Path, Path]:
    """scikit-learn's ``load_digits`` as dark digits on white, 75/25 stratified (``seed``)."""
    from sklearn.datasets import load_digits

    d = load_digits()
    return _write_split(d.images / 16.0, d.target, tuple(str(k) for k in range(10)), root,
                        side=side, seed=seed)


def write_faces(root: Path, *, side: int = 32) -> tuple[Path, Path]:
    """scikit-image's ``lfw_subset``: 100 faces then 100 non-faces, 75/25 stratified."""
    from skimage.data import lfw_subset

    faces = lfw_subset()  # (200, 25, 25) float in [0, 1], bright = light
    labels = np.repeat([0, 1], 100)
    return _write_split(1.0 - faces, labels, ("face", "non_face"), root, side=side)


def write_outlines(root: Path) -> tuple[Path, Path]:
    """The fruit outline drawings built into crops (``--thicken-dark-px 2``), then split
    75/25 per class by photo (seeded) into ``root/train`` and ``root/test``."""
    crops = root / "crops"
    build_dataset([PHOTO_ROOT / "Training", PHOTO_ROOT / "Validation"], crops,
                  config=BuildConfig(thicken_dark_px=2), progress=False)
    rng = np.random.default_rng(SPLIT_SEED)
    for cls in sorted(p.name for p in crops.iterdir() if p.is_dir()):
        files = sorted((crops / cls).glob("*.png"))
        order = rng.permutation(len(files))
        n_test = round(0.25 * len(files))
        for k, j in enumerate(order):
            dest = root / ("test" if k < n_test else "train") / cls
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copy2(files[j], dest / files[j].name)
    return root / "train", root / "test"


@dataclass(frozen=True, slots=True)
class SetResult:
    name: str
    n_train: int
    n_test: int
    accuracy: float
    wall_s: float
    train_s: float
    epochs: int
    preset: str
    check: dict[str, float]
    accuracy_with_rejection: float = float("nan")
    """Counting an ``unknown`` answer (below the model's calibrated threshold) as a mistake."""
    threshold: float = float("nan")


def default_recipe(name: str, tmp: Path) -> SetResult | None:
    """Train and evaluate one set with the defaults (the CLI, as a user runs it)."""
    writer = {"digits": write_digits, "outlines": write_outlines, "faces": write_faces}[name]
    try:
        train_dir, test_dir = writer(tmp / name)
    except ModuleNotFoundError as err:
        print(f"{name}: skipped ({err.name} is not installed: pip install "
              f"{'scikit-image' if err.name == 'skimage' else 'scikit-learn'})")
        return None
    run, report = tmp / f"{name}_run", tmp / f"{name}_eval"
    t0 = time.perf_counter()
    if cli(["train", str(train_dir), "--out", str(run), "--quiet"]) != 0:
        raise SystemExit(f"bench: training on {name} failed")
    if cli(["evaluate", str(run / "model.onnx"), str(test_dir), "--out", str(report)]) != 0:
        raise SystemExit(f"bench: evaluating {name} failed")
    wall = time.perf_counter() - t0
    trained = json.loads((run / "metrics.json").read_text())
    held = json.loads((report / "metrics.json").read_text())
    return SetResult(name, sum(1 for _ in train_dir.rglob("*.png")), held["n"], held["accuracy"],
                     wall, trained["train_seconds"], trained["epochs_run"],
                     trained["augment_preset"], trained["augment_choice"].get("evidence", {}),
                     held.get("accuracy_with_rejection", float("nan")),
                     held.get("predict_percent", float("nan")))


def sets_bench(names: list[str], tmp: Path) -> list[SetResult]:
    rows = [r for n in names if (r := default_recipe(n, tmp)) is not None]
    print("\nthe defaults (`train DATA --out RUN`, then `evaluate RUN/model.onnx TEST`), each set "
          f"split 75/25 stratified, seed {SPLIT_SEED}")
    print(f"{'set':9s} {'train':>6s} {'test':>5s} {'preset':>8s} {'check up/mir/ud':>16s} "
          f"{'epochs':>6s} {'train s':>8s} {'wall s':>7s} {'held-out acc':>13s} {'goal':>8s} "
          f"{'w/ unknown':>10s} {'threshold':>9s}")
    for r in rows:
        ev = r.check
        check = (f"{ev['val_upright']:.2f}/{ev['val_mirrored']:.2f}/{ev['val_upside_down']:.2f}"
                 if ev else "-")
        ok = r.accuracy >= SET_GOALS[r.name] and r.wall_s <= SET_TIME_GOAL_S
        print(f"{r.name:9s} {r.n_train:6d} {r.n_test:5d} {r.preset:>8s} {check:>16s} "
              f"{r.epochs:6d} {r.train_s:8.1f} {r.wall_s:7.1f} {r.accuracy:13.4f} "
              f"{'met' if ok else 'NOT met':>8s} {r.accuracy_with_rejection:10.4f} "
              f"{r.threshold:9.3f}")
    print(f"goals: held-out accuracy >= {', '.join(f'{k} {v}' for k, v in SET_GOALS.items())}; "
          f"train + evaluate within {SET_TIME_GOAL_S:.0f} s ('w/ unknown': the same accuracy "
          "counting a crop the open-set model rejects as a mistake)")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=1, help="threads for torch and onnxruntime")
    ap.add_argument("--epochs", type=int, default=40, help="maximum epochs per architecture")
    ap.add_argument("--budget", type=float, default=180.0,
                    help="training time budget per architecture in s (the 3-minute goal)")
    ap.add_argument("--skip-training", action="store_true", help="latency only")
    ap.add_argument("--skip-archs", action="store_true",
                    help="no fast-vs-seed training on the generated set")
    ap.add_argument("--sets", default=",".join(SETS),
                    help=f"sets trained with the defaults, comma-separated ({','.join(SETS)}; "
                    "'' for none)")
    ap.add_argument("--path", action="store_true",
                    help="only the service's classifier path on real frames, before vs after")
    ap.add_argument("--rounds", type=int, default=30, help="--path: timed calls per figure")
    args = ap.parse_args()
    if args.path:
        from bench.classifier_path import path_bench

        path_bench(args.rounds)
        return
    names = [n for n in args.sets.split(",") if n]
    if bad := [n for n in names if n not in SETS]:
        ap.error(f"--sets: unknown set(s) {bad}; accepted: {', '.join(SETS)}")
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory(prefix="rgbd-bench-") as t:
        tmp = Path(t)
        lat = latency(args.threads, tmp)
        print(f"latency per crop, {args.threads} thread(s), median (ms)")
        print(f"{'arch':6s} {'input':>5s} {'params':>11s} {'onnx MB':>8s} {'ort b1':>8s} "
              f"{'ort b16':>8s} {'torch b1':>9s} {'torch b16':>9s}")
        for arch, r in lat.items():
            print(f"{arch.value:6s} {ARCH_SPECS[arch].input_size:5d} {int(r['params']):11,d} "
                  f"{r['onnx_mb']:8.2f} {r['ort_b1'] * 1e3:8.3f} {r['ort_b16'] * 1e3:8.3f} "
                  f"{r['torch_b1'] * 1e3:9.3f} {r['torch_b16'] * 1e3:9.3f}")
        f, s = lat[Arch.FAST], lat[Arch.SEED]
        print(f"speed-up fast vs seed per crop: onnxruntime b1 {s['ort_b1'] / f['ort_b1']:.1f}x, "
              f"b16 {s['ort_b16'] / f['ort_b16']:.1f}x; torch b1 "
              f"{s['torch_b1'] / f['torch_b1']:.1f}x, b16 {s['torch_b16'] / f['torch_b16']:.1f}x")
        if args.skip_training:
            return
        if names:
            sets_bench(names, tmp)
        if args.skip_archs:
            return
        tr = training_bench(args.epochs, args.budget, args.threads, tmp)
        print(f"\ntraining on the generated set, same split, each arch: early stopping "
              f"(patience 5), at most {args.epochs} epochs or {args.budget:.0f} s")
        print(f"{'arch':6s} {'input':>5s} {'epoch s':>8s} {'per 1800':>9s} {'epochs':>7s} "
              f"{'best':>5s} {'train s':>8s} {'held-out acc':>13s}")
        for arch, r in tr.items():
            print(f"{arch.value:6s} {ARCH_SPECS[arch].input_size:5d} {r['epoch_s']:8.1f} "
                  f"{r['epoch_1800_s']:9.1f} {int(r['epochs_run']):7d} {int(r['best_epoch']):5d} "
                  f"{r['train_s']:8.1f} {r['accuracy']:9.4f} (n={int(r['n_test'])})")
        ok = (s["ort_b16"] / f["ort_b16"] >= 5 and s["ort_b1"] / f["ort_b1"] >= 5
              and tr[Arch.FAST]["accuracy"] >= tr[Arch.SEED]["accuracy"])
        print(f"goal (fast >= 5x faster per crop, at equal or better accuracy in the same "
              f"training budget): "
              f"{'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
