"""Tests of humanoid_pose.images.estimation: BlazePose on real photographs (against
hand-checked keypoints), small people (against the rendered library's exact 2D),
the 33 -> 14 landmark mapping, input validation."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from humanoid_pose.errors import EstimationError, InvalidKeypointsError
from humanoid_pose.images.detection import PoseDetection, PoseEstimator, validate_image
from humanoid_pose.images.estimation import (
    BLAZEPOSE_TO_KEYPOINTS,
    WORLD_FROM_BLAZEPOSE,
    BlazePoseEstimator,
    blazepose_to_keypoints,
)
from humanoid_pose.skeleton import KEYPOINTS, is_plausible
from tests.utils import kp, skip_or_fail_without_gl

# Real photographs against hand-checked keypoints (tests/data/real_people_keypoints.json,
# read to about +-5 px, hips +-10 px; how: its README). Measured, worst keypoint: 11 px
# on the four photos BlazePose gets right, 13 px for cam02_0 refined; the bounds are
# those plus 5 px, the readings' own uncertainty.
_REAL_TOL_PX = 16.0
_REFINED_TOL_PX = 18.0
# The least each photo must give (a better estimator passes too): every keypoint in
# place ("all"; the photos BlazePose gets right, measured within 16 px), left and right
# either way round ("all, either side"; cam02_1 is read as if seen from behind, within
# 5 px swapped), or the legs, hips, head and neck in place with the arms free
# ("body"; cam02_0's arms collapse onto the chest, 48-117 px off, the rest within 21 px).
_REAL_MINIMUM = {
    "pose2sim_cam01_0.jpg": "all",
    "pose2sim_cam01_1.jpg": "all",
    "pose2sim_cam01_2.jpg": "all",
    "pose2sim_cam02_0.jpg": "body",
    "pose2sim_cam02_1.jpg": "all, either side",
    "pose2sim_cam02_2.jpg": "all",
}
_BODY_TOL_PX = 25.0
_ARMS = [kp(f"{s}_{j}") for s in ("left", "right") for j in ("shoulder", "elbow", "wrist")]
# Small people rendered by the library, the truth its exact projected keypoints: a
# person shrunk to 110 px is missed by the full-frame pass and found by the tiles.
# Measured: median 0.8-1.8 px, worst keypoint 3.7 px (two postures, two places; 12 of
# 14 found for standing, whose left arm lies along its body); two people side by side:
# median 1.7 px, worst 4.3 px, all 14 found. Bounds: about 1.5x plus 0.5 px.
_SMALL_MEDIAN_TOL_PX = 3.0
_SMALL_WORST_TOL_PX = 6.0
_SMALL_LIBRARY = {"seed": 0, "strong": 1.0, "weak": 0.0, "outlier": 0.0}
_DATA = Path(__file__).resolve().parent / "data"


def _swap_sides(keypoints: np.ndarray) -> np.ndarray:
    """The same points with every left and right label exchanged."""
    names = [
        n.replace("left", "@").replace("right", "left").replace("@", "right") for n in KEYPOINTS
    ]
    return np.asarray(keypoints)[[kp(n) for n in names]]


@pytest.fixture(scope="module")
def estimator():
    est = BlazePoseEstimator()
    yield est
    est.close()


@pytest.fixture(scope="module")
def hand_checked() -> dict[str, np.ndarray]:
    """Hand-checked (14, 2) keypoints [px] per photo, NaN where not checked."""
    doc = json.loads((_DATA / "real_people_keypoints.json").read_text())
    assert tuple(doc["keypoints"]) == tuple(KEYPOINTS)
    return {
        name: np.array([[np.nan, np.nan] if pts[k] is None else pts[k] for k in KEYPOINTS])
        for name, pts in doc["photos"].items()
    }


def _read_rgb(path: Path) -> np.ndarray:
    return np.ascontiguousarray(cv2.imread(str(path))[:, :, ::-1])


def _photos(real_people_dir: Path) -> list[Path]:
    return sorted(real_people_dir.glob("*.jpg"))


def _distances(keypoints, truth) -> np.ndarray:
    """Per-keypoint distance [px]; NaN where the truth was not checked."""
    return np.linalg.norm(np.asarray(keypoints) - truth, axis=1)


def _small_person_canvas(image, truth, height_px, x0, y0, size=(640, 480)):
    """The person of ``image`` (keypoints ``truth`` [px]) cropped, shrunk to
    ``height_px`` and pasted at (x0, y0) on a background made from the image's
    top-left corner; the keypoints follow the same transform."""
    lo, hi = np.nanmin(truth, axis=0), np.nanmax(truth, axis=0)
    margin = 0.15 * (hi[1] - lo[1])
    lo = np.maximum(lo - margin, 0).astype(int)
    hi = np.minimum(hi + margin, [image.shape[1], image.shape[0]]).astype(int)
    scale = height_px / (hi[1] - lo[1])
    small = cv2.resize(
        image[lo[1] : hi[1], lo[0] : hi[0]], None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA
    )
    canvas = np.ascontiguousarray(cv2.resize(image[:80, :80], size))
    canvas[y0 : y0 + small.shape[0], x0 : x0 + small.shape[1]] = small
    return canvas, (truth - lo) * scale + [x0, y0]


def _library_person(query: str, index: int) -> tuple[np.ndarray, np.ndarray]:
    """A fully framed library image and its exact projected keypoints [px]."""
    from humanoid_pose.errors import RenderError
    from humanoid_pose.images.sources.library import RenderedLibrary

    record = RenderedLibrary(**_SMALL_LIBRARY).record(query, index)
    truth = record.metadata["ground_truth"]
    assert truth["framing"] == "full" and np.isfinite(truth["keypoints_2d"]).all(), record.id
    try:
        return record.load(), truth["keypoints_2d"]
    except RenderError as exc:  # No GL on this machine; CI has one.
        skip_or_fail_without_gl(f"cannot render: {exc}")


def test_is_a_pose_estimator(estimator):
    assert isinstance(estimator, PoseEstimator)
    assert estimator.name == "blazepose"
    assert "complexity=1" in estimator.version and "mediapipe-" in estimator.version


def test_real_photographs(estimator, real_people_dir, hand_checked):
    """Known answer on real people: a minimum quality per photo against hand-checked
    keypoints (found, plausible, upright, within the readings' uncertainty where
    BlazePose gets it right); an estimator that does better on a photo passes."""
    photos = _photos(real_people_dir)
    assert [p.name for p in photos] == sorted(_REAL_MINIMUM)
    for path in photos:
        image = _read_rgb(path)
        before = image.copy()
        dets = estimator.estimate(image)
        np.testing.assert_array_equal(image, before)  # Input left unmodified.
        assert len(dets) == 1, path.name
        det = dets[0]
        assert det.image_size == (image.shape[1], image.shape[0])
        assert det.present.all(), f"{path.name}: missing {np.flatnonzero(~det.present)}"
        assert np.all((det.confidence >= 0) & (det.confidence <= 1))
        assert is_plausible(det.keypoints), path.name
        k = det.keypoints  # Image y down: the head above the hips above the ankles.
        hips = 0.5 * (k[kp("left_hip"), 1] + k[kp("right_hip"), 1])
        assert k[kp("head"), 1] < hips < min(k[kp("left_ankle"), 1], k[kp("right_ankle"), 1])
        truth = hand_checked[path.name]
        err = _distances(k, truth)
        swapped = _distances(_swap_sides(k), truth)
        minimum = _REAL_MINIMUM[path.name]
        report = f"{path.name} ({minimum}): {np.round(err)} px, sides swapped {np.round(swapped)}"
        if minimum == "all":
            assert np.nanmax(err) <= _REAL_TOL_PX, report
        elif minimum == "all, either side":
            assert min(np.nanmax(err), np.nanmax(swapped)) <= _REAL_TOL_PX, report
        else:
            body = np.setdiff1d(np.arange(14), _ARMS)
            assert np.nanmax(err[body]) <= _BODY_TOL_PX, report
        # World keypoints in [m], z up, origin at mid-hip; a person is 1.2-2.2 m.
        world = det.world_keypoints
        assert world.shape == (14, 3)
        np.testing.assert_allclose(
            0.5 * (world[kp("left_hip")] + world[kp("right_hip")]), 0, atol=1e-9
        )
        assert world[kp("head")][2] > world[kp("neck")][2] > 0 > world[kp("left_ankle")][2]
        assert 1.0 < world[kp("head"), 2] - world[[kp("left_ankle"), kp("right_ankle")], 2].min()
        assert world[kp("head"), 2] < 2.2


def test_blank_frame_gives_no_detection(estimator):
    assert estimator.estimate(np.zeros((480, 640, 3), np.uint8)) == []
    noise = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    assert estimator.estimate(noise) == []


@pytest.mark.parametrize(("query", "index"), [("standing", 1), ("warrior ii", 2)])
def test_second_pass_finds_small_person(estimator, query, index):
    """A rendered person shrunk to 110 px in a 640x480 frame: missed by the full-frame
    pass, found by the tiles at the library's exact projected keypoints."""
    image, truth_full = _library_person(query, index)
    for x0, y0 in ((40, 300), (480, 40)):
        canvas, truth = _small_person_canvas(image, truth_full, 110, x0, y0)
        assert estimator.estimate_full_frame(canvas) == [], (x0, y0)
        dets = estimator.estimate(canvas)
        assert len(dets) == 1 and dets[0].stage == "tile", (x0, y0)
        err = _distances(dets[0].keypoints, truth)
        assert dets[0].present.sum() >= 12, f"{(x0, y0)}: {np.round(err, 1)} px"
        assert np.nanmedian(err) <= _SMALL_MEDIAN_TOL_PX, f"{(x0, y0)}: {np.round(err, 1)} px"
        assert np.nanmax(err) <= _SMALL_WORST_TOL_PX, f"{(x0, y0)}: {np.round(err, 1)} px"
    without = BlazePoseEstimator(small_person_search=False)
    try:
        assert without.estimate(canvas) == []
        assert "tiles=0" in without.version and without.version != estimator.version
    finally:
        without.close()


