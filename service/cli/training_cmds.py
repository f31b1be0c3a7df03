"""``rgbd-detect dataset build``, ``train``, ``evaluate`` and ``export``.

Handlers import the training code (and torch) when they run, so ``rgbd-detect --help``
and the service never load torch; without the ``train`` extra they end in one line naming
it (:func:`_needs_train_extra`).  Options come from an optional ``--config FILE.toml``
(tables ``[build]``, ``[train]``, ``[train.augment]``) with command-line flags on top.
"""

from __future__ import annotations

import argparse
import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service.cli import capture_cmd
from service.cli.classifier_args import add_min_confidence_flag

__all__ = ["register"]

#: the modules of the ``train`` extra (pyproject.toml)
TRAIN_EXTRA_MODULES = frozenset({"torch", "onnx", "matplotlib"})
INSTALL_TRAIN_EXTRA = "pip install 'rgbd-detect[train]' (or `make test` in a checkout)"

Handler = Callable[[argparse.Namespace], int]


def _needs_train_extra(handler: Handler) -> Handler:
    """``handler`` with a missing module of the train extra turned into one error line."""
    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        try:
            return handler(args)
        except ModuleNotFoundError as err:
            top = (err.name or "").split(".")[0]
            if top not in TRAIN_EXTRA_MODULES:
                raise
            from training.config import MissingExtraError

            raise MissingExtraError(f"{top} is not installed: `{args.command}` needs the train "
                                    f"extra: {INSTALL_TRAIN_EXTRA}") from err
    return run


def _no_crop_hint(report: Any, cfg: Any, reject: Path) -> str:
    """The likely fix when a build kept no crop, from its commonest rejection reason."""
    reason = max(report.reasons.items(), key=lambda kv: kv[1])[0] if report.reasons else ""
    if reason == "no region found" and not cfg.thicken_dark_px:
        return ("line drawings (thin dark outlines on white) lose their strokes to the "
                "segmentation: build again with --thicken-dark-px 2")
    if reason == "no region found":
        return ("the segmentation found no object: try a larger --thicken-dark-px, and check "
                "that the photos show an object that stands out from its background")
    if reason.startswith("no square"):
        return "every object is below the minimum square: lower --min-side-fraction"
    if reason.startswith("too small"):
        return f"the photos are below min_image_side ({cfg.min_image_side} px): use larger ones"
    if reason == "unreadable image":
        return "no photo could be read: give PNG or JPEG files"
    if reason == "in reject list":
        return f"every photo is listed in {reject}: remove lines from it"
    return "see the reasons in manifest.csv"


def _build(args: argparse.Namespace) -> int:
    from training.build import build_dataset
    from training.config import BuildConfig, load_section

    cfg = load_section(BuildConfig, args.config, "build", {
        "size": args.size, "margin_fraction": args.margin_fraction,
        "min_side_fraction": args.min_side_fraction, "thicken_dark_px": args.thicken_dark_px,
        "augment": True if args.augment else None})
    if len(args.dirs) < 2:
        from segmentation.core.errors import ConfigError

        raise ConfigError("give RAW_DIR [RAW_DIR ...] OUT_DIR (at least two folders)")
    *raw, out = args.dirs
    report = build_dataset(raw, out, config=cfg, reject_file=args.reject, seed=args.seed,
                           progress=not args.quiet)
    for d in report.leftovers:
        print(f"dataset build: removed {d}, the work folder of a build that was killed")
    why = ", ".join(f"{k}: {v}" for k, v in sorted(report.reasons.items())) or "none"
    total = report.kept + report.rejected
    print(f"dataset build: kept {report.kept} of {total} photos "
          f"({len(report.classes)} classes); rejected {report.rejected} ({why})"
          + (f"; {report.negatives} negative photos copied to unknown/" if report.negatives else ""))
    if report.kept == 0:
        from training.config import DatasetError

        reject = args.reject or Path(out) / "reject.txt"
        raise DatasetError(f"no crop could be made from {total} photos ({why}); "
                           f"{_no_crop_hint(report, cfg, reject)}")
    print(f"  review {Path(out) / 'contact_sheet.png'}, list bad crops in "
          f"{Path(out) / 'reject.txt'} and build again; details in {Path(out) / 'manifest.csv'}")
    return 0


