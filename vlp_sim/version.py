"""The installed vlp_sim's version: one source, ``pyproject.toml``'s ``version``, read from the package metadata.

A wheel and an editable install both carry that metadata, so they agree; a tree
that was never installed reports ``0+unknown``.
"""
from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vlp_sim")
except PackageNotFoundError:  # pragma: no cover - running from a tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
