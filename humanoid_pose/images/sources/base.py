"""The image-source protocol shared by every source.

A source answers ``search(query, limit)`` with an iterator of :class:`ImageRecord`.
A record is cheap: it carries provenance and a *loader*, and the pixels are only
produced when :meth:`ImageRecord.load` is called (in whichever process runs the
estimator), so streaming a million records costs little memory. Loaders must be
picklable (module-level classes, no lambdas) so records can cross process pools.
"""

from __future__ import annotations

import hashlib
import io
import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from PIL import Image

from humanoid_pose.errors import HumanoidPoseError

__all__ = [
    "ImageLoader",
    "ImageRecord",
    "ImageSource",
    "UnreadableImageError",
    "DEFAULT_MAX_PIXELS",
    "DEFAULT_MAX_BYTES",
    "decode_image",
    "content_hash",
    "DETECTIONS_KEY",
    "CONTENT_HASH_KEY",
    "FINGERPRINT_KEY",
    "ANNOTATION_VERSION_KEY",
]

logger = logging.getLogger(__name__)

DEFAULT_MAX_PIXELS = 40_000_000
"""Largest image accepted, in pixels (width x height), checked from the header
before any pixel is decoded: a guard against decompression bombs."""

DEFAULT_MAX_BYTES = 30 * 1024 * 1024
"""Largest encoded image accepted, in bytes."""

# Metadata keys a source may set on its records for the extraction stage
# (:func:`~humanoid_pose.images.extraction.extract_poses` reads them).
DETECTIONS_KEY = "detections"
"""Metadata key of a record's ready-made detections (a sequence of PoseDetection)."""
CONTENT_HASH_KEY = "content_hash"
"""Metadata key of a content hash the source computed itself."""
FINGERPRINT_KEY = "fingerprint"
"""Metadata key of what identifies this version of a record (e.g. a file's size and
modification time): a record whose fingerprint changed is processed again."""
ANNOTATION_VERSION_KEY = "annotation_version"
"""Metadata key of the version ready-made detections are stored under."""


class UnreadableImageError(HumanoidPoseError, ValueError):
    """Bytes that are not a decodable image, or an image over the size caps."""


@runtime_checkable
class ImageLoader(Protocol):
    """Produces the pixels of one image. Must be picklable."""

    def __call__(self) -> np.ndarray:
        """Return the image as RGB uint8 of shape (H, W, 3)."""
        ...


@dataclass(frozen=True)
class ImageRecord:
    """One search result: an image with its provenance.

    Attributes:
        id: Stable identifier, unique within its source (e.g. a URL, a path
            relative to the folder, or ``"tree pose/seed0/000012"``).
        source: Name of the source that produced it (``"library"``, ``"folder"``,
            ``"openverse"``, ``"wikimedia"``, ``"coco"``).
        loader: Picklable callable returning RGB uint8 pixels (H, W, 3).
        licence: Licence of the image (e.g. ``"CC BY 2.0"``), ``"unknown"`` when
            the source does not say.
        attribution: Who made it and where it comes from, as it must be credited.
        url: Where the image was found, when it has one.
        metadata: Free metadata, and the keys the extraction stage reads
            (:data:`DETECTIONS_KEY`, :data:`CONTENT_HASH_KEY`,
            :data:`FINGERPRINT_KEY`, :data:`ANNOTATION_VERSION_KEY`). The rendered
            library stores its ground truth under ``metadata["ground_truth"]``:
            for evaluation only, the pipeline never reads it.
    """

    id: str
    source: str
    loader: ImageLoader
    licence: str = "unknown"
    attribution: str = ""
    url: str | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def load(self) -> np.ndarray:
        """Decode the pixels.

        Returns:
            RGB uint8 array of shape (H, W, 3).

        Raises:
            UnreadableImageError: When the image cannot be produced.
        """
        return self.loader()

    def provenance(self) -> dict[str, Any]:
        """JSON-ready provenance: id, source, url, licence and attribution."""
        return {
            "id": self.id,
            "source": self.source,
            "url": self.url,
            "licence": self.licence,
            "attribution": self.attribution,
        }


@runtime_checkable
class ImageSource(Protocol):
    """Anything that answers a keyword query with image records."""

    name: str

    def search(self, query: str, limit: int) -> Iterator[ImageRecord]:
        """Yield at most ``limit`` records for ``query``, best first."""
        ...


def content_hash(data: bytes | np.ndarray) -> str:
    """SHA-256 hex digest of encoded bytes or of a pixel array (shape included)."""
    h = hashlib.sha256()
    if isinstance(data, np.ndarray):
        h.update(repr((data.shape, str(data.dtype))).encode())
        h.update(np.ascontiguousarray(data).tobytes())
    else:
        h.update(data)
    return h.hexdigest()


def decode_image(
    data: bytes,
    *,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    max_bytes: int = DEFAULT_MAX_BYTES,
    name: str = "image",
) -> np.ndarray:
    """Decode encoded image bytes safely.

    The header is read first (Pillow, without decoding pixels) so an image that
    claims more than ``max_pixels`` is refused before any allocation; then the
    pixels are decoded with OpenCV (any format it reads), falling back to Pillow.

    Args:
        data: Encoded bytes (JPEG, PNG, WebP, ...).
        max_pixels: Largest accepted width x height in [px].
        max_bytes: Largest accepted encoded size in [bytes].
        name: What to call the image in error messages.

    Returns:
        RGB uint8 array of shape (H, W, 3).

    Raises:
        UnreadableImageError: Empty, oversized, truncated or non-image data.
    """
    import cv2  # OpenCV is heavy: only a process that decodes images imports it.

    if not data:
        raise UnreadableImageError(f"{name}: empty file.")
    if len(data) > max_bytes:
        raise UnreadableImageError(f"{name}: {len(data)} bytes exceeds the cap of {max_bytes}.")
    try:
        with Image.open(io.BytesIO(data)) as header:
            width, height = header.size
    except Image.DecompressionBombError as exc:
        raise UnreadableImageError(f"{name}: refused, {exc}") from exc
    except Exception:  # Pillow cannot parse the header; OpenCV may still read it.
        width = height = None
    if width is not None and width * height > max_pixels:
        raise UnreadableImageError(
            f"{name}: {width}x{height} = {width * height} px exceeds the cap of {max_pixels} px."
        )
    if width is not None and (width == 0 or height == 0):
        raise UnreadableImageError(f"{name}: zero-sized image.")
    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if width is not None else None
    if img is not None:
        # cvtColor is ~5x faster than copying a reversed-channel view (2 ms on 540x960).
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            rgb = np.asarray(im.convert("RGB"))
    except Exception as exc:
        raise UnreadableImageError(f"{name}: not a decodable image ({exc}).") from exc
    if rgb.size == 0:
        raise UnreadableImageError(f"{name}: zero-sized image.")
    return np.ascontiguousarray(rgb)
