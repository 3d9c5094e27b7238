"""The package's one cache root: where the pose database, downloads and corpora live.

Every module that keeps a cache asks :func:`cache_root` for its folder and adds its
own subfolder (``web/`` for downloads, ``robots/`` for robot packages, the pose
database and lifting corpora at the top), so one run has one cache.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CACHE_ENV", "cache_root"]

CACHE_ENV = "HUMANOID_POSE_CACHE"  # Environment variable naming the cache root.
_XDG_ENV = "XDG_CACHE_HOME"  # The XDG base directory for user caches.
_APP_DIR = "humanoid-pose"  # The package's folder under the XDG cache home.


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """The cache root, first match wins.

    ``cache_dir`` when given (e.g. ``--cache-dir``), else ``$HUMANOID_POSE_CACHE``,
    else ``$XDG_CACHE_HOME/humanoid-pose``, else ``~/.cache/humanoid-pose``. An
    empty variable counts as unset; a leading ``~`` is expanded.

    Args:
        cache_dir: The folder given explicitly; None uses the environment.

    Returns:
        The cache root (not created).
    """
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    root = os.environ.get(CACHE_ENV)
    if root:
        return Path(root).expanduser()
    xdg = os.environ.get(_XDG_ENV)
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / _APP_DIR