def test_two_small_people():
    """Two rendered people, 110 px tall, one lower left, one upper right: both found,
    each at its own exact projected keypoints."""
    (image_a, full_a), (image_b, full_b) = (
        _library_person("standing", 3),
        _library_person("warrior ii", 1),
    )
    canvas, truth_a = _small_person_canvas(image_a, full_a, 110, 60, 250)
    other, truth_b = _small_person_canvas(image_b, full_b, 110, 450, 60)
    canvas[60:210, 450:640] = other[60:210, 450:640]
    with BlazePoseEstimator(max_people=3) as est:
        dets = est.estimate(canvas)
    assert len(dets) == 2
    for det in dets:
        truth = truth_a if np.nanmedian(det.keypoints[:, 0]) < 320 else truth_b
        err = _distances(det.keypoints, truth)
        assert det.present.sum() >= 12
        assert np.nanmedian(err) <= _SMALL_MEDIAN_TOL_PX, np.round(err, 1)
        assert np.nanmax(err) <= _SMALL_WORST_TOL_PX, np.round(err, 1)
    assert {np.nanmedian(d.keypoints[:, 0]) < 320 for d in dets} == {True, False}


def test_mapping_known_answer():
    rng = np.random.default_rng(3)
    lm = np.column_stack([rng.uniform(0.2, 0.8, (33, 2)), np.ones(33)])
    world = rng.normal(size=(33, 3))
    det = blazepose_to_keypoints(lm, (200, 100), world, offset=(10, 20), frame_size=(400, 300))
    px = lm[:, :2] * [200, 100] + [10, 20]
    np.testing.assert_allclose(det.keypoints[kp("neck")], px[[11, 12]].mean(axis=0))
    np.testing.assert_allclose(det.keypoints[kp("head")], px[[7, 8]].mean(axis=0))
    for name, (index, *rest) in BLAZEPOSE_TO_KEYPOINTS.items():
        if not rest:
            np.testing.assert_allclose(det.keypoints[kp(name)], px[index])
    assert det.image_size == (400, 300)
    # World: x right -> y, y down -> -z, z away from camera -> -x; origin at mid-hip.
    mapped = world[[25, 26]] @ WORLD_FROM_BLAZEPOSE.T
    hip = 0.5 * (world[23] + world[24]) @ WORLD_FROM_BLAZEPOSE.T
    np.testing.assert_allclose(
        det.world_keypoints[[kp("left_knee"), kp("right_knee")]], mapped - hip, atol=1e-12
    )
    np.testing.assert_allclose(WORLD_FROM_BLAZEPOSE @ [1, 0, 0], [0, 1, 0])
    np.testing.assert_allclose(WORLD_FROM_BLAZEPOSE @ [0, -1, 0], [0, 0, 1])
    np.testing.assert_allclose(WORLD_FROM_BLAZEPOSE @ [0, 0, -1], [1, 0, 0])
    assert np.isclose(np.linalg.det(WORLD_FROM_BLAZEPOSE), 1.0)


