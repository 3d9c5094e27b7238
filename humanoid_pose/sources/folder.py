"""Images from a local folder.

``LocalFolderSource("/data/photos").search("tree pose", 100)`` yields the images
under ``/data/photos/tree_pose/`` (or ``Tree-Pose/``, ...) when such a subfolder
exists, else every image under ``/data/photos``, recursively: a folder's files in
sorted order, then its subfolders in sorted order. Files are only read when a
record is loaded, in the worker that estimates it: an empty, corrupt, truncated,
non-image or oversized file then raises
:class:`~humanoid_pose.sources.base.UnreadableImageError`, which the extraction
stage logs and stores as a skip.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from humanoid_pose.errors import SourceError
from humanoid_pose.sources.base import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_PIXELS,
    ImageRecord,
    UnreadableImageError,
    decode_image,
)

__all__ = ["LocalFolderSource", "FileLoader", "IMAGE_EXTENSIONS", "normalize_query"]

logger = logging.getLogger(__name__)

IMAGE_EXTENSIONS: frozenset[str] = frozenset(
    {
        ".jpg",
        ".jpeg",
        ".jpe",
        ".jp2",
        ".png",
        ".webp",
        ".bmp",
        ".dib",
        ".tif",
        ".tiff",
        ".pbm",
        ".pgm",
        ".ppm",
        ".pxm",
        ".pnm",
        ".sr",
        ".ras",
        ".exr",
        ".hdr",
        ".pic",
        ".gif",
    }
)
"""File name extensions taken as images (what OpenCV reads, plus GIF through Pillow)."""


def normalize_query(text: str) -> str:
    """Lower case, with runs of spaces, underscores and hyphens made one space."""
    return re.sub(r"[\s_\-]+", " ", text).strip().lower()


@dataclass(frozen=True)
class FileLoader:
    """Picklable loader of one image file.

    Attributes:
        path: The file.
        max_pixels: Largest accepted width x height in [px].
        max_bytes: Largest accepted file size in [bytes].
    """

    path: str
    max_pixels: int = DEFAULT_MAX_PIXELS
    max_bytes: int = DEFAULT_MAX_BYTES

    def __call__(self) -> np.ndarray:
        try:
            size = os.path.getsize(self.path)
            if size > self.max_bytes:  # Refuse before reading it into memory.
                raise UnreadableImageError(
                    f"{self.path}: {size} bytes exceeds the cap of {self.max_bytes}."
                )
            with open(self.path, "rb") as f:
                data = f.read()
        except OSError as exc:
            raise UnreadableImageError(f"{self.path}: cannot read ({exc}).") from exc
        return decode_image(
            data, max_pixels=self.max_pixels, max_bytes=self.max_bytes, name=self.path
        )


class LocalFolderSource:
    """Images under a directory, any format OpenCV reads.

    Args:
        path: The directory.
        max_pixels: Largest accepted image in [px], checked from the header.
        max_bytes: Largest accepted file in [bytes].
        extensions: File name extensions taken as images (lower case, with the
            dot); other files are ignored (counted in a log line). Hidden files
            and folders (names starting with ".") are ignored.
        licence: Licence recorded for every image.
        attribution: Attribution recorded for every image.

    Raises:
        SourceError: When ``path`` is not an existing directory.
    """

    name = "folder"

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        max_pixels: int = DEFAULT_MAX_PIXELS,
        max_bytes: int = DEFAULT_MAX_BYTES,
        extensions: Iterable[str] = IMAGE_EXTENSIONS,
        licence: str = "unknown",
        attribution: str = "",
    ) -> None:
        self.path = Path(path).expanduser()
        if not self.path.is_dir():
            what = "is not a directory" if self.path.exists() else "does not exist"
            raise SourceError(f"Image folder {self.path} {what}.")
        if max_pixels <= 0 or max_bytes <= 0:
            raise ValueError(
                f"max_pixels and max_bytes must be positive. Got {max_pixels}, {max_bytes}."
            )
        self.max_pixels = int(max_pixels)
        self.max_bytes = int(max_bytes)
        self.extensions = frozenset(e.lower() for e in extensions)
        self.licence = licence
        self.attribution = attribution

    def __repr__(self) -> str:
        return f"LocalFolderSource({str(self.path)!r})"

    def subfolders(self) -> list[str]:
        """Names of the direct subfolders (the queries with a folder of their own)."""
        return sorted(
            p.name for p in self.path.iterdir() if p.is_dir() and not p.name.startswith(".")
        )

    def folder_for(self, query: str) -> Path:
        """The folder a query reads: a matching subfolder, else the whole directory."""
        wanted = normalize_query(query)
        for name in self.subfolders():
            if wanted and normalize_query(name) == wanted:
                return self.path / name
        return self.path

    def _files(self, root: Path) -> Iterator[Path]:
        ignored = 0
        for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
            dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
            for fname in sorted(filenames):
                if fname.startswith("."):
                    continue
                if os.path.splitext(fname)[1].lower() in self.extensions:
                    yield Path(dirpath) / fname
                else:
                    ignored += 1
        if ignored:
            logger.info("%s: ignored %d files without an image extension.", root, ignored)

    def search(self, query: str, limit: int) -> Iterator[ImageRecord]:
        """Yield at most ``limit`` image records for ``query``.

        Args:
            query: A keyword; picks the subfolder of that name (case, spaces,
                underscores and hyphens do not matter) when there is one.
            limit: Most records to yield.

        Yields:
            Records with ``source="folder"``, ``id`` the path relative to the
            source's directory (POSIX form), and metadata ``path`` and
            ``fingerprint`` (``"<size>:<mtime in ns>"``).
        """
        if limit < 0:
            raise ValueError(f"limit must be >= 0. Got {limit}.")
        if limit == 0:
            return
        root = self.folder_for(query)
        count = 0
        for file in self._files(root):
            rel = file.relative_to(self.path).as_posix()
            try:
                st = file.stat()
                fingerprint = f"{st.st_size}:{st.st_mtime_ns}"
            except OSError:  # Gone or unreadable: the loader will say so, as a skip.
                fingerprint = None
            yield ImageRecord(
                id=rel,
                source=self.name,
                loader=FileLoader(str(file), self.max_pixels, self.max_bytes),
                licence=self.licence,
                attribution=self.attribution,
                url=file.resolve().as_uri(),
                # The fingerprint makes the extraction redo a file replaced under the
                # same name (it keys "already done" together with the id).
                metadata={"path": str(file), "fingerprint": fingerprint},
            )
            count += 1
            if count >= limit:
                return
