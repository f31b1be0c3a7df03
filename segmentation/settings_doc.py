"""Settings as a commented TOML file: every key with the docstring of its dataclass field.

What ``serve --print-config`` prints and what ``docs/service.example.toml`` is made of, so
the reference of every setting is the code's own documentation::

    print(commented_toml(ServiceSettings(), tables={"": "service"}))
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import textwrap
from typing import Any

import tomli_w

from segmentation.core.settings import to_mapping

__all__ = ["commented_toml", "field_docs"]

_WIDTH = 96  # comment lines wrap here


_DOCS: dict[type, dict[str, str]] = {}


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string right after each field), by name."""
    if cls in _DOCS:
        return _DOCS[cls]
    docs: dict[str, str] = _DOCS.setdefault(cls, {})
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):  # no source (a frozen app): no comments, same values
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, nxt in itertools.pairwise(body):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                    and isinstance(nxt.value.value, str)):
                docs[node.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


def _comment(text: str) -> list[str]:
    out = []
    for para in text.split("\n\n"):
        flat = " ".join(para.split())
        out += ["# " + line for line in textwrap.wrap(flat, _WIDTH - 2)] or ["#"]
    return out


def commented_toml(obj: Any, *, tables: dict[str, str] | None = None) -> str:
    """TOML of the dataclass instance ``obj``; nested dataclasses become tables.

    ``tables`` renames table paths (``{"": "service"}`` puts the top-level keys under
    ``[service]``); a setting whose value is None is left out, as in :func:`to_mapping`.
    """
    names = tables or {}
    lines: list[str] = []

    def emit(value: Any, path: str) -> None:
        mapping = to_mapping(value)
        docs = field_docs(type(value))
        subtables = [f for f in dataclasses.fields(value)
                     if dataclasses.is_dataclass(getattr(value, f.name))]
        header = names.get(path, path)
        if header:
            lines.extend(["", f"[{header}]"])
        for f in dataclasses.fields(value):
            if f in subtables or f.name not in mapping:
                continue
            if f.name in docs:
                lines.extend(_comment(docs[f.name]))
            lines.append(tomli_w.dumps({f.name: mapping[f.name]}).rstrip("\n"))
        for f in subtables:
            emit(getattr(value, f.name), f"{path}.{f.name}" if path else f.name)

    emit(obj, "")
    return "\n".join(lines).lstrip("\n") + "\n"
