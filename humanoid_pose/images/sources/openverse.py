"""Openverse: openly licensed images through its keyless REST API.

``GET {base_url}images/?q=...&page=N&page_size=...`` answers pages of results,
each with the image URL, title, creator, licence code and version, landing page
and a ready attribution line. Anonymous clients get small pages and a limited
depth; when the API refuses a later page, the search ends with what it has
(logged), instead of failing.

De-duplication: by URL in the iterator, and by content hash when the bytes are
fetched, which :func:`~humanoid_pose.images.sources.web.unique_records` does in the
iterator by default (``dedupe_content=True``), into the disk cache the loaders
read. See there for the trade-off.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from typing import Any
from urllib.parse import urljoin

from humanoid_pose.errors import HttpStatusError, InvalidResponseError, UnknownNameError
from humanoid_pose.images.sources.base import ImageRecord
from humanoid_pose.images.sources.http import HttpClient, WebImageLoader
from humanoid_pose.images.sources.web import WebSource

__all__ = ["OpenverseSource", "LICENSE_TYPES", "CATEGORIES", "format_licence"]

logger = logging.getLogger(__name__)

DEFAULT_BASE_URL = "https://api.openverse.org/v1/"
LICENSE_TYPES = ("all", "all-cc", "commercial", "modification")
"""Values of the API's ``license_type`` filter."""
CATEGORIES = ("photograph", "illustration", "digitized_artwork")
"""Values of the API's ``category`` filter."""
_MAX_PAGE_SIZE = 20  # Largest page an anonymous client may ask for.
_VECTOR_FILETYPES = frozenset({"svg"})  # Markup, not pixels.
# Status codes with which the API refuses pages past an anonymous client's depth.
_DEPTH_REFUSALS = frozenset({400, 401, 403})

_LICENCE_NAMES = {
    "cc0": "CC0",
    "pdm": "Public Domain Mark",
    "sampling+": "CC Sampling+",
    "nc-sampling+": "CC NC-Sampling+",
}


def format_licence(code: str | None, version: str | None = None) -> str:
    """Openverse licence code and version in the usual short form.

    Args:
        code: The API's ``license`` field (``"by"``, ``"by-sa"``, ``"cc0"``, ``"pdm"``...).
        version: The API's ``license_version`` (``"2.0"``).

    Returns:
        E.g. ``"CC BY 2.0"``, ``"CC BY-NC-SA 4.0"``, ``"CC0 1.0"``, or ``"unknown"``.
    """
    if not code or not str(code).strip():
        return "unknown"
    code = str(code).strip().lower()
    name = _LICENCE_NAMES.get(code, f"CC {code.upper()}")
    version = str(version).strip() if version else ""
    return f"{name} {version}" if version else name


