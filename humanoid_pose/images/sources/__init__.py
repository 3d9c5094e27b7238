"""Image sources: where the pictures of a posture come from.

Every source follows :class:`~humanoid_pose.images.sources.base.ImageSource`. Use
:func:`get_source` to build one from a command-line style spec; the kinds of spec are
:data:`SOURCE_KINDS`, and :func:`register_source` adds one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from humanoid_pose.errors import UnknownNameError
from humanoid_pose.images.sources.base import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_PIXELS,
    ImageLoader,
    ImageRecord,
    ImageSource,
    UnreadableImageError,
    content_hash,
    decode_image,
)
from humanoid_pose.images.sources.coco import CocoKeypointSource
from humanoid_pose.images.sources.folder import LocalFolderSource

__all__ = [
    "DEFAULT_MAX_BYTES",
    "DEFAULT_MAX_PIXELS",
    "ImageLoader",
    "ImageRecord",
    "ImageSource",
    "UnreadableImageError",
    "content_hash",
    "decode_image",
    "SOURCE_KINDS",
    "SOURCE_SPECS",
    "SourceKind",
    "get_source",
    "open_source",
    "register_source",
    "source_specs",
]


def _library(**kwargs) -> ImageSource:
    # The library (MuJoCo, OpenGL) and the web sources (requests) are imported when
    # asked for: reading a folder or COCO file needs neither.
    from humanoid_pose.images.sources.library import RenderedLibrary

    return RenderedLibrary(**kwargs)


def _openverse(**kwargs) -> ImageSource:
    from humanoid_pose.images.sources.openverse import OpenverseSource

    return OpenverseSource(**kwargs)


def _wikimedia(**kwargs) -> ImageSource:
    from humanoid_pose.images.sources.wikimedia import WikimediaSource

    return WikimediaSource(**kwargs)


def _web_settings(seed: int, cache_dir: Path) -> dict[str, Any]:
    return {"cache_dir": cache_dir / "web"}  # Downloads beside the run's pose database.


@dataclass(frozen=True)
class SourceKind:
    """A registered kind of image source (the part of a spec before ``:``).

    Attributes:
        build: Callable building the source: ``build(path, **kwargs)`` for a kind
            that takes a path (``"folder:PATH"``), ``build(**kwargs)`` otherwise.
        takes_path: Whether the spec names a path after ``:`` (required then).
        run_settings: What a run passes to ``build``, from its seed and cache
            folder: ``run_settings(seed, cache_dir) -> kwargs`` (the library takes
            the seed, the web sources a download cache); None: nothing.
    """

    build: Callable[..., ImageSource]
    takes_path: bool = False
    run_settings: Callable[[int, Path], dict[str, Any]] | None = None


SOURCE_KINDS: dict[str, SourceKind] = {
    "library": SourceKind(_library, run_settings=lambda seed, cache: {"seed": seed}),
    "folder": SourceKind(LocalFolderSource, takes_path=True),
    "coco": SourceKind(CocoKeypointSource, takes_path=True),
    "openverse": SourceKind(
        _openverse, run_settings=lambda seed, cache: {"cache_dir": cache / "web"}
    ),
    "wikimedia": SourceKind(
        _wikimedia, run_settings=lambda seed, cache: {"cache_dir": cache / "web"}
    ),
}
"""Source kind -> :class:`SourceKind`; :func:`register_source` adds one."""


def source_specs() -> tuple[str, ...]:
    """The specs :func:`get_source` understands, e.g. ``("library", "folder:PATH", ...)``."""
    return tuple(f"{k}:PATH" if v.takes_path else k for k, v in SOURCE_KINDS.items())


SOURCE_SPECS = source_specs()
"""The built-in source specs (:func:`source_specs` also lists registered ones)."""


def register_source(
    kind: str,
    build: Callable[..., ImageSource],
    *,
    takes_path: bool = False,
    run_settings: Callable[[int, Path], dict[str, Any]] | None = None,
    replace: bool = False,
) -> None:
    """Make a source kind available to specs (``learn_pose(source="kind[:PATH]")``, ``--source``).

    Raises:
        ValueError: On a bad or taken kind (without ``replace``), or a build that is
            not callable.
    """
    if not isinstance(kind, str) or not kind.isidentifier() or kind != kind.lower():
        raise ValueError(f"A source kind must be a lower-case identifier. Got {kind!r}.")
    if not callable(build):
        raise ValueError(f"build must be callable. Got {build!r}.")
    if kind in SOURCE_KINDS and not replace:
        raise ValueError(f"A source kind {kind!r} is registered already (replace=True).")
    SOURCE_KINDS[kind] = SourceKind(build, takes_path, run_settings)


def get_source(spec: str, **kwargs) -> ImageSource:
    """Build an image source from a spec such as ``"library"`` or ``"folder:/data"``.

    Args:
        spec: One of :func:`source_specs`.
        **kwargs: Passed to the source's constructor (e.g. ``seed``, ``cache_dir``).

    Returns:
        The source.

    Raises:
        UnknownNameError: For a spec that names no source; the message lists them.
    """
    kind, _, arg = spec.partition(":")
    entry = SOURCE_KINDS.get(kind)
    if entry is None or entry.takes_path != bool(arg):
        raise UnknownNameError("image source", spec, source_specs())
    return entry.build(arg, **kwargs) if entry.takes_path else entry.build(**kwargs)


def open_source(spec: str, *, seed: int, cache_dir: Path) -> ImageSource:
    """The source a run reads: :func:`get_source` with the kind's run settings.

    Args:
        spec: One of :func:`source_specs`.
        seed: The run's seed (the rendered library draws its images with it).
        cache_dir: The run's cache folder (the web sources keep downloads in ``web/``).

    Raises:
        UnknownNameError: For a spec that names no source.
    """
    kind = spec.partition(":")[0]
    entry = SOURCE_KINDS.get(kind)
    settings = entry.run_settings(seed, Path(cache_dir)) if entry and entry.run_settings else {}
    return get_source(spec, **settings)
