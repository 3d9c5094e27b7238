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
* no request to a non-public address: on every hop, the host's addresses are
  checked when the connection is made (loopback, private, link-local, shared,
  reserved and multicast addresses are refused unless listed in
  ``allowed_networks``), and the connection goes to the address checked, not to a
  second lookup of the name;
* one deadline, ``max_time``, over everything a fetch does on the network
  (connecting, waiting for headers, the body, every redirect hop and retry): when
  it passes, the fetch's sockets are shut down, which ends any blocking read, so
  a server dripping headers, or bytes inside one large chunk, cannot stall it;
* streaming downloads that stop as soon as the body passes ``max_bytes`` (the
  ``Content-Length`` header is checked first but never trusted);
* content-type checks (``image/*`` for images, JSON for API calls) and a pixel
  cap read from the image header before any pixel is decoded
  (:func:`~humanoid_pose.sources.base.decode_image`);
* an on-disk cache keyed by the SHA-256 of the request URL, for API pages and for
  image bytes, written atomically (temporary file in the same directory, fsync,
  :func:`os.replace`), so an interrupted run resumes without downloading again.

Failures raise :class:`HttpError` subclasses of
:class:`~humanoid_pose.errors.SourceError` carrying the url, the HTTP status (when
there was one) and a reason; no raw ``requests`` exception escapes.

Records cross process pools, a client does not: :class:`WebImageLoader` holds the
URL and the client's :class:`ClientSettings` (plain, picklable values) and builds
its own client in the process that loads the pixels.
"""

from __future__ import annotations

import email.utils
import hashlib
import io
import ipaddress
import itertools
import json
import logging
import os
import socket
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from urllib.parse import urljoin, urlsplit

import numpy as np
import requests
import requests.adapters
import urllib3
import urllib3.connection
import urllib3.connectionpool

from humanoid_pose import __version__
from humanoid_pose.cache import cache_root
from humanoid_pose.errors import HumanoidPoseError, SourceError, UnknownNameError
from humanoid_pose.sources.base import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_PIXELS,
    ImageRecord,
    UnreadableImageError,
    content_hash,
    decode_image,
)

__all__ = [
    "DEFAULT_USER_AGENT",
    "DEFAULT_TIMEOUT",
    "SUPPORTED_SCHEMES",
    "HttpError",
    "NetworkError",
    "HttpStatusError",
    "DisallowedSchemeError",
    "DisallowedAddressError",
    "LOOPBACK_NETWORKS",
    "InvalidUrlError",
    "TooManyRedirectsError",
    "ContentTypeError",
    "ResponseTooLargeError",
    "InvalidResponseError",
    "InvalidQueryError",
    "ClientSettings",
    "ClientStats",
    "HttpClient",
    "WebImageLoader",
    "default_cache_dir",
    "parse_retry_after",
    "unique_records",
    "check_query",
]

logger = logging.getLogger(__name__)

PROJECT_URL = "https://github.com/humanoid-pose/humanoid-pose"
"""Where the User-Agent points server operators to."""


def _default_user_agent() -> str:
    contact = os.environ.get("HUMANOID_POSE_CONTACT", "").strip()
    extra = f"; {contact}" if contact else ""
    return (
        f"humanoid-pose/{__version__} ({PROJECT_URL}; posture research image search{extra}) "
        f"python-requests/{requests.__version__}"
    )


DEFAULT_USER_AGENT = _default_user_agent()
"""Descriptive User-Agent: project name/version, project URL, purpose, library."""

DEFAULT_TIMEOUT = (5.0, 30.0)
"""(connect, read) timeouts in [s]; the read timeout bounds each wait for data."""

SUPPORTED_SCHEMES = ("http", "https")
"""The only URL schemes the client will ever fetch."""

LOOPBACK_NETWORKS = ("127.0.0.0/8", "::1/128")
"""The loopback networks, for ``allowed_networks`` (e.g. a test server on 127.0.0.1)."""

_RETRY_STATUS_MIN = 500  # Every 5xx is retried, together with 429 Too Many Requests.
_TOO_MANY_REQUESTS = 429
_REDIRECT_STATUSES = frozenset({301, 302, 303, 307, 308})
_CHUNK_BYTES = 64 * 1024  # Largest piece read at once.
_SMALL_CHUNK_BYTES = 8 * 1024  # Piece size for chunked transfers (see _iter_body).
_CACHE_KINDS = ("json", "image")


# --------------------------------------------------------------------------- errors


class HttpError(SourceError):
    """A web request failed; keeps the url, the status (if any) and the reason.

    Attributes:
        url: The URL that failed (the last hop, after redirects).
        status: HTTP status code, or None when no response came (network error).
        reason: Human-readable cause.
    """

    def __init__(self, url: str, reason: str, status: int | None = None) -> None:
        self.url = url
        self.status = status
        self.reason = reason
        where = f"HTTP {status} from {url}" if status is not None else url
        super().__init__(f"{reason} ({where})")

    def __reduce__(self):  # Exceptions cross process pools; keep the fields.
        return (type(self), (self.url, self.reason, self.status))


class NetworkError(HttpError):
    """No usable response: connection refused, DNS failure, timeout, body cut short."""


class HttpStatusError(HttpError):
    """The server answered with an error status (after any retries)."""


class DisallowedSchemeError(HttpError):
    """A URL, or a redirect, with a scheme other than the allowed ones."""


class DisallowedAddressError(HttpError):
    """A URL, or a redirect, whose host is (or resolves to) a non-public address.

    Loopback, private, link-local, shared (carrier-grade NAT), reserved, unspecified
    and multicast addresses are refused unless ``allowed_networks`` lists them: a
    search result or a redirect must not make the client reach the machine it runs
    on, its network or a cloud metadata service.
    """


class InvalidUrlError(HttpError):
    """A URL that cannot be parsed or has no host."""


class TooManyRedirectsError(HttpError):
    """More redirects than ``max_redirects``, or a redirect without a Location."""


class ContentTypeError(HttpError):
    """The response's Content-Type is not what was asked for (e.g. HTML as an image)."""


class ResponseTooLargeError(HttpError):
    """The body is larger than ``max_bytes``."""


class InvalidResponseError(HttpError):
    """A response that cannot be used: malformed JSON, unexpected structure."""


class InvalidQueryError(SourceError, ValueError):
    """A search with an empty query or a bad limit."""


# ------------------------------------------------------------------------ settings


@dataclass(frozen=True)
class ClientSettings:
    """Everything needed to rebuild an :class:`HttpClient`; plain and picklable.

    Attributes:
        cache_dir: Cache directory, or None for no cache.
        user_agent: User-Agent header.
        timeout: (connect, read) timeouts in [s].
        max_retries: Retries after the first attempt (0 = try once).
        backoff: Base of the exponential backoff in [s]: attempt k waits
            ``backoff * 2**k`` unless Retry-After asks for longer.
        max_wait: Longest single wait between attempts in [s], also capping Retry-After.
        max_bytes: Largest body accepted in [bytes] (after content decoding).
        max_pixels: Largest image accepted, width x height in [px].
        allowed_schemes: URL schemes allowed on every hop, a subset of http/https.
        max_redirects: Redirects followed before giving up.
        cache_failures: Remember permanent image failures (wrong content type, over
            the size cap, 4xx other than 408/429, disallowed redirect) in the cache,
            so a resumed run does not ask again; transient ones (5xx, 429, network)
            are always retried on the next run.
        max_time: Longest time one fetch may spend on the network in [s]:
            connecting, waiting for headers and receiving the body, over all its
            redirect hops and retries (the waits between retries not counted). A
            server dripping headers or body bytes is cut off there; not retried.
        json_max_age: Age in [s] past which a cached API page is fetched again, or
            None to keep API pages forever (a resumed search then sees the same
            results). Images never expire.
        allowed_networks: Networks (``"127.0.0.1/32"``, ``"10.0.0.0/8"``, ``"::1"``)
            the client may reach although they are not public; none by default
            (:data:`LOOPBACK_NETWORKS` names loopback). Public addresses are always
            allowed.
    """

    cache_dir: str | None = None
    user_agent: str = DEFAULT_USER_AGENT
    timeout: tuple[float, float] = DEFAULT_TIMEOUT
    max_retries: int = 3
    backoff: float = 0.5
    max_wait: float = 60.0
    max_bytes: int = DEFAULT_MAX_BYTES
    max_pixels: int = DEFAULT_MAX_PIXELS
    allowed_schemes: tuple[str, ...] = SUPPORTED_SCHEMES
    max_redirects: int = 10
    cache_failures: bool = True
    max_time: float = 120.0
    json_max_age: float | None = None
    allowed_networks: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        timeout = self.timeout
        if isinstance(timeout, int | float):
            timeout = (timeout, timeout)
        timeout = tuple(float(t) for t in timeout)
        if len(timeout) != 2 or not all(np.isfinite(t) and t > 0 for t in timeout):
            raise ValueError(
                f"timeout must be a positive number or (connect, read) pair in [s]. "
                f"Got {self.timeout!r}."
            )
        object.__setattr__(self, "timeout", timeout)
        if self.cache_dir is not None:
            object.__setattr__(self, "cache_dir", str(self.cache_dir))
        schemes = tuple(s.lower() for s in self.allowed_schemes)
        if not schemes:
            raise ValueError(f"allowed_schemes must name at least one of {SUPPORTED_SCHEMES}.")
        for s in schemes:
            if s not in SUPPORTED_SCHEMES:
                raise UnknownNameError("URL scheme", s, SUPPORTED_SCHEMES)
        object.__setattr__(self, "allowed_schemes", schemes)
        for name in ("max_retries", "max_redirects"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0. Got {value!r}.")
        for name in ("max_bytes", "max_pixels"):
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be an integer > 0. Got {value!r}.")
        for name in ("backoff", "max_wait"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0 in [s]. Got {value!r}.")
        if not np.isfinite(self.max_time) or self.max_time <= 0:
            raise ValueError(f"max_time must be a finite number > 0 in [s]. Got {self.max_time!r}.")
        if self.json_max_age is not None and not self.json_max_age >= 0:
            raise ValueError(
                f"json_max_age must be >= 0 in [s] or None. Got {self.json_max_age!r}."
            )
        if not self.user_agent.strip():
            raise ValueError("user_agent must not be empty.")
        if isinstance(self.allowed_networks, str):
            raise ValueError(
                f"allowed_networks must be a sequence of networks. Got {self.allowed_networks!r}."
            )
        networks = []
        for net in self.allowed_networks:
            try:
                networks.append(str(ipaddress.ip_network(str(net), strict=False)))
            except ValueError as exc:
                raise ValueError(f"allowed_networks: {net!r} is not a network ({exc}).") from None
        object.__setattr__(self, "allowed_networks", tuple(networks))


@dataclass
class ClientStats:
    """Counters of one client's work (this process only).

    Attributes:
        requests: HTTP requests sent (each retry and each redirect hop counts).
        retries: Attempts repeated after a retryable failure.
        cache_hits: Answers served from the disk cache.
        bytes_downloaded: Body bytes received in [bytes].
        waited: Total time slept between attempts in [s].
    """

    requests: int = 0
    retries: int = 0
    cache_hits: int = 0
    bytes_downloaded: int = 0
    waited: float = 0.0


def default_cache_dir() -> Path:
    """The web cache used when none is given.

    ``web/`` under :func:`~humanoid_pose.cache.cache_root` (``$HUMANOID_POSE_CACHE``,
    else ``$XDG_CACHE_HOME/humanoid-pose``, else ``~/.cache/humanoid-pose``).
    """
    return cache_root() / "web"


def parse_retry_after(value: str | None, now: datetime | None = None) -> float | None:
    """Seconds to wait from a ``Retry-After`` header.

    Args:
        value: The header: delay-seconds (``"120"``) or an HTTP-date
            (``"Wed, 21 Oct 2015 07:28:00 GMT"``).
        now: The current time (aware); defaults to the clock. For tests.

    Returns:
        The wait in [s] (0 for a date in the past), or None when the header is
        missing or unreadable.
    """
    if value is None:
        return None
    value = value.strip()
    if not value:
        return None
    try:
        seconds = float(value)
    except ValueError:
        pass
    else:
        return max(0.0, seconds) if np.isfinite(seconds) else None
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError, IndexError):
        return None
    if when.tzinfo is None:  # HTTP-dates are GMT by definition.
        when = when.replace(tzinfo=UTC)
    now = now or datetime.now(UTC)
    return max(0.0, (when - now).total_seconds())


# --------------------------------------------------------------------------- cache


class _DiskCache:
    """Files under ``root/<kind>/<key[:2]>/<key>``, written atomically."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def path(self, kind: str, key: str) -> Path:
        return self.root / kind / key[:2] / key

    def get(self, kind: str, key: str, max_age: float | None = None) -> bytes | None:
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
        final = self.path(kind, key)
        try:
            final.parent.mkdir(parents=True, exist_ok=True)
            # Same directory as the final file, so os.replace is an atomic rename: a
            # reader sees the old entry, or none, or the whole new one, never a part.
            fd, tmp = tempfile.mkstemp(dir=final.parent, prefix=".tmp-", suffix=".part")
        except OSError as exc:
            logger.warning("Cannot write the cache under %s (%s); not caching.", self.root, exc)
            return
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, final)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise

    def remove(self, kind: str, key: str) -> None:
        try:
            self.path(kind, key).unlink()
        except OSError:
            pass


def _canonical_url(url: str, params: Mapping[str, Any] | None) -> str:
    """The URL with its query parameters, sorted so equal requests share a key."""
    items = sorted((str(k), v) for k, v in (params or {}).items() if v is not None)
    try:
        return requests.Request("GET", url, params=items).prepare().url
    except (requests.exceptions.RequestException, ValueError) as exc:
        raise InvalidUrlError(str(url), f"invalid URL ({_short(exc)})") from None


def _cache_key(url: str) -> str:
    return hashlib.sha256(url.encode("utf-8")).hexdigest()


def _mime(content_type: str | None) -> str:
    return (content_type or "").split(";", 1)[0].strip().lower()


def _is_json(mime: str) -> bool:
    return mime in ("application/json", "text/json") or mime.endswith("+json")


def _is_image(mime: str) -> bool:
    # SVG is markup, not pixels: OpenCV cannot decode it.
    return mime.startswith("image/") and mime != "image/svg+xml"


# ---------------------------------------------------------- addresses and the deadline

_NAT64 = ipaddress.ip_network("64:ff9b::/96")  # IPv4 addresses embedded in IPv6.


def _embedded_ipv4(ip: ipaddress.IPv4Address | ipaddress.IPv6Address):
    """The IPv4 address an IPv6 one carries (mapped, 6to4, Teredo, NAT64), else itself."""
    if isinstance(ip, ipaddress.IPv6Address):
        if ip.ipv4_mapped is not None:
            return ip.ipv4_mapped
        if ip.sixtofour is not None:
            return ip.sixtofour
        if ip.teredo is not None:
            return ip.teredo[1]
        if ip in _NAT64:
            return ipaddress.IPv4Address(int(ip) & 0xFFFFFFFF)
    return ip


class _AddressRefused(Exception):  # noqa: N818 (internal signal)
    """Raised inside urllib3 when a host resolves to a refused address.

    Not an OSError nor a urllib3/requests exception, so neither wraps it nor
    retries it: it comes out of ``Session.get`` as it is.
    """


def _resolve(host: str, port: int) -> list[str]:
    """The addresses of a host (a literal address is its own), in resolver order."""
    infos = socket.getaddrinfo(host.strip("[]"), port, 0, socket.SOCK_STREAM)
    return list(dict.fromkeys(str(info[4][0]) for info in infos))


class _Budget:
    """Network time left to one fetch, over its hops and retries [s]."""

    def __init__(self, seconds: float) -> None:
        self.total = seconds
        self.spent = 0.0

    def left(self) -> float:
        return self.total - self.spent

    def spend(self, seconds: float) -> None:
        self.spent += seconds

    def exceeded(self, url: str, hop: int) -> NetworkError:
        hops = f", {hop} redirect hop(s) before this one" if hop else ""
        return NetworkError(
            url,
            f"no complete answer within max_time={self.total} s (connecting, headers and "
            f"body{hops})",
        )


class _Watch:
    """The deadline of the attempt under way, enforced from a timer thread.

    Every socket the attempt uses is registered (as a duplicate descriptor, so a
    later TLS wrap does not hide it); when the deadline passes they are shut down,
    which makes any read blocked on them return, whatever it was waiting for (a
    connection, a header line, the rest of a chunk).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._socks: list[socket.socket] = []
        self._timer: threading.Timer | None = None
        self.expired = False
        self.deadline: float | None = None

    def start(self, seconds: float) -> None:
        with self._lock:
            self.expired = False
            self.deadline = time.monotonic() + seconds
            self._timer = threading.Timer(max(seconds, 0.0), self._expire)
            self._timer.daemon = True
            self._timer.start()

    def remaining(self) -> float | None:
        return None if self.deadline is None else self.deadline - time.monotonic()

    def add(self, sock: socket.socket | None) -> None:
        if sock is None or self.deadline is None:
            return
        try:
            dup = sock.dup()
        except OSError:
            return
        with self._lock:
            self._socks.append(dup)
            if self.expired:
                _shut(dup)

    def stop(self) -> bool:
        """End the attempt; returns whether its deadline had passed."""
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
            self._timer = None
            self.deadline = None
            for sock in self._socks:
                sock.close()
            self._socks.clear()
            return self.expired

    def _expire(self) -> None:
        with self._lock:
            if self.deadline is None:
                return
            self.expired = True
            for sock in self._socks:
                _shut(sock)


def _shut(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass


class _Guard:
    """Which addresses one client may connect to, and its deadline watch."""

    def __init__(self, allowed_networks: Iterable[str]) -> None:
        self.allowed = tuple(ipaddress.ip_network(n) for n in allowed_networks)
        self.watch = _Watch()

    def allows(self, address: str) -> bool:
        """Whether an address may be reached: public, or in an allowed network."""
        ip = ipaddress.ip_address(address.split("%", 1)[0])
        inner = _embedded_ipv4(ip)
        if any(a in net for a in (ip, inner) for net in self.allowed):
            return True
        return all(a.is_global and not a.is_multicast for a in (ip, inner))

    def check(self, host: str, addresses: list[str]) -> None:
        """Refuse a host when any of its addresses is refused (raises _AddressRefused)."""
        for address in addresses:
            if self.allows(address):
                continue
            where = (
                f"{address} is"
                if host.strip("[]") == address
                else f"{host} resolves to {address}, which is"
            )
            allowed = ", ".join(str(n) for n in self.allowed) or "none"
            raise _AddressRefused(
                f"{where} not a public address (loopback, private, link-local or reserved); "
                f"non-public networks allowed: {allowed}"
            )


def _connection_classes(guard: _Guard, check_address: bool) -> dict[str, type]:
    """urllib3 pool classes whose connections obey ``guard``.

    With ``check_address`` (direct connections) each new connection resolves its
    host, refuses it when any address is refused, and connects to the address it
    checked (no second lookup, which a rebinding DNS server could answer
    otherwise). Every connection registers its socket with the deadline watch.
    """

    class _Connection:
        def _new_conn(self):
            if not check_address:
                sock = super()._new_conn()
                guard.watch.add(sock)
                return sock
            host = getattr(self, "_dns_host", self.host)
            try:
                addresses = _resolve(host, self.port)
            except OSError:
                return super()._new_conn()  # urllib3 reports the lookup failure.
            guard.check(host, addresses)
            original_host, original_timeout = host, self.timeout
            failure: Exception | None = None
            try:
                for address in addresses:
                    self._dns_host = address
                    left = guard.watch.remaining()
                    if left is not None and isinstance(original_timeout, int | float):
                        self.timeout = max(min(original_timeout, left), 0.001)
                    try:
                        sock = super()._new_conn()
                    except (
                        urllib3.exceptions.NewConnectionError,
                        urllib3.exceptions.ConnectTimeoutError,
                    ) as exc:
                        failure = exc
                        continue
                    guard.watch.add(sock)
                    return sock
            finally:
                self._dns_host, self.timeout = original_host, original_timeout
            raise failure

        def request(self, *args, **kwargs):
            guard.watch.add(self.sock)  # A kept-alive connection: its socket is the old one.
            return super().request(*args, **kwargs)

    class _Http(_Connection, urllib3.connection.HTTPConnection):
        pass

    class _Https(_Connection, urllib3.connection.HTTPSConnection):
        pass

    class _HttpPool(urllib3.connectionpool.HTTPConnectionPool):
        ConnectionCls = _Http

    class _HttpsPool(urllib3.connectionpool.HTTPSConnectionPool):
        ConnectionCls = _Https

    return {"http": _HttpPool, "https": _HttpsPool}


class _GuardedAdapter(requests.adapters.HTTPAdapter):
    """A requests adapter whose connections obey a :class:`_Guard`."""

    def __init__(self, guard: _Guard) -> None:
        self._guard = guard
        super().__init__()

    def init_poolmanager(self, *args, **kwargs) -> None:
        super().init_poolmanager(*args, **kwargs)
        self.poolmanager.pool_classes_by_scheme = _connection_classes(self._guard, True)

    def proxy_manager_for(self, proxy, **kwargs):
        manager = super().proxy_manager_for(proxy, **kwargs)
        if not proxy.lower().startswith("socks"):
            # The proxy is the user's own setting: its address is not checked (the
            # target's name is, in HttpClient._check_proxied_host); the deadline is.
            manager.pool_classes_by_scheme = _connection_classes(self._guard, False)
        return manager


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
        self._cache = _DiskCache(Path(settings.cache_dir)) if settings.cache_dir else None
        self._guard = _Guard(settings.allowed_networks)
        self._session = requests.Session()
        for prefix in ("http://", "https://"):
            self._session.mount(prefix, _GuardedAdapter(self._guard))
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
        key = _cache_key(full)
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
        key = _cache_key(full)
        cached = self._cache.get("image", key) if self._cache else None
        if cached is not None:
            self.stats.cache_hits += 1
            return cached
        remember = self._cache is not None and self.settings.cache_failures
        failed = self._cache.get("failed", key) if remember else None
        if failed is not None:
            self.stats.cache_hits += 1
            raise _cached_failure(failed, full)
        try:
            body, _ = self._fetch(full, expect="image")
        except HttpError as exc:
            if remember and _is_permanent(exc):
                self._cache.put("failed", key, _failure_record(exc))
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
        if kind not in _CACHE_KINDS:
            raise UnknownNameError("cache kind", kind, _CACHE_KINDS)
        if self._cache is None:
            return False
        return self._cache.path(kind, _cache_key(_canonical_url(url, params))).is_file()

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
        budget = _Budget(self.settings.max_time)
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
        self, url: str, *, expect: str, budget: _Budget, hop: int = 0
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
            except _AddressRefused as exc:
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
            self._guard.check(host, _resolve(host, urlsplit(url).port or 80))
        except _AddressRefused as exc:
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
        for chunk in _iter_body(resp):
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


def _iter_body(resp: requests.Response) -> Iterator[bytes]:
    """Decoded body pieces as they arrive (not waiting for a full chunk).

    ``iter_content`` blocks until a whole chunk has arrived; ``read1`` returns
    what the socket has. Chunked transfers go through ``iter_content`` with small
    chunks (a chunk that never completes is ended by the deadline watch, which
    shuts the socket down).
    """
    raw = resp.raw
    if getattr(raw, "chunked", False) or not hasattr(raw, "read1"):
        yield from resp.iter_content(_SMALL_CHUNK_BYTES)
        return
    while True:
        try:
            chunk = raw.read1(_CHUNK_BYTES, decode_content=True)
        except (urllib3.exceptions.HTTPError, OSError) as exc:
            # Same meaning as in iter_content: the body could not be read in full.
            raise requests.exceptions.ConnectionError(exc) from exc
        if not chunk:
            return
        yield chunk


_PERMANENT_ERRORS = (
    ContentTypeError,
    ResponseTooLargeError,
    DisallowedSchemeError,
    TooManyRedirectsError,
    InvalidUrlError,
)
_TRANSIENT_CLIENT_STATUSES = frozenset({408, 429})  # Request Timeout, Too Many Requests.


def _is_permanent(exc: HttpError) -> bool:
    if isinstance(exc, _PERMANENT_ERRORS):
        return True
    return (
        isinstance(exc, HttpStatusError)
        and exc.status is not None
        and 400 <= exc.status < 500
        and exc.status not in _TRANSIENT_CLIENT_STATUSES
    )


def _failure_record(exc: HttpError) -> bytes:
    fields = {
        "error": type(exc).__name__,
        "url": exc.url,
        "reason": exc.reason,
        "status": exc.status,
    }
    return json.dumps(fields).encode()


def _cached_failure(data: bytes, url: str) -> HttpError:
    try:
        fields = json.loads(data)
        cls = {c.__name__: c for c in (*_PERMANENT_ERRORS, HttpStatusError)}[fields["error"]]
        return cls(
            fields["url"], f"{fields['reason']} [remembered from an earlier run]", fields["status"]
        )
    except (ValueError, KeyError, TypeError):
        return HttpError(url, "remembered failure from an earlier run")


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
    """Picklable loader of one web image (see :class:`~humanoid_pose.sources.base.ImageRecord`).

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
    (SHA-256, :func:`~humanoid_pose.sources.base.content_hash` of the encoded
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
    from PIL import Image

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
