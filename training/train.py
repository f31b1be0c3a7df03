"""``train``: fit a CNN from scratch on a data folder, on CPU, reproducibly from a seed.

Per epoch: a shuffled (or class-balanced) pass over the augmented training crops with a
tqdm bar showing loss and accuracy, then validation.  The learning rate warms up
linearly and decays by cosine; training stops after ``patience`` epochs without
improvement (or at the time budget).  ``last.pt`` and ``best.pt`` are written atomically
every epoch (``resume=True`` continues from ``last.pt``), with ``history.csv`` and
``learning_curve.png``.  At the end the best weights are scored on the held-out test
side, exported to ``model.onnx`` (checked, parity-tested) and evaluated again by
onnxruntime into ``metrics.json``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.nn import functional as F  # noqa: N812
from tqdm import tqdm

from models.nets import ClassifierNet, build, count_parameters
from segmentation.core.settings import (
    atomic_write_bytes,
    atomic_write_text,
    make_dirs,
    save_toml,
    to_mapping,
)
from training.autoaugment import AugmentChoice, resolve_augment
from training.calibrate import calibrate, score_open_set
from training.checkpoint import (
    export_checkpoint,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from training.config import AugmentPreset, DatasetError, TrainConfig
from training.evaluate import evaluate, write_json
from training.metrics import classification_metrics
from training.modelcard import write_model_card
from training.reports import learning_curve_png
from training.splits import save_split, split_from_dict
from training.trainset import TrainData, class_weights, prepare

__all__ = ["TrainResult", "train"]

_HISTORY_FIELDS = ("epoch", "train_loss", "train_accuracy", "val_loss", "val_accuracy", "lr",
                   "epoch_s")


@dataclass(frozen=True, slots=True)
class TrainResult:
    """Where the run left its files and what it scored."""

    run_dir: Path
    model_path: Path
    metrics: dict[str, Any]
    train_seconds: float
    epochs_run: int
    best_epoch: int


def _schedule(cfg: TrainConfig, steps_per_epoch: int) -> Any:
    warm = max(1, round(cfg.warmup_epochs * steps_per_epoch)) if cfg.warmup_epochs else 0
    total = max(cfg.epochs * steps_per_epoch, warm + 1)

    def factor(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        if cfg.schedule == "constant":
            return 1.0
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - warm) / (total - warm))))
    return factor


def _order(data: TrainData, cfg: TrainConfig, rng: np.random.Generator) -> np.ndarray:
    pool = data.epoch_pool(cfg, rng)
    if cfg.balance != "sampler":
        return rng.permutation(pool)
    labels = data.train_labels[pool]
    w = class_weights(labels, data.num_outputs)[labels].astype(np.float64)
    return rng.choice(pool, size=len(pool), replace=True, p=w / w.sum())


@torch.no_grad()
def _predict(model: ClassifierNet, x: np.ndarray) -> torch.Tensor:
    model.eval()
    outs = [model.logits(torch.from_numpy(x[i:i + 128])) for i in range(0, len(x), 128)]
    return torch.cat(outs) if outs else torch.zeros(0, model.num_classes)


def _held_out(model: ClassifierNet, x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Class-balanced loss and accuracy (mean recall) on a held-out side: every class, and the
    negatives (``unknown``), counts alike however many crops it has; on a balanced side these
    are the plain loss and accuracy."""
    if len(x) == 0:
        return float("nan"), float("nan")
    logits = _predict(model, x)
    target = torch.from_numpy(y)
    weights = torch.from_numpy(class_weights(y, model.num_classes))
    loss = float(F.cross_entropy(logits, target, weight=weights))
    hit = (logits.argmax(1) == target).numpy()
    recalls = [hit[y == k].mean() for k in np.unique(y)]
    return loss, float(np.mean(recalls))


def _improved(cfg: TrainConfig, row: dict[str, float], best: float | None) -> bool:
    if best is None:
        return True
    if cfg.monitor == "val_loss":
        return row["val_loss"] < best - cfg.min_delta
    return row["val_accuracy"] > best + cfg.min_delta


def _write_history(run_dir: Path, history: list[dict[str, float]], title: str) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(_HISTORY_FIELDS), extrasaction="ignore")
    writer.writeheader()
    writer.writerows(history)
    atomic_write_text(run_dir / "history.csv", buf.getvalue())
    atomic_write_bytes(run_dir / "learning_curve.png", learning_curve_png(history, title=title))


def _check_run_dir(run_dir: Path, resume: bool) -> None:
    if resume and not (run_dir / "last.pt").is_file():
        raise DatasetError(f"run folder {run_dir}: nothing to resume (no last.pt)")
    if not resume and (run_dir / "last.pt").exists():
        raise DatasetError(f"run folder {run_dir} already holds a run; pass --resume to "
                           "continue it or choose a new folder")


