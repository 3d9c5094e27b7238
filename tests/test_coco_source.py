"""Tests of humanoid_pose.images.sources.coco: COCO-17 -> 14 keypoints, records, extraction."""

from __future__ import annotations

import functools
import json
import logging

import numpy as np
import pytest

from humanoid_pose.errors import InvalidKeypointsError, SourceError
from humanoid_pose.images.estimation import BlazePoseEstimator
from humanoid_pose.images.extraction import ANNOTATION_ESTIMATOR, extract_poses
from humanoid_pose.images.posedb import PoseDatabase
from humanoid_pose.images.sources import ImageSource, UnreadableImageError, get_source
from humanoid_pose.images.sources.coco import COCO_KEYPOINTS, CocoKeypointSource, coco_to_keypoints
from tests.utils import kp


def _coco(points: dict[str, tuple[float, float, int]]) -> list[float]:
    flat = []
    for name in COCO_KEYPOINTS:
        flat.extend(points.get(name, (0.0, 0.0, 0)))
    return flat


_FULL = {name: (10.0 + 3 * i, 20.0 + 5 * i, 2) for i, name in enumerate(COCO_KEYPOINTS)}


def _dataset() -> dict:
    partial = dict(_FULL)
    partial.pop("left_ear")
    partial["right_ear"] = (50.0, 60.0, 1)
    few = {"nose": (5.0, 5.0, 2), "left_hip": (6.0, 9.0, 2)}
    return {
        "licenses": [{"id": 4, "name": "CC BY 2.0", "url": "https://creativecommons.org/by/2.0"}],
        "categories": [{"id": 1, "name": "person", "keypoints": list(COCO_KEYPOINTS)}],
        "images": [
            {
                "id": 1,
                "file_name": "tree_pose/a.jpg",
                "width": 640,
                "height": 480,
                "license": 4,
                "flickr_url": "http://example.org/a.jpg",
            },
            {"id": 2, "file_name": "b.jpg", "width": 320, "height": 240},
            {"id": 3, "file_name": "Tree-Pose/c.jpg", "width": 100, "height": 100},
            {"id": 4, "file_name": "d.jpg"},  # no size: skipped with a log line
        ],
        "annotations": [
            {"id": 10, "image_id": 1, "category_id": 1, "keypoints": _coco(few)},
            {"id": 11, "image_id": 1, "category_id": 1, "keypoints": _coco(_FULL)},
            {"id": 12, "image_id": 2, "category_id": 1, "keypoints": _coco(partial)},
            {"id": 13, "image_id": 2, "category_id": 1, "keypoints": [1, 2, 3]},  # malformed
            {"id": 14, "image_id": 2, "category_id": 1, "keypoints": _coco(_FULL), "iscrowd": 1},
        ],
    }


@pytest.fixture
def coco_file(tmp_path):
    path = tmp_path / "person_keypoints.json"
    path.write_text(json.dumps(_dataset()))
    return path


def test_mapping_known_answer():
    xy, conf = coco_to_keypoints(_coco(_FULL))
    full = {name: np.array(v[:2]) for name, v in _FULL.items()}
    np.testing.assert_allclose(xy[kp("head")], (full["left_ear"] + full["right_ear"]) / 2)
    np.testing.assert_allclose(xy[kp("neck")], (full["left_shoulder"] + full["right_shoulder"]) / 2)
    for name in ("left_wrist", "right_knee", "left_ankle", "right_shoulder"):
        np.testing.assert_allclose(xy[kp(name)], full[name])
    np.testing.assert_array_equal(conf, np.ones(14))


def test_mapping_head_fallbacks_and_visibility():
    one_ear = dict(_FULL)
    one_ear.pop("left_ear")
    one_ear["right_ear"] = (50.0, 60.0, 1)
    xy, conf = coco_to_keypoints(_coco(one_ear))
    np.testing.assert_allclose(xy[kp("head")], [50, 60])
    assert conf[kp("head")] == 0.5
    no_ear = {k: v for k, v in _FULL.items() if not k.endswith("ear")}
    xy, _ = coco_to_keypoints(_coco(no_ear))
    np.testing.assert_allclose(xy[kp("head")], _FULL["nose"][:2])
    bare = {k: v for k, v in no_ear.items() if k not in ("nose", "left_shoulder")}
    xy, conf = coco_to_keypoints(_coco(bare))
    assert np.isnan(xy[[kp("head"), kp("neck"), kp("left_shoulder")]]).all()
    assert conf[kp("neck")] == 0 and conf[kp("right_shoulder")] == 1
    with pytest.raises(InvalidKeypointsError, match="51"):
        coco_to_keypoints([1, 2, 3])
    with pytest.raises(InvalidKeypointsError, match="0, 1 or 2"):
        coco_to_keypoints([0.0, 0.0, 7.0] * 17)


