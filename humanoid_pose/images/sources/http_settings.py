"""What a web client is configured with: its settings, its counters, Retry-After.

:class:`ClientSettings` holds every setting of an
:class:`~humanoid_pose.images.sources.http.HttpClient` as plain, picklable values, so a
worker process can rebuild the client (a client itself does not pickle);
:class:`ClientStats` counts one client's work. Both are importable from
:mod:`humanoid_pose.images.sources.http` too.
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass

import numpy as np
import requests
from urllib3.exceptions import InvalidHeader
from urllib3.util.retry import Retry

from humanoid_pose import __version__
from humanoid_pose.errors import UnknownNameError
from humanoid_pose.images.sources.base import DEFAULT_MAX_BYTES, DEFAULT_MAX_PIXELS

__all__ = [
    "PROJECT_URL",
    "DEFAULT_USER_AGENT",
    "DEFAULT_TIMEOUT",
    "SUPPORTED_SCHEMES",
    "LOOPBACK_NETWORKS",
    "ClientSettings",
    "ClientStats",
    "parse_retry_after",
]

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


_RETRY = Retry(0)  # Only its header parser is used; the client retries by itself.


def parse_retry_after(value: str | None) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (urllib3's
    ``Retry.parse_retry_after``: RFC 9110's delay-seconds, whole and non-negative, or
    an HTTP-date, 0 when in the past).

    Args:
        value: The header: ``"120"`` or ``"Wed, 21 Oct 2015 07:28:00 GMT"``.

    Returns:
        The wait in [s], or None when the header is missing or unreadable (``"-5"``,
        ``"3.5"``, ``"soon"``): then the client's own backoff applies.
    """
    if value is None or not value.strip():
        return None
    try:
        return float(_RETRY.parse_retry_after(value.strip()))
    except (InvalidHeader, OverflowError, ValueError):
        return None