@dataclass(frozen=True, slots=True)
class _Run:
    """What an epoch works with: the run's folder, data and configuration, the model and its
    optimizer and schedule, and what every checkpoint holds (``base``)."""

    dir: Path
    data_dir: str | Path
    cfg: TrainConfig
    data: TrainData
    choice: AugmentChoice
    model: ClassifierNet
    opt: torch.optim.AdamW
    sched: torch.optim.lr_scheduler.LambdaLR
    steps: int
    """Batches per epoch."""
    weights: torch.Tensor | None
    """The loss's class weights (``balance = "weights"``), else None."""
    base: dict[str, Any]
    progress: bool


@dataclass(frozen=True, slots=True)
class _Progress:
    """Where the run stands after ``epoch`` epochs (0: none yet)."""

    history: list[dict[str, float]]
    best_score: float | None
    best_epoch: int
    bad: int
    """Epochs since the last improvement."""
    epoch: int
    elapsed: float


def train(data_dir: str | Path, run_dir: str | Path, cfg: TrainConfig | None = None, *,
          resume: bool = False, split_file: str | Path | None = None,
          progress: bool = True, epochs: int | None = None) -> TrainResult:
    """Train on ``data_dir`` into ``run_dir``; see the module docstring for the files.

    With ``resume``, the run continues from ``last.pt`` with its saved configuration and
    split (``cfg`` is ignored); ``epochs`` may raise its maximum number of epochs.
    """
    run_path = Path(run_dir)
    _check_run_dir(run_path, resume)
    state: dict[str, Any] | None = load_checkpoint(run_path / "last.pt") if resume else None
    run = _setup(data_dir, run_path, cfg, state, split_file, progress, epochs)
    if state is None:
        done = _Progress([], None, 0, 0, 0, run.choice.evidence.get("seconds", 0.0))
    else:
        done = _resumed(run, state)
    _describe(run)
    t_start = time.perf_counter() - done.elapsed
    for epoch in range(done.epoch + 1, run.cfg.epochs + 1):
        t0 = time.perf_counter()
        train_loss, train_acc = _fit_epoch(run, epoch)
        val_loss, val_acc = _held_out(run.model, run.data.val_x, run.data.val_y)
        row = {"epoch": epoch, "train_loss": train_loss, "train_accuracy": train_acc,
               "val_loss": val_loss, "val_accuracy": val_acc,
               "lr": float(run.opt.param_groups[0]["lr"]), "epoch_s": time.perf_counter() - t0}
        better = _improved(run.cfg, row, done.best_score)
        done = _checkpoint(run, done, epoch, row, better, t_start)
        tqdm.write(f"epoch {epoch:3d}  loss {row['train_loss']:.4f}  acc {row['train_accuracy']:.3f}"
                   f"  val_loss {val_loss:.4f}  val_acc {val_acc:.3f}  lr {row['lr']:.2e}"
                   f"  {row['epoch_s']:.1f} s{'  *' if better else ''}")
        if _stopped(run.cfg, done):
            break
    return _finish(run_path, run.data, run.cfg, data_dir, done.elapsed, len(done.history),
                   done.best_epoch, run.choice)