def _train_config(args: argparse.Namespace) -> Any:
    from training.config import TrainConfig, load_section

    return load_section(TrainConfig, args.config, "train", {
        "arch": args.arch, "epochs": args.epochs, "batch_size": args.batch_size,
        "learning_rate": args.lr, "seed": args.seed, "patience": args.patience,
        "threads": args.threads, "balance": args.balance, "time_budget_s": args.time_budget,
        "augment_preset": args.augment})


@_needs_train_extra
def _train(args: argparse.Namespace) -> int:
    from training.train import train

    cfg = None if args.resume else _train_config(args)
    t0 = time.perf_counter()
    result = train(args.data_dir, args.out, cfg, resume=args.resume, split_file=args.split,
                   progress=not args.quiet, epochs=args.epochs if args.resume else None)
    m = result.metrics
    print(f"train: {m['arch']} held-out accuracy {m['accuracy']:.4f} (n={m['n']}), "
          f"training time {result.train_seconds:.1f} s, wall time {time.perf_counter() - t0:.1f} s, "
          f"augment {m['augment_preset']}; files in {result.run_dir} (MODEL_CARD.md)")
    return 0


@_needs_train_extra
def _evaluate(args: argparse.Namespace) -> int:
    from training.evaluate import evaluate

    m = evaluate(args.model, args.data_dir, args.out, split_file=args.split, subset=args.subset,
                 min_confidence=args.min_confidence, worst=args.worst)
    print(f"evaluate: accuracy {m['accuracy']:.4f}, macro F1 {m['macro_f1']:.4f} on {m['n']} crops; "
          f"unknown at p<{m['predict_percent']:.3f}: {m['unknown_rate']:.1%}, accuracy counting "
          f"unknown as a mistake {m['accuracy_with_rejection']:.4f}"
          + (f"; false accepts {m['false_accept_rate']:.1%} of {m['negatives_n']} negatives "
             "(unknown/)" if "negatives_n" in m else ""))
    for name, row in m["per_class"].items():
        print(f"  {name:20s} precision {row['precision']:.3f}  recall {row['recall']:.3f}  "
              f"f1 {row['f1']:.3f}  support {row['support']}")
    print(f"  report in {args.out}")
    return 0


@_needs_train_extra
def _export(args: argparse.Namespace) -> int:
    from training.checkpoint import export_checkpoint

    out = Path(args.out) if args.out else Path(args.checkpoint).with_name("model.onnx")
    diff = export_checkpoint(args.checkpoint, out)
    print(f"export: {out} ({out.stat().st_size:,} bytes), checker passed, "
          f"parity max abs diff {diff:.2e}")
    return 0


def _add_dataset(sub: Any) -> None:
    p = sub.add_parser("dataset", help="build a crop data folder from raw photos",
                       description="Data folder tools.")
    dsub = p.add_subparsers(dest="dataset_command", metavar="SUBCOMMAND", required=True)
    b = dsub.add_parser(
        "build", help="segment raw photos into square crops (the original procedure)",
        description="Segment each photo (the seed preset's watershed), square the boxes, keep the square "
        "closest to the centre, crop and resize. RAW_DIR holds one folder of photos per class; "
        "several RAW_DIRs are merged (file names prefixed by the folder name). Writes crops, "
        "manifest.csv, contact_sheet.png and reject.txt (listed crops are left out next time).")
    b.add_argument("dirs", nargs="+", metavar="DIR", help="RAW_DIR [RAW_DIR ...] OUT_DIR")
    b.add_argument("--config", type=Path, help="TOML file with a [build] table")
    b.add_argument("--size", type=int, help="side of the saved crops in px (default 160)")
    b.add_argument("--margin-fraction", type=float,
                   help="margin per side as a fraction of the larger photo side (75/1920)")
    b.add_argument("--min-side-fraction", type=float,
                   help="drop squares below this fraction of the smaller photo side (0.1)")
    b.add_argument("--thicken-dark-px", type=int,
                   help="thicken dark strokes before segmenting, for line drawings (0)")
    b.add_argument("--augment", action="store_true",
                   help="also write the five augmented copies of each crop (x6)")
    b.add_argument("--reject", type=Path, help="reject list (default OUT_DIR/reject.txt)")
    b.add_argument("--seed", type=int, default=0, help="random seed of the noise copies (0)")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(handler=_build)
    capture_cmd.register(dsub)
    p.set_defaults(handler=lambda _args: (p.print_help(), 2)[1])