def test_mapping_confidence_and_rejection():
    lm = np.column_stack([np.full((33, 2), 0.5), np.ones(33)])
    lm[15, 2] = 0.2  # left wrist unsure
    lm[7, 2] = 0.1  # one ear unsure: the other still places the head
    det = blazepose_to_keypoints(lm, (100, 100), min_keypoint_confidence=0.5)
    assert np.isnan(det.keypoints[kp("left_wrist")]).all()
    assert det.confidence[kp("left_wrist")] == pytest.approx(0.2)
    assert det.confidence[kp("head")] == 1.0 and det.present[kp("head")]
    assert det.world_keypoints is None
    lm[12, 2] = 0.3  # right shoulder unsure: the neck too, and the torso is required
    assert blazepose_to_keypoints(lm, (100, 100), min_keypoint_confidence=0.5) is None
    assert (
        blazepose_to_keypoints(lm, (100, 100), min_keypoint_confidence=0.5, required=("left_hip",))
        is not None
    )
    with pytest.raises(InvalidKeypointsError, match=r"\(33, 3\)"):
        blazepose_to_keypoints(np.zeros((17, 3)), (100, 100))


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (np.zeros((100, 100, 3), np.float32), "dtype uint8"),
        (np.zeros((100, 100), np.uint8), r"shape \(H, W, 3\)"),
        (np.zeros((100, 100, 4), np.uint8), r"Got \(100, 100, 4\)"),
        (np.zeros((8, 100, 3), np.uint8), "at least 16 px"),
        ([[0, 0, 0]], "numpy array"),
    ],
)
def test_bad_images(estimator, image, match):
    with pytest.raises(EstimationError, match=match):
        estimator.estimate(image)