def _setup(data_dir: str | Path, run: Path, cfg: TrainConfig | None, state: dict[str, Any] | None,
           split_file: str | Path | None, progress: bool, epochs: int | None) -> _Run:
    """The run's configuration (a resumed run's own), data and augmentation choice, its
    ``config.toml`` and ``split.json``, and a new model, optimizer and schedule."""
    if state is not None:
        from segmentation.core.settings import from_mapping

        cfg = from_mapping(TrainConfig, state["config"])
        if cfg.augment_preset is AugmentPreset.AUTO:  # a checkpoint from before the presets
            cfg = dataclasses.replace(cfg, augment_preset=AugmentPreset.OBJECTS)
        if epochs is not None:
            cfg = dataclasses.replace(cfg, epochs=epochs)
        seed_split = split_from_dict(state["split"], source=f"checkpoint {run / 'last.pt'}")
    else:
        cfg = cfg or TrainConfig()
        seed_split = None
    torch.set_num_threads(cfg.threads)
    cv2.setNumThreads(1)
    data = prepare(data_dir, cfg, split_file=split_file, seed_split=seed_split)
    if state is not None and state["fingerprint"] != data.fingerprint:
        raise DatasetError(f"data folder {data_dir} changed since the run in {run} started "
                           "(fingerprint differs); start a new run")
    if state is not None:
        choice = AugmentChoice.from_dict(state.get("augment_choice") or AugmentChoice(
            cfg.augment_preset, cfg.augment_preset, "resumed run").to_dict())
    else:
        cfg, data, choice = resolve_augment(data, cfg, progress=progress)
    tqdm.write(choice.summary())
    make_dirs(run)
    config_map = to_mapping(cfg)
    save_toml(run / "config.toml", {"train": config_map, "data": {
        "dir": str(data_dir), "fingerprint": data.fingerprint, "classes": list(data.classes)},
        "augment_choice": choice.to_dict()})
    save_split(data.split, run / "split.json")

    torch.manual_seed(cfg.seed)
    model = build(cfg.arch, data.num_outputs)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = max(1, len(data.epoch_labels(cfg)) // cfg.batch_size)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _schedule(cfg, steps))
    weights = (torch.from_numpy(class_weights(data.epoch_labels(cfg), data.num_outputs))
               if cfg.balance == "weights" else None)
    base = {"arch": cfg.arch.value, "classes": list(data.classes), "config": config_map,
            "fingerprint": data.fingerprint, "split": data.split.to_dict(),
            "unknown_output": data.open_set,
            "augment_choice": choice.to_dict()}
    return _Run(run, data_dir, cfg, data, choice, model, opt, sched, steps, weights, base, progress)


def _resumed(run: _Run, state: dict[str, Any]) -> _Progress:
    """Load the checkpoint's model, optimizer and schedule into ``run``; its progress."""
    run.model.load_state_dict(state["model"])
    run.opt.load_state_dict(state["optimizer"])
    run.sched.load_state_dict(state["scheduler"])
    return _Progress(list(state["history"]), state["best_score"], state["best_epoch"],
                     state["bad_epochs"], state["epoch"], state["elapsed_s"])


def _describe(run: _Run) -> None:
    """The run's line: the net, the crops (and negatives) it trains on, the sides, the classes."""
    cfg, data = run.cfg, run.data
    n_known = int((data.train_labels < len(data.classes)).sum())
    negatives = (f", {len(data.train_images) - n_known} negatives ({data.negatives_per_epoch(cfg)}"
                 " drawn per epoch)" if data.open_set else "")
    tqdm.write(f"train: {cfg.arch.value} ({count_parameters(run.model):,} parameters), "
               f"{n_known} training crops"
               f"{' (x6 offline)' if any(data.train_ops) else ''}{negatives} + on-the-fly "
               f"augmentation, {len(data.val_y)} val, {len(data.test_y)} test, classes "
               f"{', '.join(data.classes)}")


def _fit_epoch(run: _Run, epoch: int) -> tuple[float, float]:
    """One pass over the epoch's augmented training crops (seeded by the epoch): its mean loss
    and accuracy."""
    cfg, data, model = run.cfg, run.data, run.model
    rng = np.random.default_rng([cfg.seed, epoch])
    torch.manual_seed(cfg.seed * 100_003 + epoch)
    order = _order(data, cfg, rng)
    model.train()
    tot_loss, tot_ok, seen = 0.0, 0, 0
    bar = tqdm(range(run.steps), desc=f"epoch {epoch}/{cfg.epochs}", unit="batch",
               leave=False, disable=not run.progress)

    def make(b: int) -> tuple[np.ndarray, np.ndarray]:
        return data.batch(order[b * cfg.batch_size:(b + 1) * cfg.batch_size], cfg, rng)

    # one worker thread augments the next batch while torch computes this one (OpenCV
    # and numpy release the GIL); batches are made in order, so the RNG stream is fixed
    pool = ThreadPoolExecutor(max_workers=1)
    pending = pool.submit(make, 0)
    for b in bar:
        x, y = pending.result()
        if b + 1 < run.steps:
            pending = pool.submit(make, b + 1)
        xt, yt = torch.from_numpy(x), torch.from_numpy(y)
        logits = model.logits(xt)
        loss = F.cross_entropy(logits, yt, weight=run.weights,
                               label_smoothing=cfg.label_smoothing)
        run.opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        run.opt.step()
        run.sched.step()
        tot_loss += float(loss.detach()) * len(y)
        tot_ok += int((logits.argmax(1) == yt).sum())
        seen += len(y)
        bar.set_postfix(loss=f"{tot_loss / seen:.3f}", acc=f"{tot_ok / seen:.3f}")
    bar.close()
    pool.shutdown()
    return tot_loss / seen, tot_ok / seen


def _checkpoint(run: _Run, done: _Progress, epoch: int, row: dict[str, float], better: bool,
                t_start: float) -> _Progress:
    """Record ``epoch`` (its history ``row``; ``better``: it improved the monitored score):
    ``best.pt`` when it improved, ``last.pt`` (all a resume needs), ``history.csv`` and the
    learning curve; the progress after it."""
    cfg = run.cfg
    history = [*done.history, row]
    best_score, best_epoch, bad = done.best_score, done.best_epoch, done.bad + 1
    if better:
        best_score = row["val_loss"] if cfg.monitor == "val_loss" else row["val_accuracy"]
        best_epoch, bad = epoch, 0
        save_checkpoint(run.dir / "best.pt", {**run.base, "model": run.model.state_dict(),
                                              "epoch": epoch, "val_metrics": dict(row)})
    elapsed = time.perf_counter() - t_start
    save_checkpoint(run.dir / "last.pt", {
        **run.base, "model": run.model.state_dict(), "optimizer": run.opt.state_dict(),
        "scheduler": run.sched.state_dict(), "history": history, "best_score": best_score,
        "best_epoch": best_epoch, "bad_epochs": bad, "epoch": epoch, "elapsed_s": elapsed})
    _write_history(run.dir, history, f"{cfg.arch.value} on {Path(run.data_dir).name}")
    return _Progress(history, best_score, best_epoch, bad, epoch, elapsed)


def _stopped(cfg: TrainConfig, done: _Progress) -> bool:
    """Whether to stop early: ``patience`` epochs without improvement, or the time budget."""
    if done.bad >= cfg.patience:
        tqdm.write(f"early stop: no {cfg.monitor} improvement for {done.bad} epochs")
        return True
    if cfg.time_budget_s and done.elapsed >= cfg.time_budget_s:
        tqdm.write(f"time budget of {cfg.time_budget_s:.0f} s reached")
        return True
    return False


def _finish(run: Path, data: TrainData, cfg: TrainConfig, data_dir: str | Path, elapsed: float,
            epochs_run: int, best_epoch: int, choice: AugmentChoice) -> TrainResult:
    best = load_checkpoint(run / "best.pt")
    model = model_from_checkpoint(best)
    c = len(data.classes)
    x, y, side = ((data.test_x, data.test_y, "test") if len(data.test_y)
                  else (data.val_x, data.val_y, "val"))
    x, y = x[y < c], y[y < c]  # known crops (the validation side holds negatives too)
    pred = _predict(model, x)[:, :c].argmax(1).numpy().astype(np.int64)
    held = classification_metrics(y, pred, data.classes)
    held["side"] = side
    calibration = calibrate(model, data, cfg) if data.open_set else None
    save_checkpoint(run / "best.pt", {**best, "test_metrics": held, "open_set": calibration})
    parity = export_checkpoint(run / "best.pt", run / "model.onnx")
    metrics = evaluate(run / "model.onnx", data_dir, run, split_file=run / "split.json",
                       subset=side, threads=cfg.threads)  # type: ignore[arg-type]
    if calibration is not None:
        metrics["open_set"] = {**score_open_set(run / "model.onnx", data, run, threads=cfg.threads),
                               "temperature": calibration["temperature"],
                               "target_false_accept_rate": calibration["false_accept_rate"],
                               "val": calibration["val"]}
    metrics.update(arch=cfg.arch.value, parameters=count_parameters(model),
                   onnx_bytes=(run / "model.onnx").stat().st_size, parity_max_abs_diff=parity,
                   train_seconds=elapsed, epochs_run=epochs_run, best_epoch=best_epoch,
                   torch_accuracy=held["accuracy"], dataset_fingerprint=data.fingerprint,
                   augment_preset=choice.preset.value, augment_choice=choice.to_dict())
    write_json(run / "metrics.json", metrics)
    write_model_card(run, metrics, cfg, data, data_dir)
    tqdm.write(f"trained in {elapsed:.1f} s ({epochs_run} epochs, best {best_epoch}); held-out "
               f"{side} accuracy {metrics['accuracy']:.4f} on {metrics['n']} crops "
               f"(onnxruntime; torch {held['accuracy']:.4f}); model -> {run / 'model.onnx'}")
    if calibration is not None:
        o = metrics["open_set"]
        tqdm.write(f"open set: temperature {o['temperature']:.3f}, threshold {o['threshold']:.3f} "
                   f"(for {o['target_false_accept_rate']:.1%} false accepts on validation "
                   f"negatives); held-out: known accuracy {o['known_accuracy']:.4f} (a rejection "
                   f"counts as a mistake), false accepts {o['false_accept_rate']:.1%} of "
                   f"{o['negatives_n']} {o['negatives_side']} negatives")
    return TrainResult(run, run / "model.onnx", metrics, elapsed, epochs_run, best_epoch)
