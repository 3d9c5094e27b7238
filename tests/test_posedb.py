"""Tests of humanoid_pose.images.posedb: round trips, queries, export, durability."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from humanoid_pose.images.detection import PoseDetection
from humanoid_pose.images.posedb import (
    PoseDatabase,
    PoseDatabaseError,
    StoredResult,
    open_read_only,
    unloadable_hash,
)
from tests.utils import STANDING_2D


def _det(shift: float, score: float = 0.9, world: bool = True) -> PoseDetection:
    kp = STANDING_2D + shift
    kp[6] = np.nan  # left wrist missing
    conf = np.linspace(0.5, 1.0, 14)
    w = np.arange(42, dtype=float).reshape(14, 3) / 10 if world else None
    return PoseDetection(kp, conf, (640, 480), w, score, "full_frame")


def _prov(i: int, source: str = "folder") -> dict:
    return {
        "id": f"img{i}.jpg",
        "source": source,
        "url": f"file:///x/img{i}.jpg",
        "licence": "CC0",
        "attribution": f"me {i}",
    }


@pytest.fixture
def db(tmp_path):
    with PoseDatabase(tmp_path / "sub" / "poses.sqlite") as d:
        yield d


def _fill(db: PoseDatabase) -> None:
    db.add_result(StoredResult("h0", "est", "1", "ok", (640, 480), (_det(0), _det(100, 0.5))))
    db.add_result(StoredResult("h1", "est", "1", "no_person", (640, 480), ()))
    db.add_result(StoredResult("h2", "est", "1", "ok", (640, 480), (_det(7, world=False),)))
    db.add_result(StoredResult("h2", "est", "2", "ok", (640, 480), (_det(9),)))
    db.add_result(
        StoredResult(
            unloadable_hash("folder", "bad.jpg"),
            "est",
            "1",
            "skipped: unreadable image: empty file.",
            None,
            (),
        )
    )
    db.add_record(_prov(0), "h0", tag="walk")
    db.add_record(_prov(1), "h1", tag="walk")
    db.add_record(_prov(2), "h2", tag="run")
    db.add_record(_prov(3, "library"), "h2", tag="walk")  # Same content, other record.
    db.commit()


def test_round_trip(db):
    _fill(db)
    got = db.get("h0", "est", "1")
    assert got.status == "ok" and got.image_size == (640, 480) and len(got.detections) == 2
    for a, b in zip(got.detections, (_det(0), _det(100, 0.5))):
        np.testing.assert_array_equal(a.keypoints, b.keypoints)  # NaN where missing too.
        np.testing.assert_array_equal(a.confidence, b.confidence)
        np.testing.assert_array_equal(a.world_keypoints, b.world_keypoints)
        assert a.score == b.score and a.stage == b.stage
    assert db.get("h2", "est", "1").detections[0].world_keypoints is None
    assert db.get("h9", "est", "1") is None
    assert db.status("h1", "est", "1") == "no_person"
    assert db.record_status("folder", "img1.jpg", "est", "1") == ("h1", "no_person")
    assert db.record_status("folder", "img1.jpg", "est", "2") is None
    assert len(db) == 5
    assert db.estimators() == [("est", "1"), ("est", "2")]
    assert db.counts("est", "1") == {
        "ok": 2,
        "no_person": 1,
        "skipped: unreadable image: empty file.": 1,
    }


def test_replacing_a_result_drops_old_detections(db):
    db.add_result(StoredResult("h0", "est", "1", "ok", (640, 480), (_det(0), _det(5))))
    db.add_result(StoredResult("h0", "est", "1", "no_person", (640, 480), ()))
    assert db.get("h0", "est", "1").detections == ()
    assert len(db.query()) == 0


def test_query_filters(db):
    _fill(db)
    everything = db.query()
    assert len(everything) == 4  # 2 for h0, 1 for h2 v1, 1 for h2 v2
    assert everything.keypoints.shape == (4, 14, 2)
    assert everything.world_keypoints.shape == (4, 14, 3)
    v1 = db.query(estimator="est", version="1")
    assert list(v1.content_hashes) == ["h0", "h0", "h2"] and list(v1.ranks) == [0, 1, 0]
    np.testing.assert_array_equal(v1.keypoints[1], _det(100).keypoints)
    assert np.isnan(v1.world_keypoints[2]).all()  # No 3D from that detection.
    assert list(db.query(version="1", min_score=0.6).content_hashes) == ["h0", "h2"]
    assert list(db.query(version="1", top_only=True).ranks) == [0, 0]
    walk = db.query(version="1", tag="walk")
    assert list(walk.content_hashes) == ["h0", "h0", "h2"]  # h2 via the library record.
    assert list(db.query(version="1", tag="run").content_hashes) == ["h2"]
    assert len(db.query(tag="nothing")) == 0
    assert list(db.query(version="1", source="library").content_hashes) == ["h2"]
    assert list(db.query(version="1", source="folder", record_ids=["img0.jpg"]).ranks) == [0, 1]
    # Provenance is that of the first record seen with the content.
    assert v1.record_ids[0] == "img0.jpg" and v1.licences[0] == "CC0"
    assert v1.attributions[2] == "me 2" and v1.urls[2] == "file:///x/img2.jpg"
    assert list(v1.estimators) == ["est/1"] * 3
    np.testing.assert_array_equal(v1.image_sizes, [[640, 480]] * 3)


def test_provenance_is_a_record_the_query_asked_for(db):
    """The same image under another id (a copy, a link, another source) must not
    stand in for the queried record: the pipeline maps detections to its records
    by id (seen: a folder of links to photos estimated before under their own
    names gave every detection the old id, and the run lost its provenance)."""
    _fill(db)  # h2 is img2.jpg (folder, run) and img3.jpg (library, walk).
    assert list(db.query(version="1", source="library").record_ids) == ["img3.jpg"]
    assert list(db.query(version="1", source="library").sources) == ["library"]
    assert list(db.query(version="1", record_ids=["img3.jpg"]).record_ids) == ["img3.jpg"]
    assert list(db.query(version="1", tag="walk").record_ids) == [
        "img0.jpg",
        "img0.jpg",
        "img3.jpg",
    ]
    # Without a filter, the first record seen with the content.
    assert list(db.query(version="1").record_ids) == ["img0.jpg", "img0.jpg", "img2.jpg"]


def test_query_many_record_ids(db):
    for i in range(40_000):  # More than SQLite's cap on bound variables.
        db.add_record(_prov(i), f"h{i % 3}")
    db.add_result(StoredResult("h0", "est", "1", "ok", (640, 480), (_det(0),)))
    ids = [f"img{i}.jpg" for i in range(40_000)]
    assert len(db.query(record_ids=ids)) == 1
    assert len(db.query(record_ids=ids[1:2])) == 0  # img1 -> h1, no result
    assert len(db.query(record_ids=[])) == 0


def test_export_npz(db, tmp_path):
    """Known answer: the file holds, row by row, the three version-1 detections _fill
    stored (h0's two people, then h2's one), with the provenance of each content's
    first record, as written out here by hand."""
    _fill(db)
    path = db.export_npz(tmp_path / "out" / "poses", version="1")
    assert path.name == "poses.npz"
    keypoints = np.stack([STANDING_2D + 0.0, STANDING_2D + 100.0, STANDING_2D + 7.0])
    keypoints[:, 6] = np.nan  # The left wrist _det leaves out.
    world = np.arange(42, dtype=float).reshape(14, 3) / 10
    want = {
        "keypoints": keypoints,
        "confidence": np.tile(np.linspace(0.5, 1.0, 14), (3, 1)),
        "world_keypoints": np.stack([world, world, np.full((14, 3), np.nan)]),
        "scores": [0.9, 0.5, 0.9],
        "image_sizes": [[640, 480]] * 3,
        "ranks": [0, 1, 0],
        "content_hashes": ["h0", "h0", "h2"],
        "estimators": ["est/1"] * 3,
        "sources": ["folder"] * 3,  # h2's first record is img2 (folder), not the library's.
        "record_ids": ["img0.jpg", "img0.jpg", "img2.jpg"],
        "urls": ["file:///x/img0.jpg", "file:///x/img0.jpg", "file:///x/img2.jpg"],
        "licences": ["CC0"] * 3,
        "attributions": ["me 0", "me 0", "me 2"],
    }
    with np.load(path, allow_pickle=False) as data:  # Plain arrays, no pickled objects.
        assert sorted(data.files) == sorted(want)
        for name, expected in want.items():
            np.testing.assert_array_equal(data[name], expected, err_msg=name)
    # The filters are the query's: one tag, one row.
    with np.load(db.export_npz(tmp_path / "run.npz", version="1", tag="run")) as data:
        assert list(data["content_hashes"]) == ["h2"] and list(data["record_ids"]) == ["img2.jpg"]


def test_empty_query_shapes(db):
    q = db.query()
    assert q.keypoints.shape == (0, 14, 2) and q.image_sizes.shape == (0, 2)


def test_uncommitted_work_is_lost_committed_kept(tmp_path):
    path = tmp_path / "p.sqlite"
    db = PoseDatabase(path)
    db.add_result(StoredResult("a", "est", "1", "ok", (10, 10), (_det(0),)))
    db.commit()
    db.add_result(StoredResult("b", "est", "1", "ok", (10, 10), (_det(0),)))
    # A reader in another connection (as a worker would) sees only committed rows.
    ro = open_read_only(path)
    assert ro.execute("SELECT content_hash FROM results").fetchall() == [("a",)]
    with pytest.raises(sqlite3.OperationalError):
        ro.execute("DELETE FROM results")
    ro.close()
    db._conn.close()  # A crash: no commit, no close.
    db._conn = None
    with PoseDatabase(path) as again:
        assert again.status("a", "est", "1") == "ok"
        assert again.status("b", "est", "1") is None
        mode = again._conn.execute("PRAGMA journal_mode").fetchone()[0]
        assert mode == "wal"


def test_not_a_database(tmp_path):
    bad = tmp_path / "bad.sqlite"
    bad.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(PoseDatabaseError, match="Cannot open"):
        PoseDatabase(bad)


def test_unknown_schema(tmp_path):
    path = tmp_path / "p.sqlite"
    PoseDatabase(path).close()
    con = sqlite3.connect(path)
    con.execute("UPDATE meta SET value='99' WHERE key='schema'")
    con.commit()
    con.close()
    with pytest.raises(PoseDatabaseError, match="schema version 99"):
        PoseDatabase(path)


def test_unloadable_hash_is_stable_and_distinct():
    assert unloadable_hash("folder", "a") == unloadable_hash("folder", "a")
    assert unloadable_hash("folder", "a") != unloadable_hash("coco", "a")
    assert unloadable_hash("folder", "a").startswith("unloadable:")


@pytest.mark.parametrize(
    "module",
    [
        "humanoid_pose.images.estimation",
        "humanoid_pose.images.posedb",
        "humanoid_pose.images.extraction",
        "humanoid_pose.images.sources.folder",
        "humanoid_pose.images.sources.coco",
    ],
)
def test_all_names_resolve(module):
    import importlib

    mod = importlib.import_module(module)
    missing = [name for name in mod.__all__ if not hasattr(mod, name)]
    assert not missing, f"{module}.__all__ lists undefined names {missing}"


def test_version_1_database_is_migrated(tmp_path):
    path = tmp_path / "old.sqlite"
    PoseDatabase(path).close()
    con = sqlite3.connect(path)  # Make it look like a version-1 file.
    con.executescript(
        "ALTER TABLE records DROP COLUMN fingerprint; UPDATE meta SET value='1' WHERE key='schema';"
    )
    con.close()
    with PoseDatabase(path) as db:
        db.add_record({"source": "s", "id": "i"}, "h", fingerprint="f")
        assert db._conn.execute("SELECT value FROM meta").fetchone()[0] == "2"
