"""Classifier benchmark: fast vs seed architecture, in one run.

Prints, for both architectures: parameters, ONNX size, per-crop latency at batch 1 and 16
under onnxruntime and under torch eager; then the epoch time of each architecture at its
own input size on a generated 3-class x 1800-image set (made from the shipped fruit photos
by the training augmentation: random backgrounds, zoom, rotation, colour), and the held-out
accuracy each reaches on that set within the same training budget (early stopping,
at most ``--epochs`` epochs or ``--budget`` seconds: the issue's "trained in minutes").

    python -m bench.classifier [--epochs 40] [--budget 180] [--threads 1] [--skip-training]

(run from the repository root).
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from collections.abc import Callable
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
from training.augment import augment
from training.build import pick_square
from training.config import AugmentConfig, BuildConfig, TrainConfig
from training.data import list_class_images, read_image
from training.splits import Split, save_split
from training.train import train

PHOTO_ROOT = Path(__file__).resolve().parents[1] / "segmentation" / "synthetic" / "photos" \
    / "fruits360_subset"
BENCH_CLASSES = ("apple_red_1", "lemon", "orange")
SET_SIZE = 1800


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=1, help="threads for torch and onnxruntime")
    ap.add_argument("--epochs", type=int, default=40, help="maximum epochs per architecture")
    ap.add_argument("--budget", type=float, default=180.0,
                    help="training time budget per architecture in s (the 3-minute goal)")
    ap.add_argument("--skip-training", action="store_true", help="latency only")
    args = ap.parse_args()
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
