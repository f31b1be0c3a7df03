"""Unit constants shared by every package: one definition each."""

from __future__ import annotations

__all__ = ["NS_PER_S"]

NS_PER_S = 1_000_000_000
"""Nanoseconds in a second, an int: ``ns / NS_PER_S`` gives float seconds,
``divmod(ns, NS_PER_S)`` whole seconds and the rest."""
