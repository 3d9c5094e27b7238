"""One careful HTTP client for the web image sources, with an on-disk cache.

Every web request of the package goes through :class:`HttpClient`, a thin layer
over a :class:`requests.Session` that adds what a polite, robust crawler needs:

* a descriptive User-Agent (:data:`DEFAULT_USER_AGENT`; Wikimedia asks for one
  with a contact, set ``HUMANOID_POSE_CONTACT`` to add yours);
* ``(connect, read)`` timeouts and retries with exponential backoff on 429, 5xx,
  connection errors, timeouts and bodies cut short, honouring ``Retry-After``
  (seconds or HTTP-date, capped by ``max_wait``);
* redirects followed by hand so the scheme of *every* hop is checked: only
  http/https, a redirect to ``file://`` or ``ftp://`` is refused;
* no request to a non-public address, and one deadline, ``max_time``, over
  everything a fetch does on the network (connecting, waiting for headers, the
  body, every redirect hop and retry): the transport,
  :mod:`~humanoid_pose.images.sources.http_transport`;
* streaming downloads that stop as soon as the body passes ``max_bytes`` (the
  ``Content-Length`` header is checked first but never trusted);
* content-type checks (``image/*`` for images, JSON for API calls) and a pixel
  cap read from the image header before any pixel is decoded
  (:func:`~humanoid_pose.images.sources.base.decode_image`);
* an on-disk cache keyed by the SHA-256 of the request URL, for API pages and for
  image bytes, written atomically, so an interrupted run resumes without
  downloading again: :mod:`~humanoid_pose.images.sources.http_cache`.

Failures raise :class:`~humanoid_pose.errors.HttpError` subclasses of
:class:`~humanoid_pose.errors.SourceError` (defined in :mod:`humanoid_pose.errors`,
importable from here too) carrying the url, the HTTP status (when there was one)
and a reason; no raw ``requests`` exception escapes.

Records cross process pools, a client does not: :class:`WebImageLoader` holds the
URL and the client's :class:`ClientSettings` (plain, picklable values, in
:mod:`~humanoid_pose.images.sources.http_settings` with the defaults) and builds its own
client in the process that loads the pixels.

One concept over 300 lines: the client's fetch loop (retries, redirects, caps,
content types), whose steps share one deadline, and its use of the cache.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urljoin, urlsplit

import numpy as np
import requests

from humanoid_pose._deprecated import moved_names
from humanoid_pose.errors import (
    ContentTypeError,
    DisallowedAddressError,
    DisallowedSchemeError,
    HttpError,
    HttpStatusError,
    InvalidResponseError,
    InvalidUrlError,
    NetworkError,
    ResponseTooLargeError,
    TooManyRedirectsError,
    UnknownNameError,
)
from humanoid_pose.images.sources.base import DEFAULT_MAX_BYTES, DEFAULT_MAX_PIXELS, decode_image
from humanoid_pose.images.sources.http_cache import (
    CACHE_KINDS,
    DiskCache,
    cache_key,
    cached_failure,
    failure_record,
    is_permanent,
)
from humanoid_pose.images.sources.http_settings import (
    DEFAULT_TIMEOUT,
    DEFAULT_USER_AGENT,
    SUPPORTED_SCHEMES,
    ClientSettings,
    ClientStats,
    parse_retry_after,
)
from humanoid_pose.images.sources.http_transport import (
    AddressRefused,
    Budget,
    Guard,
    GuardedAdapter,
    iter_body,
    resolve,
)

__all__ = [
    "HttpClient",
    "WebImageLoader",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "InvalidQueryError": "humanoid_pose.errors",
        "LOOPBACK_NETWORKS": "humanoid_pose.images.sources.http_settings",
        "default_cache_dir": "humanoid_pose.images.sources.http_cache",
    },
)

logger = logging.getLogger(__name__)

_RETRY_STATUS_MIN = 500  # Every 5xx is retried, together with 429 Too Many Requests.
_TOO_MANY_REQUESTS = 429
_REDIRECT_STATUSES = frozenset({301, 302, 303, 307, 308})


def _canonical_url(url: str, params: Mapping[str, Any] | None) -> str:
    """The URL with its query parameters, sorted so equal requests share a key."""
    items = sorted((str(k), v) for k, v in (params or {}).items() if v is not None)
    try:
        return requests.Request("GET", url, params=items).prepare().url
    except (requests.exceptions.RequestException, ValueError) as exc:
        raise InvalidUrlError(str(url), f"invalid URL ({_short(exc)})") from None


def _mime(content_type: str | None) -> str:
    return (content_type or "").split(";", 1)[0].strip().lower()


def _is_json(mime: str) -> bool:
    return mime in ("application/json", "text/json") or mime.endswith("+json")


def _is_image(mime: str) -> bool:
    # SVG is markup, not pixels: OpenCV cannot decode it.
    return mime.startswith("image/") and mime != "image/svg+xml"


# -------------------------------------------------------------------------- client


class HttpClient:
    """A polite HTTP client with retries, caps, checked redirects and a disk cache.

    Args:
        cache_dir: Directory of the on-disk cache (created when needed), or None for
            no cache.
        user_agent: User-Agent header (:data:`DEFAULT_USER_AGENT`).
        timeout: (connect, read) timeouts in [s], or one number for both.
        max_retries: Retries after the first attempt on 429, 5xx, connection errors,
            timeouts and truncated bodies.
        backoff: Base of the exponential backoff in [s] (``backoff * 2**attempt``).
        max_wait: Longest wait between attempts in [s]; caps Retry-After too.
        max_bytes: Largest response body in [bytes].
        max_pixels: Largest decoded image, width x height in [px].
        allowed_schemes: Schemes allowed on every hop, a subset of ("http", "https").
        max_redirects: Redirects followed before giving up.
        cache_failures: Remember permanent image failures in the cache (see
            :class:`ClientSettings`); :meth:`forget_failures` clears them.
        max_time: Longest time one fetch may spend on the network in [s]
            (connect, headers, body, over redirects and retries).
        json_max_age: Age in [s] past which a cached API page is refetched, or None
            for never.
        allowed_networks: Non-public networks the client may reach (none by default;
            see :class:`ClientSettings`).

    Raises:
        ValueError: For out-of-range settings.
        UnknownNameError: For a scheme other than http/https.
    """

    def __init__(
        self,
        cache_dir: str | os.PathLike | None,
        *,
        user_agent: str = DEFAULT_USER_AGENT,
        timeout: float | tuple[float, float] = DEFAULT_TIMEOUT,
        max_retries: int = 3,
        backoff: float = 0.5,
        max_wait: float = 60.0,
        max_bytes: int = DEFAULT_MAX_BYTES,
        max_pixels: int = DEFAULT_MAX_PIXELS,
        allowed_schemes: tuple[str, ...] = SUPPORTED_SCHEMES,
        max_redirects: int = 10,
        cache_failures: bool = True,
        max_time: float = 120.0,
        json_max_age: float | None = None,
        allowed_networks: Iterable[str] = (),
    ) -> None:
        settings = ClientSettings(
            cache_dir=None if cache_dir is None else os.fspath(cache_dir),
            user_agent=user_agent,
            timeout=timeout,
            max_retries=max_retries,
            backoff=backoff,
            max_wait=max_wait,
            max_bytes=max_bytes,
            max_pixels=max_pixels,
            allowed_schemes=tuple(allowed_schemes),
            max_redirects=max_redirects,
            cache_failures=cache_failures,
            max_time=max_time,
            json_max_age=json_max_age,
            allowed_networks=tuple(allowed_networks),
        )
        self._init(settings)

    @classmethod
    def from_settings(cls, settings: ClientSettings) -> HttpClient:
        """Build a client from :attr:`settings` (e.g. in a worker process)."""
        client = cls.__new__(cls)
        client._init(settings)
        return client

    def _init(self, settings: ClientSettings) -> None:
        self.settings = settings
        self.stats = ClientStats()
        self._cache = DiskCache(Path(settings.cache_dir)) if settings.cache_dir else None
        self._guard = Guard(settings.allowed_networks)
        self._session = requests.Session()
        for prefix in ("http://", "https://"):
            self._session.mount(prefix, GuardedAdapter(self._guard))
        self._session.headers["User-Agent"] = settings.user_agent
        self._sleep = time.sleep

    def __reduce__(self):  # A Session does not pickle; the settings do.
        return (HttpClient.from_settings, (self.settings,))

    def __repr__(self) -> str:
        return f"HttpClient(cache_dir={self.settings.cache_dir!r})"

    @property
    def cache_dir(self) -> Path | None:
        """The cache directory, or None."""
        return None if self._cache is None else self._cache.root

    def close(self) -> None:
        """Close pooled connections."""
        self._session.close()

    def __enter__(self) -> HttpClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- public API ------------------------------------------------------------------

    def get_json(self, url: str, params: Mapping[str, Any] | None = None) -> Any:
        """GET a JSON API page, from the cache when it was fetched before.

        Args:
            url: Endpoint URL (http or https).
            params: Query parameters; None values are dropped. Their order does not
                matter for the cache.

        Returns:
            The decoded JSON value.

        Raises:
            HttpError: A subclass naming the url, status and reason: network failure,
                error status, disallowed scheme, non-JSON content type, body too
                large or malformed JSON.
        """
        self._check_scheme(url)
        full = _canonical_url(url, params)
        key = cache_key(full)
        cached = (
            self._cache.get("json", key, max_age=self.settings.json_max_age)
            if self._cache
            else None
        )
        if cached is not None:
            try:
                value = json.loads(cached)
            except ValueError:
                logger.warning("Cached API page for %s is not JSON; fetching again.", full)
                self._cache.remove("json", key)
            else:
                self.stats.cache_hits += 1
                return value
        body, final_url = self._fetch(full, expect="json")
        try:
            value = json.loads(body)
        except ValueError as exc:
            raise InvalidResponseError(final_url, f"malformed JSON ({exc})") from None
        if self._cache:
            self._cache.put("json", key, body)
        return value

    def get_image_bytes(self, url: str) -> bytes:
        """GET the encoded bytes of an image, from the cache when fetched before.

        Only a complete body with an ``image/*`` content type (not SVG) within
        ``max_bytes`` is returned and cached; the pixels are not checked here (see
        :meth:`get_image`).

        Args:
            url: Image URL (http or https).

        Returns:
            The encoded image bytes.

        Raises:
            HttpError: A subclass naming the url, status and reason.
        """
        self._check_scheme(url)
        full = _canonical_url(url, None)
        key = cache_key(full)
        cached = self._cache.get("image", key) if self._cache else None
        if cached is not None:
            self.stats.cache_hits += 1
            return cached
        remember = self._cache is not None and self.settings.cache_failures
        failed = self._cache.get("failed", key) if remember else None
        if failed is not None:
            self.stats.cache_hits += 1
            raise cached_failure(failed, full)
        try:
            body, _ = self._fetch(full, expect="image")
        except HttpError as exc:
            if remember and is_permanent(exc):
                self._cache.put("failed", key, failure_record(exc))
            raise
        if self._cache:
            self._cache.put("image", key, body)
        return body

    def forget_failures(self) -> int:
        """Delete the remembered permanent failures, so those URLs are tried again.

        Returns:
            How many were forgotten.
        """
        if self._cache is None:
            return 0
        count = 0
        for path in (self._cache.root / "failed").rglob("*"):
            if path.is_file():
                path.unlink(missing_ok=True)
                count += 1
        return count

    def get_image(self, url: str) -> np.ndarray:
        """GET and decode an image, refusing headers that claim over ``max_pixels``.

        Args:
            url: Image URL (http or https).

        Returns:
            RGB uint8 pixels of shape (H, W, 3).

        Raises:
            HttpError: When the download fails.
            UnreadableImageError: Truncated, undecodable or over the pixel cap.
        """
        data = self.get_image_bytes(url)
        return decode_image(
            data, max_pixels=self.settings.max_pixels, max_bytes=self.settings.max_bytes, name=url
        )

    def is_cached(self, url: str, params: Mapping[str, Any] | None = None, *, kind: str) -> bool:
        """Whether a response for ``url`` is in the cache.

        Args:
            url: The URL as passed to :meth:`get_json` or :meth:`get_image_bytes`.
            params: Query parameters (for ``kind="json"``).
            kind: ``"json"`` or ``"image"``.
        """
        if kind not in CACHE_KINDS:
            raise UnknownNameError("cache kind", kind, CACHE_KINDS)
        if self._cache is None:
            return False
        return self._cache.path(kind, cache_key(_canonical_url(url, params))).is_file()

    # -- internals -------------------------------------------------------------------

    def _check_scheme(self, url: str) -> None:
        try:
            parts = urlsplit(url)
            parts.hostname  # noqa: B018 (parses the netloc, which may raise)
        except (ValueError, TypeError) as exc:
            raise InvalidUrlError(str(url), f"invalid URL ({exc})") from None
        scheme = parts.scheme.lower()
        if scheme not in self.settings.allowed_schemes:
            allowed = ", ".join(self.settings.allowed_schemes)
            raise DisallowedSchemeError(
                url, f"scheme {scheme or '(none)'!r} is not allowed (allowed: {allowed})"
            )
        if not parts.hostname:
            raise InvalidUrlError(url, "URL has no host")

    def _fetch(self, url: str, *, expect: str) -> tuple[bytes, str]:
        """Follow redirects by hand and return (body, final url)."""
        self._check_scheme(url)
        budget = Budget(self.settings.max_time)
        current = url
        for hop in range(self.settings.max_redirects + 1):
            location, body = self._fetch_hop(current, expect=expect, budget=budget, hop=hop)
            if location is None:
                return body, current
            target = urljoin(current, location)
            # Checked before anything is sent: a redirect to file:// or ftp:// stops here
            # (and one to a non-public address when the connection is made).
            self._check_scheme(target)
            logger.debug("Redirect %s -> %s", current, target)
            current = target
        raise TooManyRedirectsError(url, f"more than {self.settings.max_redirects} redirects")

    def _fetch_hop(
        self, url: str, *, expect: str, budget: Budget, hop: int = 0
    ) -> tuple[str | None, bytes]:
        """One URL, with retries. Returns (redirect location, b"") or (None, body)."""
        s = self.settings
        for attempt in range(s.max_retries + 1):
            last = attempt == s.max_retries
            if budget.left() <= 0:
                raise budget.exceeded(url, hop)
            self._check_proxied_host(url)
            self.stats.requests += 1
            self._guard.watch.start(budget.left())
            started = time.monotonic()
            try:
                outcome = self._attempt(url, expect, deadline=started + budget.left())
            except AddressRefused as exc:
                raise DisallowedAddressError(url, str(exc)) from None
            except HttpError:
                if self._guard.watch.expired:
                    raise budget.exceeded(url, hop) from None
                raise
            finally:
                expired = self._guard.watch.stop()
                budget.spend(time.monotonic() - started)
            if expired:  # Whatever came back was cut off by the deadline.
                raise budget.exceeded(url, hop)
            failure, retry_after, location, body = outcome
            if failure is None:
                return location, body
            if last:
                raise failure
            wait = min(s.backoff * 2.0**attempt, s.max_wait)
            if retry_after is not None:
                wait = min(max(wait, retry_after), s.max_wait)
            logger.info("%s; retry %d/%d in %.2f s.", failure, attempt + 1, s.max_retries, wait)
            self.stats.retries += 1
            self.stats.waited += wait
            self._sleep(wait)
        raise AssertionError("unreachable")  # pragma: no cover

    def _attempt(
        self, url: str, expect: str, *, deadline: float
    ) -> tuple[HttpError | None, float | None, str | None, bytes]:
        """One request: (retryable failure, Retry-After, redirect location, body)."""
        s = self.settings
        accept = "application/json" if expect == "json" else "image/*"
        try:
            resp = self._session.get(
                url,
                headers={"Accept": accept},
                timeout=s.timeout,
                allow_redirects=False,
                stream=True,
            )
        except requests.exceptions.Timeout as exc:
            return NetworkError(url, f"timed out after {s.timeout} s ({exc})"), None, None, b""
        except requests.exceptions.RequestException as exc:
            return NetworkError(url, f"connection failed ({_short(exc)})"), None, None, b""
        with resp:
            status = resp.status_code
            if status in _REDIRECT_STATUSES:
                location = resp.headers.get("Location")
                if not location:
                    raise TooManyRedirectsError(url, "redirect without Location", status)
                return None, None, location, b""
            if status == _TOO_MANY_REQUESTS or status >= _RETRY_STATUS_MIN:
                retry_after = parse_retry_after(resp.headers.get("Retry-After"))
                failure = HttpStatusError(url, resp.reason or "server error", status)
                return failure, retry_after, None, b""
            if not 200 <= status < 300:
                raise HttpStatusError(url, resp.reason or "request failed", status)
            self._check_content_type(url, resp, expect)
            try:
                return None, None, None, self._read_body(url, resp, deadline)
            except requests.exceptions.RequestException as exc:
                # Body cut short (connection closed before Content-Length bytes
                # arrived) or a read timeout mid-body: transient.
                return NetworkError(url, f"incomplete body ({_short(exc)})"), None, None, b""

    def _check_proxied_host(self, url: str) -> None:
        """Check the host of a URL a proxy will fetch (the proxy connects, not we).

        Without a proxy the address is checked when the connection is made (and
        the connection goes to that address); through a proxy only the name can be
        resolved here, before the proxy resolves it again.
        """
        proxies = self._session.merge_environment_settings(url, {}, None, None, None)["proxies"]
        if not requests.utils.select_proxy(url, proxies):
            return
        host = urlsplit(url).hostname or ""
        try:
            self._guard.check(host, resolve(host, urlsplit(url).port or 80))
        except AddressRefused as exc:
            raise DisallowedAddressError(url, str(exc)) from None
        except OSError:
            pass  # The proxy may resolve what this machine cannot; it answers for it.

    def _check_content_type(self, url: str, resp: requests.Response, expect: str) -> None:
        mime = _mime(resp.headers.get("Content-Type"))
        ok = _is_json(mime) if expect == "json" else _is_image(mime)
        if not ok:
            wanted = "JSON" if expect == "json" else "an image (image/*, not SVG)"
            raise ContentTypeError(
                url, f"content type {mime or '(none)'!r} is not {wanted}", resp.status_code
            )

    def _read_body(self, url: str, resp: requests.Response, deadline: float) -> bytes:
        cap = self.settings.max_bytes
        declared = resp.headers.get("Content-Length", "")
        if declared.strip().isdigit() and int(declared) > cap:
            raise ResponseTooLargeError(
                url,
                f"Content-Length {int(declared)} exceeds the cap of {cap} bytes",
                resp.status_code,
            )
        chunks: list[bytes] = []
        received = 0
        # Counted as it arrives (after gzip decoding), so a missing or lying
        # Content-Length, or a compression bomb, stops at the cap. The read timeout
        # bounds each wait for data, the deadline the whole fetch: a piece that never
        # completes is ended by the watchdog shutting the socket down.
        for chunk in iter_body(resp):
            received += len(chunk)
            self.stats.bytes_downloaded += len(chunk)
            if received > cap:
                raise ResponseTooLargeError(
                    url, f"body exceeds the cap of {cap} bytes", resp.status_code
                )
            if time.monotonic() > deadline:
                raise NetworkError(
                    url,
                    f"download took longer than max_time={self.settings.max_time} s "
                    f"({received} bytes received)",
                    resp.status_code,
                )
            chunks.append(chunk)
        return b"".join(chunks)


def _short(exc: BaseException) -> str:
    """The innermost message of a requests/urllib3 exception chain, one line."""
    text = f"{type(exc).__name__}: {exc}"
    return text if len(text) <= 300 else text[:297] + "..."


# -------------------------------------------------------------------------- loader

_CLIENTS: dict[tuple[int, int, ClientSettings], HttpClient] = {}


def _client_for(settings: ClientSettings) -> HttpClient:
    # One client per process, thread and settings: connections are reused between
    # images, a forked worker never shares the parent's sockets (keyed by pid), and
    # threaded workers (e.g. Dask's) do not share one Session.
    key = (os.getpid(), threading.get_ident(), settings)
    client = _CLIENTS.get(key)
    if client is None:
        client = _CLIENTS[key] = HttpClient.from_settings(settings)
    return client


@dataclass(frozen=True)
class WebImageLoader:
    """Picklable loader of one web image
    (see :class:`~humanoid_pose.images.sources.base.ImageRecord`).

    It holds only the URL and the client settings; in whichever process it is
    called it builds (once per process) its own :class:`HttpClient`, reads the
    bytes from the disk cache or downloads them, and decodes them.

    Attributes:
        url: Image URL.
        settings: Settings of the client to build.
    """

    url: str
    settings: ClientSettings = field(default_factory=ClientSettings)

    def __call__(self) -> np.ndarray:
        """Return RGB uint8 pixels of shape (H, W, 3).

        Raises:
            HttpError: Download failed (a :class:`~humanoid_pose.errors.SourceError`).
            UnreadableImageError: Truncated, undecodable or over the caps.
        """
        return _client_for(self.settings).get_image(self.url)

    def fetch_bytes(self) -> bytes:
        """The encoded bytes (cached), e.g. to hash the content before decoding."""
        return _client_for(self.settings).get_image_bytes(self.url)
