"""Images from a local folder.

``LocalFolderSource("/data/photos").search("tree pose", 100)`` yields the images
under ``/data/photos/tree_pose/`` (or ``Tree-Pose/``, ...) when such a subfolder
exists, else (with a warning when there are subfolders, none of them the
query's) every image under ``/data/photos``, recursively: a folder's files in
sorted order, then its subfolders in sorted order. Only regular files (or links
to them) are images: a FIFO, a device or a socket with an image's name is left
out with a warning. Files are only read when a record is loaded, in the worker
that estimates it, and never more than the byte cap + 1: an empty, corrupt,
truncated, non-image or oversized file then raises
:class:`~humanoid_pose.images.sources.base.UnreadableImageError`, which the extraction
stage logs and stores as a skip.

File names need not be UTF-8: a record's id shows undecodable bytes as ``\\xNN``
(so it can be stored and printed), its loader keeps the real name.

A record's fingerprint is the file's identity and version: device, inode, size,
modification and change time. Two folders with the same file names, sizes and
mtimes (unpacked from archives) therefore never share cached poses, and a file
rewritten in place under its old mtime is read again (its change time moved);
a fingerprint that changed without the pixels changing costs a load, not an
estimate (the extraction finds the pixels' hash in the pose database).
"""

from __future__ import annotations

import logging
import os
import re
import stat
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from humanoid_pose.errors import SourceError
from humanoid_pose.images.sources.base import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_PIXELS,
    FINGERPRINT_KEY,
    ImageRecord,
    UnreadableImageError,
    decode_image,
)

__all__ = [
    "LocalFolderSource",
    "FileLoader",
    "IMAGE_EXTENSIONS",
    "normalize_query",
    "printable_path",
]

logger = logging.getLogger(__name__)

_SHOWN_SUBFOLDERS = 10  # Subfolders named in the no-match warning.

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
        name = printable_path(self.path)
        try:
            # Refused before opening: opening a device can have effects of its own,
            # and opening a FIFO waits for a writer.
            _check_regular(os.stat(self.path), name)
            fd = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
            with os.fdopen(fd, "rb") as f:
                st = os.fstat(f.fileno())  # The file actually opened (it may have been swapped).
                _check_regular(st, name)
                if st.st_size > self.max_bytes:  # Refuse before reading it into memory.
                    raise UnreadableImageError(
                        f"{name}: {st.st_size} bytes exceeds the cap of {self.max_bytes}."
                    )
                # Never more than the cap + 1, whatever the file grew to since.
                data = f.read(self.max_bytes + 1)
        except OSError as exc:
            reason = exc.strerror or type(exc).__name__  # Not str(exc): it repeats the name.
            raise UnreadableImageError(f"{name}: cannot read ({reason}).") from None
        return decode_image(data, max_pixels=self.max_pixels, max_bytes=self.max_bytes, name=name)


def printable_path(path: str | os.PathLike) -> str:
    """A path as valid UTF-8 text: undecodable bytes of its name shown as ``\\xNN``."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


_FILE_KINDS = (
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISDIR, "a directory"),
)


def _file_kind(mode: int) -> str:
    return next((kind for test, kind in _FILE_KINDS if test(mode)), "not a plain file")


def _check_regular(st: os.stat_result, name: str) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise UnreadableImageError(f"{name}: not a regular file ({_file_kind(st.st_mode)}).")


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
        """The folder a query reads: a matching subfolder, else the whole directory.

        The whole directory is read with a warning when it has subfolders but none
        for this query (a mistyped query, or a folder of other postures, would
        otherwise mix every posture silently).
        """
        wanted = normalize_query(query)
        names = self.subfolders()
        for name in names:
            if wanted and normalize_query(name) == wanted:
                return self.path / name
        if names:
            shown = ", ".join(printable_path(n) for n in names[:_SHOWN_SUBFOLDERS])
            more = (
                f" and {len(names) - _SHOWN_SUBFOLDERS} more"
                if len(names) > _SHOWN_SUBFOLDERS
                else ""
            )
            logger.warning(
                "%s has no subfolder matching %r (it has %s%s); reading every image under it.",
                printable_path(self.path),
                query,
                shown,
                more,
            )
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
            logger.info(
                "%s: ignored %d files without an image extension.", printable_path(root), ignored
            )

    def search(self, query: str, limit: int) -> Iterator[ImageRecord]:
        """Yield at most ``limit`` image records for ``query``.

        Args:
            query: A keyword; picks the subfolder of that name (case, spaces,
                underscores and hyphens do not matter) when there is one.
            limit: Most records to yield.

        Yields:
            Records with ``source="folder"``, ``id`` the path relative to the
            source's directory (POSIX form, undecodable bytes as ``\\xNN``), and
            metadata ``path`` and ``fingerprint`` (``"<size>:<mtime in ns>:<ctime
            in ns>:<device>:<inode>"``). FIFOs, devices and sockets are left out
            with a warning.
        """
        if limit < 0:
            raise ValueError(f"limit must be >= 0. Got {limit}.")
        if limit == 0:
            return
        root = self.folder_for(query)
        count = 0
        for file in self._files(root):
            rel = printable_path(file.relative_to(self.path).as_posix())
            try:
                st = file.stat()
            except OSError:  # Gone, dangling or unreadable: the loader will say so, as a skip.
                fingerprint = None
            else:
                if not stat.S_ISREG(st.st_mode):
                    logger.warning(
                        "Skipping %s: not a regular file (%s).", rel, _file_kind(st.st_mode)
                    )
                    continue
                # Which file (device, inode) in which version (size, mtime, and the
                # change time, which no one can set back): the extraction redoes a
                # record whose fingerprint changed (it keys "already done" with the id).
                fingerprint = (
                    f"{st.st_size}:{st.st_mtime_ns}:{st.st_ctime_ns}:{st.st_dev}:{st.st_ino}"
                )
            yield ImageRecord(
                id=rel,
                source=self.name,
                loader=FileLoader(str(file), self.max_pixels, self.max_bytes),
                licence=self.licence,
                attribution=self.attribution,
                url=file.resolve().as_uri(),
                metadata={"path": str(file), FINGERPRINT_KEY: fingerprint},
            )
            count += 1
            if count >= limit:
                return
