"""What every web image source shares: its HTTP client, the download options, search.

A web source (:mod:`~humanoid_pose.sources.openverse`,
:mod:`~humanoid_pose.sources.wikimedia`) subclasses :class:`WebSource` and keeps
only what differs: its own options and :meth:`WebSource._candidates`, the API's
results in rank order as records. :meth:`WebSource.search` checks the query and
de-duplicates those candidates with
:func:`~humanoid_pose.sources.http.unique_records`.
"""

from __future__ import annotations

import abc
import os
from collections.abc import Iterator
from typing import ClassVar

from humanoid_pose.sources.base import ImageRecord
from humanoid_pose.sources.http import (
    HttpClient,
    check_query,
    default_cache_dir,
    unique_records,
)

__all__ = ["WebSource"]


class WebSource(abc.ABC):
    """An image source answering queries from a web API through one :class:`HttpClient`.

    Args:
        client: HTTP client to use; by default one is built on ``cache_dir``.
        cache_dir: Disk cache of the default client (default
            :func:`~humanoid_pose.sources.http.default_cache_dir`). Give either
            ``client`` or ``cache_dir``, not both.
        dedupe_content: Download in the iterator and skip repeated content (see
            :func:`~humanoid_pose.sources.http.unique_records`).
        download_workers: Threads downloading images for ``dedupe_content``.

    Raises:
        ValueError: For both ``client`` and ``cache_dir``, or a bad
            ``download_workers``.
    """

    name: ClassVar[str]  # The records' ``source``, e.g. ``"openverse"``.
    _endpoint_attr: ClassVar[str]  # The attribute holding the API's URL, shown by repr.

    def __init__(
        self,
        client: HttpClient | None,
        *,
        cache_dir: str | os.PathLike | None,
        dedupe_content: bool,
        download_workers: int,
    ) -> None:
        if client is not None and cache_dir is not None:
            raise ValueError("Give either client or cache_dir, not both.")
        if not isinstance(download_workers, int) or download_workers < 1:
            raise ValueError(f"download_workers must be an integer >= 1. Got {download_workers!r}.")
        self.client = client or HttpClient(cache_dir or default_cache_dir())
        self.dedupe_content = dedupe_content
        self.download_workers = download_workers

    def __repr__(self) -> str:
        endpoint = getattr(self, self._endpoint_attr)
        return f"{type(self).__name__}({self._endpoint_attr}={endpoint!r}, client={self.client!r})"

    def search(self, query: str, limit: int) -> Iterator[ImageRecord]:
        """Yield up to ``limit`` unique images for ``query``, in the API's rank order.

        Args:
            query: Search words (e.g. ``"tree pose yoga"``).
            limit: Most records yielded.

        Yields:
            Records with the source's ``name``, the image URL, licence and
            attribution, and the source's metadata (see its class), with
            ``bytes_sha256`` when ``dedupe_content`` is on.

        Raises:
            InvalidQueryError: Empty query or bad limit.
            HttpError: When a page of results cannot be fetched (a SourceError).
            InvalidResponseError: When a page is not shaped like the API's.
        """
        query = check_query(query, limit)
        return unique_records(
            self._candidates(query),
            self.client,
            limit,
            dedupe_content=self.dedupe_content,
            workers=self.download_workers,
        )

    @abc.abstractmethod
    def _candidates(self, query: str) -> Iterator[ImageRecord]:
        """Every result for ``query`` as a record, in rank order, repeats included."""
