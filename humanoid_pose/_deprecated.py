"""Old import paths that keep working for one release, with a DeprecationWarning.

Moved names resolve through the old module's ``__getattr__`` (:func:`moved_names`);
moved modules through a small file at the old path (:func:`moved_module`).

Each name has one home (the module that defines it). Before 0.2 some modules also
handed out names from the modules they build on (``clustering.silhouette_samples``,
``physics.Trajectory``, ``render.Camera``, ...); those paths still resolve, through
the module's ``__getattr__`` (PEP 562), but warn, and go in 0.3. The CHANGELOG
lists every one.
"""

from __future__ import annotations

import importlib
import sys
import warnings
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["MOVED_MODULES", "REMOVED_IN", "moved_module", "moved_names"]

REMOVED_IN = "0.3"
"""The release in which the old paths stop resolving."""

MOVED_MODULES = {
    "humanoid_pose.run_folder": "humanoid_pose.run.folder",
    "humanoid_pose.run_load": "humanoid_pose.run.load",
    "humanoid_pose.run_records": "humanoid_pose.run.records",
    "humanoid_pose.run_report": "humanoid_pose.run.report",
    "humanoid_pose.run_schema": "humanoid_pose.run.schema",
}
"""Old module path -> the module it now is (each old file calls :func:`moved_module`)."""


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


def moved_module(old: str) -> None:
    """Make the module being imported as ``old`` its new home, with a warning.

    Called from the old module's file: after it, ``import old`` gives the very module
    :data:`MOVED_MODULES` names (private names included), so code that holds the old
    path keeps working.

    Raises:
        ValueError: When ``old`` is not in :data:`MOVED_MODULES`.
    """
    new = MOVED_MODULES.get(old)
    if new is None:
        raise ValueError(f"{old} is not a listed move (MOVED_MODULES).")
    warnings.warn(
        f"the module {old} is deprecated: import {new} (the old path goes in {REMOVED_IN}).",
        DeprecationWarning,
        stacklevel=3,
    )
    sys.modules[old] = importlib.import_module(new)
