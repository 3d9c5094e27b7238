"""Exceptions raised by humanoid_pose.

One root class, :class:`HumanoidPoseError`, and specific subclasses. Errors about
bad arguments also derive from :class:`ValueError` so callers that only know the
standard library can still catch them. The web requests' failures are
:class:`HttpError` subclasses of :class:`SourceError`.
"""

from __future__ import annotations

from collections.abc import Iterable


class HumanoidPoseError(Exception):
    """Root of every error this package raises on purpose."""


class InvalidKeypointsError(HumanoidPoseError, ValueError):
    """Keypoint arrays of the wrong shape, with NaNs, or degenerate."""


class UnknownNameError(HumanoidPoseError, KeyError):
    """A name (keypoint, joint, posture, source, ...) that does not exist.

    The message lists the valid choices.
    """

    def __init__(self, kind: str, name: str, choices: Iterable[str], hint: str = "") -> None:
        self.kind = kind
        self.name = name
        self.choices = sorted(choices)
        msg = f"Unknown {kind} {name!r}. Available: {', '.join(self.choices)}."
        if hint:
            msg += f" {hint}"
        self.message = msg
        super().__init__(msg)

    def __str__(self) -> str:  # KeyError would otherwise print the repr of the message.
        return self.message


class InvalidModelError(HumanoidPoseError, ValueError):
    """An MJCF model that cannot be loaded or lacks what the pipeline needs."""


class SourceError(HumanoidPoseError):
    """An image source failed (network, API, unreadable folder)."""


# The web sources' HTTP failures (humanoid_pose.images.sources.http raises them and
# re-exports them): each keeps the url, the status and the reason for debugging.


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


class EstimationError(HumanoidPoseError):
    """The 2D pose estimator could not be created or run."""


class RenderError(HumanoidPoseError):
    """No OpenGL backend works, or rendering failed."""


class PartlySavedError(RenderError):
    """The run folder is written (pose.json, pose.npz, the report) but its still
    and video could not be rendered; ``written`` names what is there."""

    exit_code = 4

    def __init__(self, message: str, written: dict | None = None) -> None:
        super().__init__(message)
        self.written = dict(written or {})


class InvalidFeaturesError(HumanoidPoseError, ValueError):
    """Pose feature arrays of the wrong shape, with NaNs, or too few rows."""


class RunFolderError(HumanoidPoseError, ValueError):
    """A run folder that cannot be written, or read back: a damaged or edited
    ``pose.json`` (the message names the field), an unreadable ``pose.npz``."""
