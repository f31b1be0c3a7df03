"""Frozen settings dataclasses loaded from TOML tables, with overrides, and saved back.

Every component keeps its thresholds in a frozen dataclass whose field docstrings give
the trade-off.  This module turns a TOML table (a dict) into such a dataclass, checking
names and types, and turns a dataclass back into a TOML-ready dict.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import os
import tempfile
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

from segmentation.core.errors import ConfigError, OutputError

__all__ = ["atomic_write_bytes", "atomic_write_text", "from_mapping", "load_toml", "make_dirs",
           "save_toml", "to_mapping"]

T = TypeVar("T")

_MODE_BITS = 0o777  # permission bits kept from a file being replaced
_NEW_FILE_MODE = 0o644  # a new output file: readable by everyone, writable by its owner


def _coerce(name: str, tp: Any, value: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            with contextlib.suppress(ConfigError):
                return _coerce(name, arg, value)
        raise ConfigError(f"{name}: got {value!r}; accepted: {tp}")
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            raise ConfigError(f"{name}: got {value!r}; accepted: one of {typing.get_args(tp)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name}: got {value!r}; accepted: a list")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{name}[{i}]", args[0], v) for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{name}: got {len(value)} items; accepted: {len(args)}")
        return tuple(_coerce(f"{name}[{i}]", a, v) for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError as err:
            raise ConfigError(
                f"{name}: got {value!r}; accepted: one of {[m.value for m in tp]}") from err
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{name}: got {value!r}; accepted: a table")
        return from_mapping(tp, value, prefix=f"{name}.")
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name}: got {value!r}; accepted: a number")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: got {value!r}; accepted: an integer")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: got {value!r}; accepted: true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: got {value!r}; accepted: a string")
        return value
    return value


def from_mapping(cls: type[T], data: dict[str, Any], *, prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types raise ConfigError."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}: unknown setting; accepted: {sorted(fields)}")
    kwargs = {k: _coerce(prefix + k, hints[k], v) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{prefix.rstrip('.') or cls.__name__}: {err}") from err


def to_mapping(obj: Any) -> dict[str, Any]:
    """A TOML-ready dict of a dataclass (enums as values, tuples as lists, None dropped)."""
    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)
                    if getattr(v, f.name) is not None}
        if isinstance(v, enum.Enum):
            return v.value
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items() if x is not None}
        if isinstance(v, Path):
            return str(v)
        return v
    result = conv(obj)
    if not isinstance(result, dict):
        raise TypeError(f"{obj!r} is not a dataclass instance")
    return result


def load_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a TOML file, turning read and parse errors into ConfigError."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as err:
        raise ConfigError(f"config file {p}: not found") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {p}: not valid TOML ({err})") from err


def make_dirs(path: str | os.PathLike[str]) -> Path:
    """Create the folder ``path`` (and its parents) if needed; :class:`OutputError` if not
    possible.  Returns it as a Path."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        files = [a for a in (p, *p.parents) if a.exists() and not a.is_dir()]
        why = f"{files[0]} is a file" if files else err.strerror or str(err)
        raise OutputError(f"{p}: cannot create the folder ({why})") from err
    return p


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, os.replace)."""
    p = Path(path)
    make_dirs(p.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    except OSError as err:
        raise OutputError(f"{p}: cannot write ({err.strerror or err})") from err
    try:
        # mkstemp makes 0600 files; keep an existing file's mode, else the usual 0644
        os.fchmod(fd, p.stat().st_mode & _MODE_BITS if p.exists() else _NEW_FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise OutputError(f"{p}: cannot write ({err.strerror or err})") from err
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def save_toml(path: str | os.PathLike[str], data: dict[str, Any]) -> None:
    """Write ``data`` as TOML atomically."""
    atomic_write_text(path, tomli_w.dumps(data))
