"""Wikimedia Commons: freely licensed files through the MediaWiki API.

One request per batch: a full-text search over the File namespace used as a
generator, with each file's image info (URL, MIME type, size, a thumbnail URL of
``thumb_width`` px and the licence metadata)::

    action=query&generator=search&gsrsearch=...&gsrnamespace=6&gsrlimit=...
    &prop=imageinfo&iiprop=url|mime|size|extmetadata&iiurlwidth=...
    &format=json&formatversion=2

Batches are chained with the ``continue`` object the API returns (``gsroffset``
and friends), merged into the next request as the API documents. Pages arrive
unordered; ``index`` gives the search rank.

Licence is ``extmetadata.LicenseShortName``; attribution is the ``Artist`` (HTML
stripped) and the ``Credit``, then the licence and "via Wikimedia Commons" with
the file page, the form Commons itself suggests. Only image MIME types are kept;
formats OpenCV cannot read (SVG, TIFF, ...) are loaded through the thumbnail,
which Commons renders as PNG/JPEG, and skipped when there is none (the default
``filetype:bitmap`` search keyword already keeps most non-raster files out).
De-duplication as in :mod:`~humanoid_pose.images.sources.openverse`.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterator
from html.parser import HTMLParser
from typing import Any

from humanoid_pose.errors import InvalidResponseError, SourceError
from humanoid_pose.images.sources.base import ImageRecord
from humanoid_pose.images.sources.http import HttpClient, WebImageLoader
from humanoid_pose.images.sources.web import WebSource

__all__ = ["WikimediaSource", "WikimediaApiError", "strip_html"]

logger = logging.getLogger(__name__)

DEFAULT_API_URL = "https://commons.wikimedia.org/w/api.php"
_FILE_NAMESPACE = 6
_MAX_BATCH = 50  # Largest gsrlimit for clients without the bot right.
# Formats the decoder reads directly; other image types go through the thumbnail.
_RASTER_MIMES = frozenset({"image/jpeg", "image/png", "image/webp", "image/gif", "image/bmp"})
_EXTMETADATA = (
    "LicenseShortName",
    "Artist",
    "Credit",
    "LicenseUrl",
    "ObjectName",
    "ImageDescription",
    "UsageTerms",
)
_MAX_BATCHES = 1000  # Guards against an API that keeps answering "continue" forever.


class WikimediaApiError(SourceError):
    """The API answered with an ``error`` object (code and info kept)."""

    def __init__(self, code: str, info: str, url: str) -> None:
        self.code = code
        self.info = info
        self.url = url
        super().__init__(f"MediaWiki API error {code!r}: {info} ({url})")

    def __reduce__(self):
        return (type(self), (self.code, self.info, self.url))


class _TextExtractor(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.parts: list[str] = []

    def handle_data(self, data: str) -> None:
        self.parts.append(data)


def strip_html(text: str | None) -> str:
    """Plain text of an HTML fragment (tags removed, entities decoded, spaces collapsed).

    Args:
        text: E.g. ``'<a href="//commons.wikimedia.org/wiki/User:X">X &amp; Y</a>'``.

    Returns:
        E.g. ``"X & Y"``; ``""`` for None.
    """
    if not text:
        return ""
    parser = _TextExtractor()
    parser.feed(str(text))
    parser.close()
    return re.sub(r"\s+", " ", "".join(parser.parts)).strip()


def _meta(extmetadata: dict[str, Any], key: str) -> str:
    entry = extmetadata.get(key)
    value = entry.get("value") if isinstance(entry, dict) else entry
    return strip_html(value if isinstance(value, str) else None)


class WikimediaSource(WebSource):
    """Images from Wikimedia Commons' File namespace, licence and author kept.

    :meth:`search` yields records in search-rank order with source
    ``"wikimedia"``, id the file title (``"File:....jpg"``), the URL loaded
    (thumbnail or original), licence from ``LicenseShortName`` (``"unknown"``
    without one), attribution, and metadata ``title``, ``description_url``,
    ``original_url``, ``mime``, ``width``, ``height``, ``artist``, ``credit``,
    ``license_url``, ``description``, ``query``, ``rank`` (and ``bytes_sha256``
    with ``dedupe_content``); it raises :class:`WikimediaApiError` when the API
    answers with an error.

    Args:
        client: HTTP client to use; by default one is built on ``cache_dir``.
        cache_dir: Disk cache of the default client (default
            :func:`~humanoid_pose.images.sources.http.default_cache_dir`). Give either
            ``client`` or ``cache_dir``, not both.
        api_url: The MediaWiki ``api.php`` endpoint; a parameter so tests can point
            it at a local server.
        thumb_width: Width in [px] of the thumbnail to load, or None to load the
            original file (then only formats the decoder reads are kept).
        batch_size: Files per API request, 1 to 50.
        search_filter: CirrusSearch keywords added to every query;
            ``"filetype:bitmap"`` (the default) asks for raster images only, so
            batches are not spent on drawings, PDFs and videos. None adds nothing.
        dedupe_content: Download in the iterator and skip repeated content (see
            :func:`~humanoid_pose.images.sources.web.unique_records`).
        download_workers: Threads downloading images for ``dedupe_content``
            (1 by default: Wikimedia asks crawlers to send requests one at a time).

    Raises:
        ValueError: Bad ``thumb_width`` or ``batch_size``, or both ``client`` and
            ``cache_dir``.
    """

    name = "wikimedia"
    _endpoint_attr = "api_url"

    def __init__(
        self,
        client: HttpClient | None = None,
        *,
        cache_dir: str | os.PathLike | None = None,
        api_url: str = DEFAULT_API_URL,
        thumb_width: int | None = 1024,
        batch_size: int = _MAX_BATCH,
        search_filter: str | None = "filetype:bitmap",
        dedupe_content: bool = True,
        download_workers: int = 1,
    ) -> None:
        super().__init__(
            client,
            cache_dir=cache_dir,
            dedupe_content=dedupe_content,
            download_workers=download_workers,
        )
        if thumb_width is not None and (not isinstance(thumb_width, int) or thumb_width <= 0):
            raise ValueError(
                f"thumb_width must be a positive integer in [px] or None. Got {thumb_width!r}."
            )
        if not isinstance(batch_size, int) or not 1 <= batch_size <= _MAX_BATCH:
            raise ValueError(
                f"batch_size must be an integer in [1, {_MAX_BATCH}]. Got {batch_size!r}."
            )
        self.api_url = api_url
        self.thumb_width = thumb_width
        self.batch_size = batch_size
        self.search_filter = search_filter.strip() if search_filter else None

    def _params(self, query: str) -> dict[str, Any]:
        params: dict[str, Any] = {
            "action": "query",
            "generator": "search",
            "gsrsearch": f"{query} {self.search_filter}" if self.search_filter else query,
            "gsrnamespace": _FILE_NAMESPACE,
            "gsrlimit": self.batch_size,
            "prop": "imageinfo",
            "iiprop": "url|mime|size|extmetadata",
            "iiextmetadatafilter": "|".join(_EXTMETADATA),
            "format": "json",
            "formatversion": 2,
        }
        if self.thumb_width is not None:
            params["iiurlwidth"] = self.thumb_width
        return params

    def _candidates(self, query: str) -> Iterator[ImageRecord]:
        params = self._params(query)
        rank = 0
        for _ in range(_MAX_BATCHES):
            data = self.client.get_json(self.api_url, params)
            if not isinstance(data, dict):
                raise InvalidResponseError(self.api_url, "MediaWiki answer is not an object")
            if isinstance(data.get("error"), dict):
                err = data["error"]
                raise WikimediaApiError(
                    str(err.get("code", "?")), str(err.get("info", "")), self.api_url
                )
            if data.get("warnings"):
                logger.warning("MediaWiki API warnings: %s", data["warnings"])
            pages = (data.get("query") or {}).get("pages") or []
            if not isinstance(pages, list):
                raise InvalidResponseError(
                    self.api_url, "query.pages is not a list (formatversion=2 expected)"
                )
            pages = [p for p in pages if isinstance(p, dict)]
            for page in sorted(pages, key=lambda p: p.get("index", 1 << 30)):
                record = self._record(page, query, rank)
                if record is not None:
                    rank += 1
                    yield record
            cont = data.get("continue")
            if not isinstance(cont, dict) or not cont:
                return
            params = {**self._params(query), **cont}
        logger.warning("Stopped Wikimedia search %r after %d batches.", query, _MAX_BATCHES)

    def _record(self, page: dict[str, Any], query: str, rank: int) -> ImageRecord | None:
        title = str(page.get("title") or "")
        infos = page.get("imageinfo")
        if not infos or not isinstance(infos, list) or not isinstance(infos[0], dict):
            # With continuation a page can come once without its info; it comes again.
            logger.debug("Wikimedia page %r without imageinfo in this batch.", title)
            return None
        info = infos[0]
        mime = str(info.get("mime") or "").lower()
        if not mime.startswith("image/"):
            logger.info("Skipping Wikimedia %s: %s is not an image.", title, mime or "no MIME")
            return None
        thumb = info.get("thumburl") if self.thumb_width is not None else None
        original = info.get("url")
        if thumb:
            url = thumb
            width, height = info.get("thumbwidth"), info.get("thumbheight")
        elif mime in _RASTER_MIMES and original:
            url = original
            width, height = info.get("width"), info.get("height")
        else:
            logger.info("Skipping Wikimedia %s: %s without a raster thumbnail.", title, mime)
            return None
        cap = self.client.settings.max_pixels
        if isinstance(width, int) and isinstance(height, int) and width * height > cap:
            logger.info(
                "Skipping Wikimedia %s: %dx%d px is over the cap of %d px.",
                title,
                width,
                height,
                cap,
            )
            return None
        ext = info.get("extmetadata") if isinstance(info.get("extmetadata"), dict) else {}
        licence = _meta(ext, "LicenseShortName") or "unknown"
        artist = _meta(ext, "Artist")
        credit = _meta(ext, "Credit")
        page_url = info.get("descriptionurl") or ""
        who = artist or "Unknown author"
        if credit and credit != artist:
            who = f"{who} ({credit})"
        attribution = f"{who}, {licence}, via Wikimedia Commons"
        if page_url:
            attribution += f": {page_url}"
        return ImageRecord(
            id=title or str(url),
            source=self.name,
            loader=WebImageLoader(str(url), self.client.settings),
            licence=licence,
            attribution=attribution,
            url=str(url),
            metadata={
                "title": _meta(ext, "ObjectName") or title,
                "description_url": page_url,
                "original_url": original,
                "mime": mime,
                "width": width,
                "height": height,
                "artist": artist,
                "credit": credit,
                "license_url": _meta(ext, "LicenseUrl") or None,
                "description": _meta(ext, "ImageDescription"),
                "query": query,
                "rank": rank,
            },
        )