def test_validate_image_makes_contiguous():
    image = np.zeros((40, 60, 3), np.uint8)[:, ::-1]
    assert validate_image(image).flags.c_contiguous


def test_other_model_complexity_is_refused_without_download(monkeypatch):
    import urllib.request

    def no_network(*args, **kwargs):
        raise AssertionError("BlazePoseEstimator tried to download a model")

    monkeypatch.setattr(urllib.request, "urlopen", no_network)
    import mediapipe as mp

    model_dir = Path(mp.__file__).parent / "modules" / "pose_landmark"
    before = sorted(p.name for p in model_dir.iterdir())
    for complexity in (0, 2):
        if (
            model_dir / ("pose_landmark_lite.tflite", "", "pose_landmark_heavy.tflite")[complexity]
        ).exists():
            continue  # Installed by the user: then it is allowed.
        with pytest.raises(EstimationError, match="only the full model"):
            BlazePoseEstimator(model_complexity=complexity)
    assert sorted(p.name for p in model_dir.iterdir()) == before
    with pytest.raises(EstimationError, match="0, 1 or 2"):
        BlazePoseEstimator(model_complexity=3)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"min_detection_confidence": 1.5},
        {"min_keypoint_confidence": -0.1},
        {"max_people": 0},
        {"required_keypoints": ("nose",)},
    ],
)
def test_bad_arguments(kwargs):
    with pytest.raises(EstimationError):
        BlazePoseEstimator(**kwargs)


def test_closed_estimator_raises():
    est = BlazePoseEstimator()
    est.close()
    est.close()  # Idempotent.
    with pytest.raises(EstimationError, match="closed"):
        est.estimate(np.zeros((64, 64, 3), np.uint8))


