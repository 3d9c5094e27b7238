"""Tests of humanoid_pose.images.sources.folder: query folders, ordering, bad files."""

from __future__ import annotations

import pickle
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from humanoid_pose.errors import SourceError
from humanoid_pose.images.sources import ImageSource, UnreadableImageError, get_source
from humanoid_pose.images.sources.folder import FileLoader, LocalFolderSource, normalize_query


def png_header(width: int, height: int) -> bytes:
    """A PNG whose header claims width x height, with a tiny (bogus) body."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + chunk(b"IEND", b"")
    )


def write_bad_files(folder: Path, good_jpeg: bytes) -> dict[str, str]:
    """Corrupt, empty, non-image and huge-header files; returns name -> expected reason."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "empty.jpg").write_bytes(b"")
    (folder / "truncated.jpg").write_bytes(good_jpeg[: len(good_jpeg) // 2])
    (folder / "garbage.jpg").write_bytes(np.random.default_rng(0).bytes(5000))
    (folder / "html.png").write_text("<html><body>not an image</body></html>")
    (folder / "bomb.png").write_bytes(png_header(100_000, 100_000))
    (folder / "huge.png").write_bytes(png_header(8000, 6000))
    return {
        "empty.jpg": "empty file",
        "truncated.jpg": "truncated",
        "garbage.jpg": "not a decodable image",
        "html.png": "not a decodable image",
        "bomb.png": "refused",
        "huge.png": "exceeds the cap of 40000000 px",
    }


@pytest.fixture
def tree(tmp_path) -> Path:
    image = np.zeros((40, 30, 3), np.uint8)
    image[:, :, 0] = 255  # red in RGB
    ok, jpeg = cv2.imencode(".png", image[:, :, ::-1])
    for rel in (
        "Tree_Pose/b.png",
        "Tree_Pose/a.png",
        "Tree_Pose/deep/c.png",
        "other/x.png",
        "top.png",
        ".hidden/h.png",
        "Tree_Pose/.h.png",
    ):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(jpeg.tobytes())
    (tmp_path / "Tree_Pose" / "notes.txt").write_text("ignored")
    return tmp_path


def test_is_an_image_source(tree):
    src = LocalFolderSource(tree)
    assert isinstance(src, ImageSource) and src.name == "folder"
    assert isinstance(get_source(f"folder:{tree}"), LocalFolderSource)


@pytest.mark.parametrize("query", ["tree pose", "TREE-POSE", "tree_pose", " Tree  Pose "])
def test_query_subfolder(tree, query):
    ids = [r.id for r in LocalFolderSource(tree).search(query, 10)]
    assert ids == ["Tree_Pose/a.png", "Tree_Pose/b.png", "Tree_Pose/deep/c.png"]


def test_unmatched_query_reads_everything_sorted(tree):
    ids = [r.id for r in LocalFolderSource(tree).search("warrior", 10)]
    # A folder's files (sorted) come before its subfolders (sorted), recursively.
    assert ids == [
        "top.png",
        "Tree_Pose/a.png",
        "Tree_Pose/b.png",
        "Tree_Pose/deep/c.png",
        "other/x.png",
    ]


def test_limit(tree):
    src = LocalFolderSource(tree)
    assert len(list(src.search("warrior", 2))) == 2
    assert list(src.search("warrior", 0)) == []
    with pytest.raises(ValueError):
        list(src.search("warrior", -1))


def test_records_load_and_pickle(tree):
    [rec, *_] = LocalFolderSource(tree, licence="CC0", attribution="me").search("tree pose", 1)
    again = pickle.loads(pickle.dumps(rec))
    image = again.load()
    assert image.shape == (40, 30, 3) and image.dtype == np.uint8
    assert (image[..., 0] == 255).all() and (image[..., 1:] == 0).all()  # RGB, not BGR.
    assert rec.provenance() == {
        "id": "Tree_Pose/a.png",
        "source": "folder",
        "url": (tree / "Tree_Pose/a.png").resolve().as_uri(),
        "licence": "CC0",
        "attribution": "me",
    }


def test_missing_folder(tmp_path):
    with pytest.raises(SourceError, match="does not exist"):
        LocalFolderSource(tmp_path / "nope")
    (tmp_path / "file").write_text("x")
    with pytest.raises(SourceError, match="not a directory"):
        LocalFolderSource(tmp_path / "file")


def test_bad_files_raise_unreadable_with_reason(tmp_path, real_people_dir):
    good = next(iter(sorted(real_people_dir.glob("*.jpg")))).read_bytes()
    expected = write_bad_files(tmp_path / "bad", good)
    records = {r.id.split("/")[-1]: r for r in LocalFolderSource(tmp_path).search("bad", 100)}
    assert set(records) == set(expected)
    for name, reason in expected.items():
        with pytest.raises(UnreadableImageError, match=reason):
            records[name].load()


def test_byte_cap_checked_before_reading(tmp_path):
    (tmp_path / "big.png").write_bytes(png_header(10, 10) + b"\0" * 2000)
    [rec] = LocalFolderSource(tmp_path, max_bytes=1000).search("", 5)
    with pytest.raises(UnreadableImageError, match="exceeds the cap of 1000"):
        rec.load()
    with pytest.raises(UnreadableImageError, match="cannot read"):
        FileLoader(str(tmp_path / "gone.png"))()


def test_normalize_query():
    assert normalize_query("  Tree__pose-Yoga ") == "tree pose yoga"


def test_the_source_registry_builds_every_kind_and_takes_new_ones(tmp_path):
    """get_source and the run's open_source read one table (SOURCE_KINDS): a kind
    registered from outside is a spec like the built-in ones, with its run settings."""
    from humanoid_pose.errors import UnknownNameError
    from humanoid_pose.images.sources import (
        SOURCE_KINDS,
        SOURCE_SPECS,
        open_source,
        register_source,
        source_specs,
    )

    assert SOURCE_SPECS == ("library", "folder:PATH", "coco:PATH", "openverse", "wikimedia")
    folder = open_source(f"folder:{tmp_path}", seed=0, cache_dir=tmp_path)
    assert isinstance(folder, LocalFolderSource)
    web = open_source("openverse", seed=0, cache_dir=tmp_path)  # Downloads beside the run's.
    assert Path(web.client.settings.cache_dir) == tmp_path / "web"
    for spec in ("folder", "library:x", "nowhere"):
        with pytest.raises(UnknownNameError, match="folder:PATH"):
            get_source(spec)
    seen = []

    def build(path, **kwargs):
        seen.append((path, kwargs))
        return LocalFolderSource(path)

    register_source("shelf", build, takes_path=True, run_settings=lambda s, c: {"seed": s})
    try:
        assert "shelf:PATH" in source_specs()
        assert isinstance(open_source(f"shelf:{tmp_path}", seed=7, cache_dir=tmp_path), ImageSource)
        assert seen == [(str(tmp_path), {"seed": 7})]
        with pytest.raises(ValueError, match="registered already"):
            register_source("shelf", build)
    finally:
        SOURCE_KINDS.pop("shelf")
    with pytest.raises(ValueError, match="identifier"):
        register_source("two words", build)