def test_records(coco_file, caplog):
    src = CocoKeypointSource(coco_file)
    assert isinstance(src, ImageSource) and src.name == "coco"
    assert isinstance(get_source(f"coco:{coco_file}"), CocoKeypointSource)
    with caplog.at_level(logging.WARNING):
        records = list(src.search("anything", 10))
    assert [r.id for r in records] == [
        "person_keypoints/1",
        "person_keypoints/2",
        "person_keypoints/3",
    ]
    assert "image 4" in caplog.text and "annotation 13" in caplog.text
    first = records[0]
    dets = first.metadata["detections"]
    assert len(dets) == 2 and dets[0].present.all()  # Most labelled person first.
    assert dets[1].present.sum() == 2 and dets[0].image_size == (640, 480)
    assert first.licence == "CC BY 2.0" and first.url == "http://example.org/a.jpg"
    assert first.metadata["content_hash"].startswith("coco:")
    assert len(records[1].metadata["detections"]) == 1  # crowd and malformed dropped
    assert records[2].metadata["detections"] == ()
    with pytest.raises(UnreadableImageError, match="missing"):
        first.load()
    hashes = {r.metadata["content_hash"] for r in records}
    assert len(hashes) == 3
    again = list(CocoKeypointSource(coco_file).search("x", 10))
    assert [r.metadata["content_hash"] for r in again] == [
        r.metadata["content_hash"] for r in records
    ]


def test_query_picks_folder(coco_file):
    ids = [r.id for r in CocoKeypointSource(coco_file).search("Tree Pose", 10)]
    assert ids == ["person_keypoints/1", "person_keypoints/3"]
    assert len(list(CocoKeypointSource(coco_file).search("Tree Pose", 1))) == 1


def test_folder_of_files(tmp_path):
    (tmp_path / "tree_pose.json").write_text(json.dumps(_dataset()))
    src = CocoKeypointSource(tmp_path)
    assert len(list(src.search("TREE-pose", 10))) == 2
    with pytest.raises(SourceError, match="Available: tree_pose"):
        list(src.search("warrior", 10))


def test_bad_files(tmp_path):
    with pytest.raises(SourceError, match="does not exist"):
        CocoKeypointSource(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SourceError, match="Cannot read"):
        list(CocoKeypointSource(bad).search("", 1))
    bad.write_text("[]")
    with pytest.raises(SourceError, match="needs 'images'"):
        list(CocoKeypointSource(bad).search("", 1))
    data = _dataset()
    data["categories"][0]["keypoints"] = ["a", "b"]
    bad.write_text(json.dumps(data))
    with pytest.raises(SourceError, match="expected COCO-17"):
        list(CocoKeypointSource(bad).search("", 1))


def test_extraction_stores_annotations_without_estimating(coco_file, tmp_path):
    image_dir = coco_file.parent / "tree_pose"
    image_dir.mkdir()
    (image_dir / "a.jpg").write_bytes(b"")  # present, yet never read
    db = PoseDatabase(tmp_path / "p.sqlite")
    factory = functools.partial(BlazePoseEstimator, small_person_search=False)
    records = list(CocoKeypointSource(coco_file).search("", 10))
    summary = extract_poses(records, factory, db, workers=0, progress=False, tag="coco")
    assert (summary.annotated, summary.estimated, summary.with_person, summary.no_person) == (
        3,
        0,
        2,
        1,
    )
    poses = db.query(estimator=ANNOTATION_ESTIMATOR, tag="coco")
    assert len(poses) == 3 and list(poses.ranks).count(0) == 2
    assert set(poses.licences) <= {"CC BY 2.0", "unknown"}
    [row] = np.flatnonzero(
        (poses.content_hashes == records[0].metadata["content_hash"]) & (poses.ranks == 0)
    )
    np.testing.assert_array_equal(
        poses.keypoints[row], records[0].metadata["detections"][0].keypoints
    )
    db.close()
