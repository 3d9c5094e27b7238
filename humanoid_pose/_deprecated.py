"""Old import paths that keep working for one release, with a DeprecationWarning.

Moved names resolve through the old module's ``__getattr__`` (:func:`moved_names`);
moved modules through :class:`MovedModuleFinder`, which ``humanoid_pose/__init__.py``
puts first on :data:`sys.meta_path`: it answers only for the old paths of
:data:`MOVED_MODULES` and hands out the module that now lives at the new path.

Each name has one home (the module that defines it). Before 0.2 some modules also
handed out names from the modules they build on (``clustering.silhouette_samples``,
``physics.Trajectory``, ``render.Camera``, ...), and every module sat in one folder
(``humanoid_pose.model``, ``humanoid_pose.sources.folder``, ...); those paths still
resolve, but warn, and go in 0.3. The CHANGELOG lists every one.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import inspect
import sys
import types
import warnings
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["MOVED_MODULES", "REMOVED_IN", "MovedModuleFinder", "install_finder", "moved_names"]

REMOVED_IN = "0.3"
"""The release in which the old paths stop resolving."""

MOVED_MODULES = {
    "humanoid_pose.approximate": "humanoid_pose.consensus.approximate",
    "humanoid_pose.balance_report": "humanoid_pose.robot.balance_report",
    "humanoid_pose.camera": "humanoid_pose.pictures.camera",
    "humanoid_pose.catalog": "humanoid_pose.robot.catalog",
    "humanoid_pose.clustering": "humanoid_pose.consensus.clustering",
    "humanoid_pose.controller": "humanoid_pose.robot.controller",
    "humanoid_pose.detection": "humanoid_pose.images.detection",
    "humanoid_pose.estimation": "humanoid_pose.images.estimation",
    "humanoid_pose.estimators": "humanoid_pose.images.estimators",
    "humanoid_pose.executors": "humanoid_pose.images.executors",
    "humanoid_pose.exports": "humanoid_pose.run.exports",
    "humanoid_pose.extraction": "humanoid_pose.images.extraction",
    "humanoid_pose.figures": "humanoid_pose.pictures.figures",
    "humanoid_pose.floor": "humanoid_pose.robot.floor",
    "humanoid_pose.floor_motion": "humanoid_pose.robot.floor_motion",
    "humanoid_pose.humanoid": "humanoid_pose.robot.humanoid",
    "humanoid_pose.joint_table": "humanoid_pose.run.joint_table",
    "humanoid_pose.learned": "humanoid_pose.run.learned",
    "humanoid_pose.lifters": "humanoid_pose.lifting.lifters",
    "humanoid_pose.mirror_alignment": "humanoid_pose.consensus.mirror_alignment",
    "humanoid_pose.model": "humanoid_pose.robot.model",
    "humanoid_pose.motion": "humanoid_pose.robot.motion",
    "humanoid_pose.physics": "humanoid_pose.robot.physics",
    "humanoid_pose.pose_repair": "humanoid_pose.robot.pose_repair",
    "humanoid_pose.posedb": "humanoid_pose.images.posedb",
    "humanoid_pose.render": "humanoid_pose.pictures.render",
    "humanoid_pose.report": "humanoid_pose.run.html",
    "humanoid_pose.retarget": "humanoid_pose.robot.retarget",
    "humanoid_pose.robots": "humanoid_pose.robot.registry",
    "humanoid_pose.robots.fetch": "humanoid_pose.robot.fetch",
    "humanoid_pose.robots.licences": "humanoid_pose.robot.licences",
    "humanoid_pose.robots.mapfile": "humanoid_pose.robot.mapfile",
    "humanoid_pose.run_folder": "humanoid_pose.run.folder",
    "humanoid_pose.run_load": "humanoid_pose.run.load",
    "humanoid_pose.run_records": "humanoid_pose.run.records",
    "humanoid_pose.run_report": "humanoid_pose.run.report",
    "humanoid_pose.run_schema": "humanoid_pose.run.schema",
    "humanoid_pose.runs_index": "humanoid_pose.run.runs_index",
    "humanoid_pose.schemas": "humanoid_pose.run.schemas",
    "humanoid_pose.servos": "humanoid_pose.robot.servos",
    "humanoid_pose.silhouette": "humanoid_pose.consensus.silhouette",
    "humanoid_pose.sources": "humanoid_pose.images.sources",
    "humanoid_pose.sources.base": "humanoid_pose.images.sources.base",
    "humanoid_pose.sources.coco": "humanoid_pose.images.sources.coco",
    "humanoid_pose.sources.folder": "humanoid_pose.images.sources.folder",
    "humanoid_pose.sources.http": "humanoid_pose.images.sources.http",
    "humanoid_pose.sources.http_cache": "humanoid_pose.images.sources.http_cache",
    "humanoid_pose.sources.http_settings": "humanoid_pose.images.sources.http_settings",
    "humanoid_pose.sources.http_transport": "humanoid_pose.images.sources.http_transport",
    "humanoid_pose.sources.library": "humanoid_pose.images.sources.library",
    "humanoid_pose.sources.openverse": "humanoid_pose.images.sources.openverse",
    "humanoid_pose.sources.studio": "humanoid_pose.images.sources.studio",
    "humanoid_pose.sources.web": "humanoid_pose.images.sources.web",
    "humanoid_pose.sources.wikimedia": "humanoid_pose.images.sources.wikimedia",
    "humanoid_pose.support": "humanoid_pose.robot.support",
    "humanoid_pose.unimodality": "humanoid_pose.consensus.unimodality",
}
"""Old module path -> the module it now is (0.2 grouped the modules by stage).