def test_pose_detection_validation():
    good = dict(keypoints=np.zeros((14, 2)), confidence=np.ones(14), image_size=(10, 10))
    det = PoseDetection(**good)
    assert not det.keypoints.flags.writeable
    for bad, match in (
        ({"keypoints": np.zeros((13, 2))}, r"\(14, 2\)"),
        ({"confidence": np.ones(3)}, r"\(14,\)"),
        ({"confidence": np.full(14, 2.0)}, r"\[0, 1\]"),
        ({"image_size": (0, 10)}, "image_size"),
        ({"world_keypoints": np.zeros((14, 2))}, r"\(14, 3\)"),
        ({"keypoints": np.array([[np.nan, 1.0]] + [[0.0, 0.0]] * 13)}, "both coordinates"),
    ):
        with pytest.raises(InvalidKeypointsError, match=match):
            PoseDetection(**{**good, **bad})


_LIBRARY_TOL_PX = 12.0  # Median keypoint error vs the ground-truth projection [px].


@pytest.mark.slow
def test_rendered_library_frames(estimator):
    """On the rendered library, most fully framed people are found within a few
    pixels of the ground-truth projection, and empty frames give no detection."""
    from humanoid_pose.errors import RenderError
    from humanoid_pose.images.sources.library import RenderedLibrary

    records = list(RenderedLibrary(seed=0).search("standing", 24))
    errors, empty = [], 0
    for record in records:
        truth = record.metadata["ground_truth"]
        if truth["group"] != "empty" and truth["framing"] != "full":
            continue  # Small and cropped people are measured in the benchmark.
        try:
            image = record.load()
        except RenderError as exc:  # No GL on this machine; CI has one.
            skip_or_fail_without_gl(f"cannot render: {exc}")
        dets = estimator.estimate(image)
        if truth["group"] == "empty":
            assert dets == [], record.id
            empty += 1
            continue
        visible = np.isfinite(truth["keypoints_2d"][:, 0])
        err = (
            np.nanmedian(np.linalg.norm(dets[0].keypoints - truth["keypoints_2d"], axis=1)[visible])
            if dets
            else np.inf
        )
        errors.append(err)
    errors = np.array(errors)
    assert empty >= 1 and len(errors) >= 10
    good = errors < _LIBRARY_TOL_PX
    # Outliers (random configurations) are allowed to fail; most frames must not.
    assert good.mean() >= 0.75, f"median errors per frame [px]: {np.round(errors, 1)}"


def test_tiles_cover_the_frame():
    """Every box up to half a tile's side lies wholly inside some tile, at each level."""
    from humanoid_pose.images.estimation import _tiles

    rng = np.random.default_rng(1)
    for width, height in ((640, 480), (540, 960), (1000, 300)):
        for level in (1, 2):
            tiles = _tiles(width, height, level)
            assert tiles, (width, height, level)
            side = tiles[0][2]
            assert all(
                t[2] == side and 0 <= t[0] <= width - side and 0 <= t[1] <= height - side
                for t in tiles
            )
            for _ in range(200):
                w, h = rng.uniform(1, side / 2, 2)
                x, y = rng.uniform(0, width - w), rng.uniform(0, height - h)
                assert any(
                    t[0] <= x and x + w <= t[0] + side and t[1] <= y and y + h <= t[1] + side
                    for t in tiles
                )
    assert _tiles(100, 100, 1) == []  # Tiles under 96 px hold no more detail.
    with pytest.raises(EstimationError, match="tile_levels"):
        BlazePoseEstimator(tile_levels=0)


def test_refine_small_reruns_on_a_crop(real_people_dir, hand_checked):
    """cam02_0, whose arms the full-frame pass collapses onto the chest: rerun on a
    crop around the person, every keypoint is at its hand-checked place."""
    image = _read_rgb(real_people_dir / "pose2sim_cam02_0.jpg")
    with BlazePoseEstimator(refine_small=True) as est:
        [det] = est.estimate(image)
        assert "refine=1" in est.version
    assert det.stage == "refined" and det.present.all()
    assert det.image_size == (image.shape[1], image.shape[0])  # Full-frame pixels.
    err = _distances(det.keypoints, hand_checked["pose2sim_cam02_0.jpg"])
    assert np.nanmax(err) <= _REFINED_TOL_PX, np.round(err)
