"""Old import paths that keep working for one release, with a DeprecationWarning.

Each name has one home (the module that defines it). Before 0.2 some modules also
handed out names from the modules they build on (``clustering.silhouette_samples``,
``physics.Trajectory``, ``render.Camera``, ...); those paths still resolve, through
the module's ``__getattr__`` (PEP 562), but warn, and go in 0.3. The CHANGELOG
lists every one.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["REMOVED_IN", "moved_names"]

REMOVED_IN = "0.3"
"""The release in which the old paths stop resolving."""


def moved_names(module: str, moved: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that resolves ``moved`` names from their new home.

    Args:
        module: The old module's ``__name__``.
        moved: Old name -> the module that now holds it (same name there).

    Returns:
        The function to assign to the old module's ``__getattr__``: it warns
        (``DeprecationWarning``, pointing at the caller) and returns the object;
        any other name raises ``AttributeError`` as a module would.
    """
    table = dict(moved)

    def __getattr__(name: str) -> Any:
        home = table.get(name)
        if home is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        warnings.warn(
            f"{module}.{name} is deprecated: import it from {home} "
            f"(the old path goes in {REMOVED_IN}).",
            DeprecationWarning,
            stacklevel=2,
        )
        # By name, at the first use: the old module must not import its new home
        # (that import is what made the loops this replaces).
        return getattr(importlib.import_module(home), name)

    __getattr__.moved = table  # type: ignore[attr-defined]  # For tests and docs.
    return __getattr__
