"""The web client's disk cache: API pages, image bytes and remembered failures.

Entries live under ``root/<kind>/<key[:2]>/<key>``, keyed by the SHA-256 of the
request URL (:func:`cache_key`), one folder per kind: ``json`` (API pages),
``image`` (encoded image bytes) and ``failed`` (permanent image failures, so a
resumed run does not ask again). Each is written atomically (temporary file in the
same directory, fsync, :func:`os.replace`), so an interrupted run resumes without
downloading again and never reads half an entry.

By hand rather than ``requests-cache``: that one stores whole responses in one
SQLite file keyed by the full request, where this keeps plain files that several
worker processes read at once without a lock, and remembers an image's permanent
failure, which is not a response to cache.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from pathlib import Path

from humanoid_pose._files import replace_atomically
from humanoid_pose.cache import cache_root
from humanoid_pose.errors import (
    ContentTypeError,
    DisallowedSchemeError,
    HttpError,
    HttpStatusError,
    InvalidUrlError,
    ResponseTooLargeError,
    TooManyRedirectsError,
)

__all__ = [
    "CACHE_KINDS",
    "DiskCache",
    "cache_key",
    "cached_failure",
    "default_cache_dir",
    "failure_record",
    "is_permanent",
]

logger = logging.getLogger(__name__)

CACHE_KINDS = ("json", "image")
"""The kinds of answer the cache keeps and :meth:`HttpClient.is_cached` asks about."""


def default_cache_dir() -> Path:
    """The web cache used when none is given.

    ``web/`` under :func:`~humanoid_pose.cache.cache_root` (``$HUMANOID_POSE_CACHE``,
    else ``$XDG_CACHE_HOME/humanoid-pose``, else ``~/.cache/humanoid-pose``).
    """
    return cache_root() / "web"


def cache_key(url: str) -> str:
    """The cache key of a canonical request URL: its SHA-256, in hex."""
    return hashlib.sha256(url.encode("utf-8")).hexdigest()


class DiskCache:
    """Files under ``root/<kind>/<key[:2]>/<key>``, written atomically.

    Args:
        root: The cache directory (created when the first entry is written).
    """

    def __init__(self, root: Path) -> None:
        self.root = root

    def path(self, kind: str, key: str) -> Path:
        """Where the entry of ``kind`` and ``key`` lives (whether or not it exists)."""
        return self.root / kind / key[:2] / key

    def get(self, kind: str, key: str, max_age: float | None = None) -> bytes | None:
        """The entry's bytes; None when missing, unreadable or older than ``max_age`` [s]."""
        path = self.path(kind, key)
        try:
            if max_age is not None and time.time() - path.stat().st_mtime > max_age:
                return None
            return path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as exc:  # An unreadable entry is a miss, not a failure.
            logger.warning("Cache entry %s unreadable (%s); fetching again.", key, exc)
            return None

    def put(self, kind: str, key: str, data: bytes) -> None:
        """Write an entry atomically; a cache that cannot be written is logged and skipped."""
        final = self.path(kind, key)
        try:
            final.parent.mkdir(parents=True, exist_ok=True)
            # Beside the final file, so the rename is atomic: a reader sees the old
            # entry, or none, or the whole new one, never a part.
            with replace_atomically(final, durable=True) as tmp:
                tmp.write_bytes(data)
        except OSError as exc:
            logger.warning("Cannot write the cache under %s (%s); not caching.", self.root, exc)

    def remove(self, kind: str, key: str) -> None:
        """Delete an entry, if there is one."""
        try:
            self.path(kind, key).unlink()
        except OSError:
            pass


_PERMANENT_ERRORS = (
    ContentTypeError,
    ResponseTooLargeError,
    DisallowedSchemeError,
    TooManyRedirectsError,
    InvalidUrlError,
)
_TRANSIENT_CLIENT_STATUSES = frozenset({408, 429})  # Request Timeout, Too Many Requests.


def is_permanent(exc: HttpError) -> bool:
    """Whether a failure would repeat on the next run, so the cache may remember it.

    Wrong content type, over the size cap, a disallowed or endless redirect, a bad
    URL and 4xx other than 408/429 are permanent; 5xx, 429 and network failures are not.
    """
    if isinstance(exc, _PERMANENT_ERRORS):
        return True
    return (
        isinstance(exc, HttpStatusError)
        and exc.status is not None
        and 400 <= exc.status < 500
        and exc.status not in _TRANSIENT_CLIENT_STATUSES
    )


def failure_record(exc: HttpError) -> bytes:
    """The cache entry remembering a permanent failure (JSON: class, url, reason, status)."""
    fields = {
        "error": type(exc).__name__,
        "url": exc.url,
        "reason": exc.reason,
        "status": exc.status,
    }
    return json.dumps(fields).encode()


def cached_failure(data: bytes, url: str) -> HttpError:
    """The error a remembered failure stands for, marked as remembered.

    An entry that cannot be read back still gives an :class:`HttpError` for ``url``.
    """
    try:
        fields = json.loads(data)
        cls = {c.__name__: c for c in (*_PERMANENT_ERRORS, HttpStatusError)}[fields["error"]]
        return cls(
            fields["url"], f"{fields['reason']} [remembered from an earlier run]", fields["status"]
        )
    except (ValueError, KeyError, TypeError):
        return HttpError(url, "remembered failure from an earlier run")