``humanoid_pose.consensus`` is not here: the name is now the consensus stage's
package, whose ``__getattr__`` hands out the old module's names from
:mod:`humanoid_pose.consensus.find`."""

OLD_PACKAGES = frozenset({"humanoid_pose.robots", "humanoid_pose.sources"})
"""Old paths that were packages: their submodules' old paths resolve too."""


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


class MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolve the old paths of :data:`MOVED_MODULES` to the modules at the new ones.

    ``import humanoid_pose.model`` gives the very module ``humanoid_pose.robot.model``
    (private names included, so code holding the old path keeps working) with a
    DeprecationWarning. An old package whose new home is a module
    (``humanoid_pose.robots`` -> :mod:`humanoid_pose.robot.registry`) is a small
    package of its own that hands out that module's names, so that its old
    submodules (``humanoid_pose.robots.fetch``) still import. Any other name is left
    to the import system's other finders.
    """

    def __init__(self) -> None:
        self._spec_of: dict[int, Any] = {}

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if fullname not in MOVED_MODULES:
            return None
        return importlib.machinery.ModuleSpec(fullname, self, is_package=fullname in OLD_PACKAGES)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        new = MOVED_MODULES[spec.name]
        warnings.warn(
            f"the module {spec.name} is deprecated: import {new} "
            f"(the old path goes in {REMOVED_IN}).",
            DeprecationWarning,
            stacklevel=_caller_level(),
        )
        module = importlib.import_module(new)
        if spec.name in OLD_PACKAGES and not hasattr(module, "__path__"):
            package = types.ModuleType(spec.name, module.__doc__)
            package.__getattr__ = lambda name: getattr(module, name)  # type: ignore[method-assign]
            return package
        # The import system sets __spec__ on what we return; the module keeps its own.
        self._spec_of[id(module)] = module.__spec__
        return module

    def exec_module(self, module: types.ModuleType) -> None:
        spec = self._spec_of.pop(id(module), None)
        if spec is not None:
            module.__spec__ = spec


def _caller_level() -> int:
    """The stack level, for :func:`warnings.warn` in :meth:`MovedModuleFinder.create_module`,
    of the first frame outside the import system and this module (the importer).

    :func:`warnings.warn` itself passes over the import system's frozen frames
    without counting them, so they are skipped here uncounted too.
    """
    machinery = (__file__, importlib.__file__)
    here = inspect.currentframe()
    frame = here.f_back if here is not None else None  # create_module: level 1.
    level = 1
    while frame is not None:
        name = frame.f_code.co_filename
        frozen = "importlib" in name and "_bootstrap" in name
        if not frozen and name not in machinery:
            return level
        frame = frame.f_back
        level += 0 if frozen else 1
    return level


def install_finder() -> None:
    """Put one :class:`MovedModuleFinder` first on :data:`sys.meta_path` (idempotent)."""
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, MovedModuleFinder())
