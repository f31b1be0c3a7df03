"""Settings as commented TOML: the docstring of each field above its key."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field

from segmentation.core.settings import to_mapping
from segmentation.settings_doc import commented_toml, field_docs


@dataclass(frozen=True, slots=True, kw_only=True)
class Inner:
    """A nested table."""

    depth: float = 0.5
    """How deep; a very long explanation that goes on and on so that it has to be wrapped over
    more than one comment line, which the writer must do without losing a word of it."""
    name: str | None = None
    """Left out when None."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Outer:
    undocumented: int = 1
    sources: tuple[str, ...] = ("a", "b")
    """Sources to serve."""
    inner: Inner = field(default_factory=Inner)


def test_field_docs_are_the_strings_after_the_fields() -> None:
    docs = field_docs(Outer)
    assert docs == {"sources": "Sources to serve."}
    assert field_docs(Inner)["depth"].startswith("How deep; a very long explanation")


def test_commented_toml_reads_back_to_the_same_settings() -> None:
    text = commented_toml(Outer(sources=("x",)), tables={"": "top", "inner": "top.inner"})
    lines = text.splitlines()
    assert lines[:4] == ["[top]", "undocumented = 1", "# Sources to serve.", "sources = ["]
    assert "[top.inner]" in lines and "name" not in text
    depth_at = lines.index("depth = 0.5")
    assert lines[depth_at - 2].startswith("# How deep") and lines[depth_at - 1].startswith("# ")
    assert all(len(ln) <= 96 for ln in lines)
    assert "without losing a word of it." in " ".join(ln[2:] for ln in lines if ln.startswith("# "))
    assert tomllib.loads(text) == {"top": to_mapping(Outer(sources=("x",)))}