def register(subparsers: Any) -> None:
    """Add the dataset, train, evaluate and export subcommands."""
    _add_dataset(subparsers)
    t = subparsers.add_parser(
        "train", help="train a CNN from scratch and export it to ONNX",
        description="Train on DATA_DIR (one folder of images per class) into RUN_DIR: "
        "config.toml, split.json, history.csv, learning_curve.png, last.pt/best.pt, "
        "model.onnx, metrics.json and the test-set report.")
    t.add_argument("data_dir", type=Path, metavar="DATA_DIR")
    t.add_argument("--out", type=Path, required=True, metavar="RUN_DIR", help="run folder")
    t.add_argument("--arch", choices=["fast", "seed"],
                   help="architecture: fast, or seed (the original network) (fast)")
    t.add_argument("--config", type=Path, help="TOML file with [train] and [train.augment]")
    t.add_argument("--epochs", type=int, help="maximum epochs (60)")
    t.add_argument("--batch-size", type=int, help="batch size (32)")
    t.add_argument("--lr", type=float, help="peak learning rate (arch fast 3e-3, arch seed 5e-4)")
    t.add_argument("--seed", type=int, help="random seed of split, weights and augmentation (0)")
    t.add_argument("--patience", type=int, help="early-stopping patience in epochs (12)")
    t.add_argument("--threads", type=int, help="torch threads (1)")
    t.add_argument("--balance", choices=["weights", "sampler", "none"],
                   help="class imbalance handling (weights)")
    t.add_argument("--augment", choices=["auto", "objects", "symbols", "none"],
                   help="augmentation recipe: objects (flips, rotations, backgrounds), symbols "
                   "(no flips, small rotations), none, or auto: chosen by a short check on the "
                   "validation side (auto)")
    t.add_argument("--time-budget", type=float, help="stop after this many seconds (150)")
    t.add_argument("--split", type=Path, help="use this saved split.json instead of a new one")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in RUN_DIR from last.pt with its saved config "
                   "(--epochs may raise the maximum)")
    t.add_argument("--quiet", action="store_true", help="no progress bars")
    t.set_defaults(handler=_train)

    e = subparsers.add_parser(
        "evaluate", help="score an ONNX model on a data folder",
        description="Accuracy, per-class precision/recall/F1, confusion matrix (PNG, JSON), "
        "the most confident mistakes (worst.png) and predictions.csv, written to --out.")
    e.add_argument("model", type=Path, metavar="MODEL")
    e.add_argument("data_dir", type=Path, metavar="DATA_DIR")
    e.add_argument("--out", type=Path, required=True, metavar="DIR", help="report folder")
    e.add_argument("--split", type=Path, help="score only one side of this split.json")
    e.add_argument("--subset", choices=["train", "val", "test"], default="test",
                   help="side of --split to score (test)")
    add_min_confidence_flag(e, help="confidence (0 to 1) below which a crop is 'unknown' "
                            "(default: the model's calibrated threshold, 0.4 for a model "
                            "without one)")
    e.add_argument("--worst", type=int, default=24, help="mistakes on the contact sheet (24)")
    e.set_defaults(handler=_evaluate)

    x = subparsers.add_parser(
        "export", help="export a training checkpoint to ONNX",
        description="Export CHECKPOINT (best.pt or last.pt) to ONNX with its metadata, after "
        "onnx.checker and a torch-vs-onnxruntime parity check; nothing is written on failure.")
    x.add_argument("checkpoint", type=Path, metavar="CHECKPOINT")
    x.add_argument("--out", type=Path, help="ONNX path (default: model.onnx beside CHECKPOINT)")
    x.set_defaults(handler=_export)