class OpenverseSource(WebSource):
    """Images from Openverse (https://openverse.org), licence and creator kept.

    :meth:`search` yields records in the API's order with source ``"openverse"``,
    the image URL, licence (``"CC BY 2.0"`` form), attribution, and metadata
    ``title``, ``creator``, ``creator_url``, ``landing_page``, ``license_url``,
    ``provider``, ``width``, ``height``, ``filetype``, ``query``, ``rank`` (and
    ``bytes_sha256`` with ``dedupe_content``).

    Args:
        client: HTTP client to use; by default one is built on ``cache_dir``.
        cache_dir: Disk cache of the default client (default
            :func:`~humanoid_pose.images.sources.http.default_cache_dir`). Give either
            ``client`` or ``cache_dir``, not both.
        base_url: API root (ends with ``/v1/``); a parameter so tests can point it at
            a local server.
        license_type: Licence filter, one of :data:`LICENSE_TYPES`, or None for all.
        licenses: Comma-separated licence codes (``"by,by-sa,cc0"``), or None.
        category: One of :data:`CATEGORIES`, or None for any; photographs by
            default, since drawings rarely give the estimator a body.
        page_size: Results per API page, 1 to 20.
        dedupe_content: Download in the iterator and skip repeated content (see
            :func:`~humanoid_pose.images.sources.web.unique_records`).
        download_workers: Threads downloading images for ``dedupe_content``
            (4 by default: the images live on many providers' hosts).
        use_thumbnail: Load Openverse's thumbnail instead of the full image
            (smaller, faster; may be too small for people far away).

    Raises:
        UnknownNameError: For an unknown ``license_type`` or ``category``.
        ValueError: For a bad ``page_size`` or both ``client`` and ``cache_dir``.
    """

    name = "openverse"
    _endpoint_attr = "base_url"

    def __init__(
        self,
        client: HttpClient | None = None,
        *,
        cache_dir: str | os.PathLike | None = None,
        base_url: str = DEFAULT_BASE_URL,
        license_type: str | None = None,
        licenses: str | None = None,
        category: str | None = "photograph",
        page_size: int = _MAX_PAGE_SIZE,
        dedupe_content: bool = True,
        download_workers: int = 4,
        use_thumbnail: bool = False,
    ) -> None:
        super().__init__(
            client,
            cache_dir=cache_dir,
            dedupe_content=dedupe_content,
            download_workers=download_workers,
        )
        if license_type is not None and license_type not in LICENSE_TYPES:
            raise UnknownNameError("Openverse license_type", license_type, LICENSE_TYPES)
        if category is not None and category not in CATEGORIES:
            raise UnknownNameError("Openverse category", category, CATEGORIES)
        if not isinstance(page_size, int) or not 1 <= page_size <= _MAX_PAGE_SIZE:
            raise ValueError(
                f"page_size must be an integer in [1, {_MAX_PAGE_SIZE}]. Got {page_size!r}."
            )
        self.base_url = base_url if base_url.endswith("/") else base_url + "/"
        self.license_type = license_type
        self.licenses = licenses
        self.category = category
        self.page_size = page_size
        self.use_thumbnail = use_thumbnail

    def _page_params(self, query: str, page: int) -> dict[str, Any]:
        return {
            "q": query,
            "page": page,
            "page_size": self.page_size,
            "license_type": self.license_type,
            "license": self.licenses,
            "category": self.category,
            "mature": "false",
        }

    def _candidates(self, query: str) -> Iterator[ImageRecord]:
        endpoint = urljoin(self.base_url, "images/")
        rank = 0
        page = 1
        while True:
            try:
                data = self.client.get_json(endpoint, self._page_params(query, page))
            except HttpStatusError as exc:
                if page > 1 and exc.status in _DEPTH_REFUSALS:
                    logger.warning(
                        "Openverse refused page %d for %r (%s); stopping with %d results.",
                        page,
                        query,
                        exc,
                        rank,
                    )
                    return
                raise
            if not isinstance(data, dict) or not isinstance(data.get("results"), list):
                raise InvalidResponseError(endpoint, "Openverse page without a 'results' list")
            results = data["results"]
            for result in results:
                record = self._record(result, query, rank)
                if record is not None:
                    rank += 1
                    yield record
            page_count = data.get("page_count")
            if not results or (isinstance(page_count, int) and page >= page_count):
                return
            if page_count is None and len(results) < self.page_size:
                return
            page += 1

    def _record(self, result: Any, query: str, rank: int) -> ImageRecord | None:
        if not isinstance(result, dict):
            logger.warning("Skipping an Openverse result that is not an object: %r", result)
            return None
        rid = str(result.get("id") or "")
        url = result.get("thumbnail") if self.use_thumbnail else result.get("url")
        if not rid or not isinstance(url, str) or not url:
            logger.warning("Skipping Openverse result %r: no id or image URL.", rid)
            return None
        filetype = str(result.get("filetype") or "").lower()
        if filetype in _VECTOR_FILETYPES:
            logger.info("Skipping Openverse result %s: %s is not a raster image.", rid, filetype)
            return None
        width, height = result.get("width"), result.get("height")
        cap = self.client.settings.max_pixels
        if (
            not self.use_thumbnail
            and isinstance(width, int)
            and isinstance(height, int)
            and width * height > cap
        ):
            logger.info(
                "Skipping Openverse result %s: %dx%d px is over the cap of %d px.",
                rid,
                width,
                height,
                cap,
            )
            return None
        licence = format_licence(result.get("license"), result.get("license_version"))
        title = str(result.get("title") or "").strip()
        creator = str(result.get("creator") or "").strip()
        landing = result.get("foreign_landing_url") or ""
        attribution = str(result.get("attribution") or "").strip()
        if not attribution:  # Built in the same form as the API's own line.
            name = f'"{title}"' if title else "This image"
            by = f" by {creator}" if creator else ""
            attribution = f"{name}{by} is licensed under {licence}."
            if landing:
                attribution += f" Source: {landing}"
        return ImageRecord(
            id=rid,
            source=self.name,
            loader=WebImageLoader(url, self.client.settings),
            licence=licence,
            attribution=attribution,
            url=url,
            metadata={
                "title": title,
                "creator": creator,
                "creator_url": result.get("creator_url"),
                "landing_page": landing,
                "license_url": result.get("license_url"),
                "provider": result.get("provider") or result.get("source"),
                "width": width,
                "height": height,
                "filetype": filetype or None,
                "query": query,
                "rank": rank,
            },
        )
