"""What an rgbd-detect classifier file says about itself, and the errors of this package.

Every exported ONNX file carries its metadata in ``metadata_props`` under keys starting
with ``rgbd_detect.``; :data:`FORMAT_KEY` holds :data:`FORMAT_MARKER`, so an ONNX file that
was not written by :mod:`models.export` is recognised and rejected.  Values are JSON text.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from typing import Any

from segmentation.core.errors import RgbdDetectError
from segmentation.frame import ChannelOrder

__all__ = [
    "FORMAT_KEY",
    "FORMAT_MARKER",
    "INPUT_NAME",
    "OUTPUT_NAME",
    "UNKNOWN",
    "ModelError",
    "ModelMetadata",
    "OpenSet",
    "software_version",
]

FORMAT_KEY = "rgbd_detect.format"
#: the format marker (bump the number on an incompatible change of the metadata)
FORMAT_MARKER = "rgbd-detect-classifier/1"
INPUT_NAME = "input"
OUTPUT_NAME = "probabilities"
#: the label given to a crop the model rejects (its ``unknown`` output, or a best probability
#: below the rejection threshold)
UNKNOWN = "unknown"
_PREFIX = "rgbd_detect."


class ModelError(RgbdDetectError):
    """A model file is missing, unreadable, foreign or inconsistent."""


def software_version() -> str:
    """The installed rgbd-detect version ("0+unknown" when run from a bare source tree)."""
    try:
        return importlib_metadata.version("rgbd-detect")
    except importlib_metadata.PackageNotFoundError:
        return "0+unknown"


@dataclass(frozen=True, slots=True, kw_only=True)
class OpenSet:
    """How an open-set model rejects: its network has one output more than it has classes
    (``unknown``, learned from negative crops), its probabilities are calibrated by
    ``temperature`` (folded into the network: the file outputs calibrated probabilities),
    and a best known-class probability below ``threshold`` is answered ``unknown``.
    ``false_accept_rate`` is the target the threshold was chosen for, on the validation
    negatives."""

    temperature: float
    threshold: float
    false_accept_rate: float

    def __post_init__(self) -> None:
        for name, lo, hi in (("temperature", 1e-3, 1e3), ("threshold", 0.0, 1.0),
                             ("false_accept_rate", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or not lo <= v <= hi:
                raise ModelError(f"open_set.{name}: got {v!r}; accepted: {lo:g} to {hi:g}")
            object.__setattr__(self, name, float(v))

    def to_dict(self) -> dict[str, float]:
        return {"temperature": self.temperature, "threshold": self.threshold,
                "false_accept_rate": self.false_accept_rate}


@dataclass(frozen=True, slots=True, kw_only=True)
class ModelMetadata:
    """The metadata embedded in a classifier file.

    ``mean`` and ``std`` are in ``channel_order`` and apply to pixels scaled to [0, 1].
    ``training_config`` is the effective training configuration (a TOML-ready table),
    ``metrics`` the held-out metrics, ``dataset_fingerprint`` a sha256 of the data used.
    ``open_set`` (None for a closed-set model) says how the model rejects unknown crops.
    """

    arch: str
    class_names: tuple[str, ...]
    input_size: int
    channel_order: ChannelOrder
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    training_config: dict[str, Any] = field(default_factory=dict)
    dataset_fingerprint: str = ""
    metrics: dict[str, Any] = field(default_factory=dict)
    software_version: str = field(default_factory=software_version)
    open_set: OpenSet | None = None

    def __post_init__(self) -> None:
        names = tuple(self.class_names)
        if len(names) < 2 or len(set(names)) != len(names) \
                or not all(isinstance(c, str) and c for c in names):
            raise ModelError(f"class_names: got {names!r}; accepted: two or more distinct names")
        if UNKNOWN in names:
            raise ModelError(f"class_names: {UNKNOWN!r} is reserved for low-confidence answers")
        object.__setattr__(self, "class_names", names)
        if isinstance(self.input_size, bool) or not isinstance(self.input_size, int) \
                or not 8 <= self.input_size <= 1024:
            raise ModelError(f"input_size: got {self.input_size!r}; accepted: 8 to 1024 pixels")
        try:
            object.__setattr__(self, "channel_order", ChannelOrder(self.channel_order))
        except ValueError as err:
            raise ModelError(f"channel_order: got {self.channel_order!r}; accepted: bgr, rgb") \
                from err
        for name in ("mean", "std"):
            vals = getattr(self, name)
            try:
                tup = tuple(float(v) for v in vals)
            except (TypeError, ValueError) as err:
                raise ModelError(f"{name}: got {vals!r}; accepted: three numbers") from err
            if len(tup) != 3 or not all(math.isfinite(v) for v in tup) \
                    or (name == "std" and min(tup) <= 0):
                raise ModelError(f"{name}: got {vals!r}; accepted: three finite numbers"
                                 + (" > 0" if name == "std" else ""))
            object.__setattr__(self, name, tup)

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    @property
    def num_outputs(self) -> int:
        """The network's outputs: the classes, and ``unknown`` last for an open-set model."""
        return self.num_classes + int(self.open_set is not None)

    def to_props(self) -> dict[str, str]:
        """The ``metadata_props`` entries (key -> JSON text), the format marker included."""
        values: dict[str, Any] = {
            "arch": self.arch,
            "class_names": list(self.class_names),
            "input_size": self.input_size,
            "channel_order": self.channel_order.value,
            "mean": list(self.mean),
            "std": list(self.std),
            "training_config": self.training_config,
            "dataset_fingerprint": self.dataset_fingerprint,
            "metrics": self.metrics,
            "software_version": self.software_version,
        }
        if self.open_set is not None:
            values["open_set"] = self.open_set.to_dict()
        props = {_PREFIX + k: json.dumps(v, sort_keys=True) for k, v in values.items()}
        props[FORMAT_KEY] = FORMAT_MARKER
        return props

    @classmethod
    def from_props(cls, props: dict[str, str], *, source: str = "model") -> ModelMetadata:
        """Parse ``metadata_props``; a ModelError when the marker or a field is missing or bad."""
        marker = props.get(FORMAT_KEY)
        if marker is None:
            raise ModelError(f"{source}: not an rgbd-detect classifier (no {FORMAT_KEY} metadata; "
                             "export models with `rgbd-detect export` or `rgbd-detect train`)")
        if marker != FORMAT_MARKER:
            raise ModelError(f"{source}: format {marker!r}; accepted: {FORMAT_MARKER!r}")
        values: dict[str, Any] = {}
        required = ("arch", "class_names", "input_size", "channel_order", "mean", "std")
        optional = ("training_config", "dataset_fingerprint", "metrics", "software_version",
                    "open_set")
        for key in required + optional:
            text = props.get(_PREFIX + key)
            if text is None:
                if key in required:
                    raise ModelError(f"{source}: metadata {_PREFIX + key} is missing")
                continue
            try:
                values[key] = json.loads(text)
            except json.JSONDecodeError as err:
                raise ModelError(f"{source}: metadata {_PREFIX + key} is not JSON ({err})") from err
        names = values["class_names"]
        if not isinstance(names, list):
            raise ModelError(f"{source}: class_names: got {names!r}; accepted: a list of names")
        values["class_names"] = tuple(names)
        for key, tp in (("training_config", dict), ("metrics", dict),
                        ("dataset_fingerprint", str), ("software_version", str), ("arch", str)):
            if key in values and not isinstance(values[key], tp):
                raise ModelError(f"{source}: metadata {key}: got {values[key]!r}")
        if "open_set" in values:
            table = values["open_set"]
            try:
                if not isinstance(table, dict):
                    raise TypeError(f"got {table!r}; accepted: a table")
                values["open_set"] = OpenSet(**table)
            except (TypeError, ModelError) as err:
                raise ModelError(f"{source}: metadata open_set: {err}") from err
        try:
            return cls(**values)
        except (TypeError, ModelError) as err:
            raise ModelError(f"{source}: bad metadata: {err}") from err
