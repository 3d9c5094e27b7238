"""What every web image source shares: its HTTP client, the download options, search.

A web source (:mod:`~humanoid_pose.images.sources.openverse`,
:mod:`~humanoid_pose.images.sources.wikimedia`) subclasses :class:`WebSource` and keeps
only what differs: its own options and :meth:`WebSource._candidates`, the API's
results in rank order as records. :meth:`WebSource.search` checks the query
(:func:`check_query`) and de-duplicates those candidates with
:func:`unique_records`.
"""

from __future__ import annotations

import abc
import io
import itertools
import logging
import os
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from typing import ClassVar

import numpy as np
from PIL import Image

from humanoid_pose.errors import HumanoidPoseError, InvalidQueryError, SourceError
from humanoid_pose.images.sources.base import ImageRecord, UnreadableImageError, content_hash
from humanoid_pose.images.sources.http import HttpClient
from humanoid_pose.images.sources.http_cache import default_cache_dir
from humanoid_pose.images.sources.http_settings import ClientSettings

__all__ = ["WebSource", "check_query", "unique_records"]

logger = logging.getLogger(__name__)


class WebSource(abc.ABC):
    """An image source answering queries from a web API through one :class:`HttpClient`.

    Args:
        client: HTTP client to use; by default one is built on ``cache_dir``.
        cache_dir: Disk cache of the default client (default
            :func:`~humanoid_pose.images.sources.http.default_cache_dir`). Give either
            ``client`` or ``cache_dir``, not both.
        dedupe_content: Download in the iterator and skip repeated content (see
            :func:`unique_records`).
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


# ------------------------------------------------------------------ de-duplication


def unique_records(
    records: Iterable[ImageRecord],
    client: HttpClient,
    limit: int,
    *,
    dedupe_content: bool = True,
    workers: int = 1,
) -> Iterator[ImageRecord]:
    """Up to ``limit`` records, without repeated URLs and (optionally) repeated bytes.

    The web sources hand their candidate records through here, lazily, so API
    pages are only requested while more records are needed.

    With ``dedupe_content`` each image is downloaded here, in the searching
    process, into ``client``'s disk cache (where the record's loader later finds
    it without a second download); a record whose bytes equal an earlier one's
    (SHA-256, :func:`~humanoid_pose.images.sources.base.content_hash` of the encoded
    bytes) is skipped, and one whose download fails, or whose header claims more
    than the client's ``max_pixels``, is skipped with a logged warning. Kept
    records carry ``metadata["bytes_sha256"]`` (named apart from
    the extraction stage's ``content_hash`` key, which hashes decoded pixels so
    that equal pictures from any source share one database row). Without it, only
    URLs are compared here and nothing is downloaded; the pose database, keyed by
    content hash, still estimates equal images once.

    Args:
        records: Candidate records, best first, each with a ``url``.
        client: Client whose cache the loaders share (and whose settings the
            download threads use).
        limit: Most records yielded.
        dedupe_content: Download and compare content hashes.
        workers: Download threads. With more than one, up to ``2 * workers``
            images ahead (never more than are still needed to reach ``limit``)
            are fetched while earlier ones are handed out, each
            thread with its own client built from ``client.settings`` (their
            requests are not counted in ``client.stats``); order is kept.

    Yields:
        Unique records, in the order given.

    Raises:
        ValueError: For ``workers`` < 1.
    """
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1. Got {workers!r}.")
    if limit <= 0:
        return
    fresh = _new_urls(records)
    if not dedupe_content:
        yield from itertools.islice(fresh, limit)
        return
    if workers == 1:
        fetched: Iterator[tuple[ImageRecord, str | HumanoidPoseError]] = (
            (r, _hash_of(client.get_image_bytes, r, client.settings.max_pixels)) for r in fresh
        )
    else:
        fetched = _prefetch(fresh, client.settings, workers, lambda: limit - count)
    seen_hashes: dict[str, str] = {}
    count = 0
    for record, outcome in fetched:
        if isinstance(outcome, HumanoidPoseError):
            logger.warning("Skipping %s image %s: %s", record.source, record.id, outcome)
            continue
        if outcome in seen_hashes:
            logger.info(
                "Skipping %s image %s: same content as %s.",
                record.source,
                record.url,
                seen_hashes[outcome],
            )
            continue
        seen_hashes[outcome] = record.url or ""
        yield replace(record, metadata={**record.metadata, "bytes_sha256": outcome})
        count += 1
        if count >= limit:
            return


def _new_urls(records: Iterable[ImageRecord]) -> Iterator[ImageRecord]:
    seen: set[str] = set()
    for record in records:
        url = record.url or ""
        if url in seen:
            logger.debug("Skipping %s %s: URL already seen.", record.source, url)
            continue
        seen.add(url)
        yield record


def _hash_of(fetch, record: ImageRecord, max_pixels: int) -> str | HumanoidPoseError:
    # Failures travel as values so one bad image never ends the search.
    try:
        data = fetch(record.url or "")
        _check_header(data, max_pixels, record.url or "")
    except (SourceError, UnreadableImageError) as exc:
        return exc
    return content_hash(data)


def _check_header(data: bytes, max_pixels: int, name: str) -> None:
    """Refuse, from the header alone (~0.1 ms), an image over the pixel cap.

    So a search does not count, towards its limit, images that every loader would
    refuse. Headers Pillow cannot parse pass: the decoder may still read them.
    """
    try:
        with Image.open(io.BytesIO(data)) as header:
            width, height = header.size
    except Image.DecompressionBombError as exc:
        raise UnreadableImageError(f"{name}: refused, {exc}") from None
    except Exception:
        return
    if width * height > max_pixels:
        raise UnreadableImageError(
            f"{name}: {width}x{height} = {width * height} px exceeds the cap of {max_pixels} px."
        )


def _prefetch(
    records: Iterator[ImageRecord],
    settings: ClientSettings,
    workers: int,
    still_needed: Callable[[], int],
) -> Iterator[tuple[ImageRecord, str | HumanoidPoseError]]:
    local = threading.local()

    def fetch(url: str) -> bytes:
        client = getattr(local, "client", None)
        if client is None:
            client = local.client = HttpClient.from_settings(settings)
        return client.get_image_bytes(url)

    pool = ThreadPoolExecutor(workers, thread_name_prefix="humanoid-pose-fetch")
    pending: deque[tuple[ImageRecord, Future]] = deque()
    exhausted = False
    try:
        while True:
            # Candidates (and so API pages) are pulled here, in the caller's thread,
            # never more than may still be needed: nothing past the limit is fetched.
            while not exhausted and len(pending) < min(2 * workers, still_needed()):
                record = next(records, None)
                if record is None:
                    exhausted = True
                else:
                    pending.append(
                        (record, pool.submit(_hash_of, fetch, record, settings.max_pixels))
                    )
            if not pending:
                return
            record, future = pending.popleft()
            yield record, future.result()
    finally:
        # Downloads already running finish into the cache; queued ones are dropped.
        pool.shutdown(wait=False, cancel_futures=True)


def check_query(query: str, limit: int) -> str:
    """Validate ``search`` arguments; returns the stripped query.

    Raises:
        InvalidQueryError: Empty or non-string query, negative or non-integer limit.
    """
    if not isinstance(query, str) or not query.strip():
        raise InvalidQueryError(f"query must be a non-empty string. Got {query!r}.")
    if isinstance(limit, bool) or not isinstance(limit, int | np.integer) or limit < 0:
        raise InvalidQueryError(f"limit must be an integer >= 0. Got {limit!r}.")
    return query.strip()
