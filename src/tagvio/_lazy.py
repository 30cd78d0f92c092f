"""Lazy package exports (PEP 562): a package names what it exports and the module each comes from;
the module is imported on first access. ``import tagvio.estimator`` then costs nothing until a
name is used, so that ``tagvio --help`` and every command's start-up do not load gtsam, scipy.stats
and matplotlib for sub-commands that never run (measured: ``tagvio --help`` 3.0 -> 0.3 s)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str, exports: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for ``package`` whose attribute ``name`` is
    ``exports[name]``'s attribute of the same name (a module path relative to the package)."""
    ns = importlib.import_module(package).__dict__

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        ns[name] = value  # later lookups do not come back here
        return value

    def __dir__() -> list[str]:
        return sorted(set(ns) | set(exports))

    return __getattr__, __dir__
