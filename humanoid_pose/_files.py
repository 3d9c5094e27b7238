"""Files of a run folder written and read without following planted symlinks.

A run folder may hold links someone else put there (a ``figures/pca.png`` pointing
at a file to overwrite, a ``still.png`` pointing at a file to leak into the report).
Every file is written to a fresh temporary file in its own folder and renamed over
its name with :func:`os.replace`, which replaces a link instead of writing through
it; a file embedded in a report is opened with ``O_NOFOLLOW`` and must be a regular
file.
"""

from __future__ import annotations

import os
import secrets
import shutil
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = [
    "permissions",
    "real_directory",
    "read_regular_file",
    "remove_entry",
    "replace_atomically",
    "write_png",
]


def _umask() -> int:
    """The process's umask, read without changing it.

    ``os.umask`` can only be read by setting it, and while it is 0 a file another
    thread creates (a download, a worker's cache entry) is world-writable; Linux
    says it in ``/proc/self/status``. Elsewhere the set-and-restore is the only way.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o077)  # Never 0: the window leaves new files private, not open.
    os.umask(mask)
    return mask


def permissions(mode: int) -> int:
    """``mode`` less the process's umask: what ``open`` or ``mkdir`` would have given."""
    return mode & ~_umask()


def _exclusive_file(folder: Path, prefix: str, suffix: str) -> Path:
    """A new empty file with a random name in ``folder``, created with ``O_EXCL`` (never
    an existing file or link) and mode 0666 less the umask, as ``open`` gives."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    for _ in range(100):
        name = folder / f"{prefix}{secrets.token_hex(8)}{suffix}"
        try:
            os.close(os.open(name, flags, 0o666))
        except FileExistsError:
            continue
        return name
    raise FileExistsError(f"No free temporary name in {folder}.")


@contextmanager
def replace_atomically(path: str | Path, *, durable: bool = False) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; renamed over ``path`` on success.

    The temporary file is created exclusively (a random name, never an existing
    file or link) in ``path``'s folder, so the rename is atomic and a symlink at
    ``path`` is replaced, its target untouched; its mode is what ``open`` would
    give (0666 less the umask). On an error the temporary file is removed and
    ``path`` is left as it was.

    Args:
        path: The file to write.
        durable: fsync the file before the rename (a cache entry that must survive
            a crash whole or not at all).

    Yields:
        The temporary file's path (same suffix as ``path``, for writers that go
        by the extension).
    """
    path = Path(path)
    tmp = _exclusive_file(path.parent, f".{path.name}.", path.suffix)
    try:
        yield tmp
        if durable:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_regular_file(path: str | Path, *, max_bytes: int, signature: bytes = b"") -> bytes | None:
    """The bytes of ``path`` if it is a regular file (not a link), else None.

    Args:
        path: The file to read.
        max_bytes: Largest size accepted [bytes]; a larger file gives None.
        signature: Bytes the file must start with (e.g. PNG's eight).

    Returns:
        The content, or None for a symlink, a device, a FIFO, a folder, a missing
        file, one over ``max_bytes`` or one without ``signature``.
    """
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(path, flags)
    except OSError:  # A link (ELOOP), missing, unreadable.
        return None
    with os.fdopen(fd, "rb") as fh:
        info = os.fstat(fh.fileno())
        if not stat.S_ISREG(info.st_mode) or info.st_size > max_bytes:
            return None
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes or not data.startswith(signature):
        return None
    return data


def remove_entry(path: str | Path) -> None:
    """Remove a file, a link (never its target) or a folder tree; nothing if absent."""
    path = Path(path)
    try:
        info = path.lstat()
    except FileNotFoundError:
        return
    if stat.S_ISDIR(info.st_mode):
        shutil.rmtree(path)
    else:
        path.unlink()


def real_directory(path: str | Path) -> Path:
    """``path`` as a real folder: a link or a file there is removed, then it is created.

    Args:
        path: The folder.

    Returns:
        ``path``, a folder that is not a symlink.
    """
    path = Path(path)
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        path.unlink()
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_png(image_rgb, path: str | Path) -> bool:
    """Write an (H, W, 3) uint8 RGB image as a PNG file; False if it cannot be encoded.

    OpenCV encodes and Python writes: ``cv2.imwrite`` takes the path as a C string
    and crashed the process (SIGSEGV, after the whole run) on a folder name that
    is not UTF-8; Python's ``open`` takes any name the file system does.
    """
    import cv2  # OpenCV is heavy: imported only where a PNG is written.
    import numpy as np

    ok, data = cv2.imencode(".png", np.ascontiguousarray(np.asarray(image_rgb)[:, :, ::-1]))
    if not ok:
        return False
    with open(path, "wb") as fh:
        fh.write(data.tobytes())
    return True
