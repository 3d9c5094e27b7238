"""Tests for humanoid_pose.images.sources.library (the rendered image library)."""

from __future__ import annotations

import dataclasses
import pickle
from collections import Counter

import numpy as np
import pytest

from humanoid_pose.errors import UnknownNameError
from humanoid_pose.images.sources import ImageSource, get_source
from humanoid_pose.images.sources.library import (
    GROUPS,
    LICENCE,
    LibraryImageLoader,
    RenderedLibrary,
    _variant,
)
from humanoid_pose.pictures import render
from humanoid_pose.robot.catalog import CATALOG, posture_qpos, related_postures
from humanoid_pose.skeleton import KEYPOINT_INDEX
from tests.utils import needs_gl, skip_or_fail_without_gl

N_MIX = 200  # Records per mixture check (metadata only, no pixels).
MIX_TOL = 0.04  # Largest allowed |share - parameter| over N_MIX records.


@pytest.fixture(scope="module")
def lib() -> RenderedLibrary:
    return RenderedLibrary(seed=0)


@pytest.fixture(scope="module")
def tree_records(lib):
    return list(lib.search("tree pose", N_MIX))


def _truth(record):
    return record.metadata["ground_truth"]


# Hand-built expected record: the shipped humanoid (models/humanoid.xml) in the t-pose
# (both shoulder_x at 90 deg), facing +x, soles on the floor, in [m]: head centre 1.60,
# shoulders 0.18 either side of the neck at 1.39, upper arm 0.30 and forearm 0.25 out
# along y, hips 0.09 either side at 0.905, knees at 0.485, ankles at 0.075.
_T_POSE_BODY = np.array(
    [
        [0, 0, 1.60],  # head
        [0, 0, 1.39],  # neck
        [0, 0.18, 1.39],  # left shoulder
        [0, -0.18, 1.39],
        [0, 0.48, 1.39],  # left elbow
        [0, -0.48, 1.39],
        [0, 0.73, 1.39],  # left wrist
        [0, -0.73, 1.39],
        [0, 0.09, 0.905],  # left hip
        [0, -0.09, 0.905],
        [0, 0.09, 0.485],  # left knee
        [0, -0.09, 0.485],
        [0, 0.09, 0.075],  # left ankle
        [0, -0.09, 0.075],
    ]
)


def _pinhole(camera, width: int, height: int, points: np.ndarray) -> np.ndarray:
    """Pixels of world points seen by a pinhole at ``camera.position`` looking at
    ``camera.lookat`` (image y down, pixel centres at integers, vertical field of view
    ``fovy``): written out here, independent of render.Projection."""
    position = np.asarray(camera.position, dtype=float)
    forward = np.asarray(camera.lookat, dtype=float) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    focal = 0.5 * height / np.tan(np.deg2rad(camera.fovy) / 2)
    rel = np.asarray(points, dtype=float) - position
    depth = rel @ forward
    u = (width - 1) / 2 + focal * (rel @ right) / depth
    v = (height - 1) / 2 - focal * (rel @ up) / depth
    return np.stack([u, v], axis=-1)


def _load(record):
    """The record's pixels; no GL is a skip here and a failure where GL is required."""
    try:
        return record.load()
    except render.RenderError as exc:
        skip_or_fail_without_gl(f"cannot render: {exc}")


def _silhouette(record) -> np.ndarray:
    """Boolean (H, W) mask of the person: where the record's image differs from a
    render of the same view with nobody in it."""
    loader = record.loader
    empty = LibraryImageLoader(loader.config, dataclasses.replace(loader.spec, group="empty"))
    return np.abs(_load(record).astype(int) - empty().astype(int)).sum(-1) > 12


def _on_silhouette(record) -> tuple[int, int]:
    """(on, total): in-frame projected keypoints that fall on the person's pixels
    (the mask grown by 2 px)."""
    import cv2

    mask = cv2.dilate(_silhouette(record).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    on = total = 0
    for x, y in _truth(record)["keypoints_2d"]:
        if np.isfinite(x):
            total += 1
            on += bool(mask[int(round(y)), int(round(x))])
    return on, total


class TestProtocol:
    def test_is_an_image_source(self, lib):
        assert isinstance(lib, ImageSource)
        assert lib.name == "library"
        assert isinstance(get_source("library", seed=3), RenderedLibrary)

    def test_record_provenance(self, tree_records):
        rec = tree_records[0]
        assert rec.source == "library"
        assert rec.licence == LICENCE
        assert rec.attribution == "humanoid-pose rendered library"
        assert rec.id == "tree pose/seed0/000000"
        assert len({r.id for r in tree_records}) == len(tree_records)

    def test_unknown_keyword_lists_catalog_and_sources(self, lib):
        with pytest.raises(UnknownNameError) as info:
            lib.search("breakdance", 10)
        msg = str(info.value)
        for name in CATALOG:
            assert name in msg
        for source in ("folder:PATH", "openverse", "wikimedia", "coco:PATH"):
            assert source in msg

    def test_synonyms_and_case(self, lib):
        ids = [r.id for r in lib.search("Vrksasana", 5)]
        assert ids == [r.id for r in lib.search("TREE_POSE", 5)]
        assert ids[0].startswith("tree pose/")

    @pytest.mark.parametrize("limit", [-1, 2.5])
    def test_bad_limit(self, lib, limit):
        with pytest.raises(ValueError, match="limit"):
            lib.search("squat", limit)

    def test_zero_limit(self, lib):
        assert list(lib.search("squat", 0)) == []

    @pytest.mark.parametrize(
        "kwargs",
        [
            {"strong": 0.5},  # Mixture sums to 0.95.
            {"strong": -0.1, "weak": 0.9},
            {"no_person": 1.5},
            {"joint_noise_deg": float("nan")},
            {"proportion_jitter": 0.6},
            {"width": 4},
            {"n_variants": 0},
            {"seed": -1},
            {"small_person_share": 0.6, "crop_share": 0.6},
        ],
    )
    def test_bad_parameters(self, kwargs):
        with pytest.raises(ValueError):
            RenderedLibrary(**kwargs)

    def test_unknown_body_model(self):
        with pytest.raises(UnknownNameError, match="humanoid"):
            RenderedLibrary(body_model="robot")


class TestDeterminism:
    def test_same_seed_same_records(self, lib, tree_records):
        again = list(RenderedLibrary(seed=0).search("tree pose", 30))
        for a, b in zip(tree_records[:30], again):
            assert a.id == b.id
            ta, tb = _truth(a), _truth(b)
            assert ta["group"] == tb["group"] and ta["posture"] == tb["posture"]
            np.testing.assert_array_equal(ta["keypoints_2d"], tb["keypoints_2d"])
            assert a.loader == b.loader

    def test_prefix_does_not_depend_on_limit(self, lib, tree_records):
        short = list(lib.search("tree pose", 7))
        assert [r.id for r in short] == [r.id for r in tree_records[:7]]
        np.testing.assert_array_equal(
            _truth(short[6])["keypoints_3d"], _truth(tree_records[6])["keypoints_3d"]
        )

    def test_other_seed_differs(self, tree_records):
        other = list(RenderedLibrary(seed=1).search("tree pose", 20))
        same = [
            np.allclose(_truth(a)["keypoints_2d"], _truth(b)["keypoints_2d"], equal_nan=True)
            for a, b in zip(other, tree_records)
        ]
        assert not any(same)
        assert other[0].id == "tree pose/seed1/000000"

    def test_non_default_config_changes_ids(self):
        rec = next(RenderedLibrary(seed=0, joint_noise_deg=5).search("squat", 1))
        assert rec.id.startswith("squat/seed0-") and rec.id.endswith("/000000")

    def test_random_access_matches_search(self, lib, tree_records):
        rec = lib.record("tree", 12)
        assert rec.id == tree_records[12].id
        np.testing.assert_array_equal(rec.loader.spec.qpos, tree_records[12].loader.spec.qpos)


class TestMixture:
    @staticmethod
    def _shares(records) -> dict[str, float]:
        counts = Counter(_truth(r)["group"] for r in records)
        return {g: counts[g] / len(records) for g in GROUPS}

    def test_default_mixture(self, tree_records):
        shares = self._shares(tree_records)
        want = {"strong": 0.55, "weak": 0.25, "outlier": 0.20 * 0.75, "empty": 0.20 * 0.25}
        for g in GROUPS:
            assert abs(shares[g] - want[g]) <= MIX_TOL, (g, shares[g], want[g])

    def test_custom_mixture(self):
        lib = RenderedLibrary(seed=5, strong=0.3, weak=0.3, outlier=0.4, no_person=0.5)
        shares = self._shares(list(lib.search("squat", N_MIX)))
        want = {"strong": 0.3, "weak": 0.3, "outlier": 0.2, "empty": 0.2}
        for g in GROUPS:
            assert abs(shares[g] - want[g]) <= MIX_TOL, (g, shares[g], want[g])

    def test_all_strong(self):
        lib = RenderedLibrary(strong=1.0, weak=0.0, outlier=0.0)
        assert {_truth(r)["group"] for r in lib.search("star", 50)} == {"strong"}

    def test_groups_show_the_right_postures(self, tree_records):
        related = {p.name for p in related_postures("tree pose")}
        for rec in tree_records:
            t = _truth(rec)
            if t["group"] == "strong":
                assert t["posture"] == "tree pose"
            elif t["group"] == "weak":
                assert t["posture"] in related
            else:
                assert t["posture"] is None
            if t["group"] == "empty":
                assert np.isnan(t["keypoints_3d"]).all() and np.isnan(t["keypoints_2d"]).all()
                assert t["qpos"] is None and t["person_height_px"] == 0.0
            else:
                assert np.isfinite(t["keypoints_3d"]).all()

    def test_mirroring_only_where_the_posture_has_sides(self, tree_records, lib):
        mirrored = [_truth(r)["mirrored"] for r in tree_records if _truth(r)["group"] == "strong"]
        assert 0.3 < np.mean(mirrored) < 0.7
        standing = [_truth(r) for r in lib.search("standing", 60)]
        assert not any(t["mirrored"] for t in standing if t["posture"] == "standing")

    def test_views_and_framings(self, tree_records):
        views = Counter(_truth(r)["view"] for r in tree_records)
        framings = Counter(_truth(r)["framing"] for r in tree_records)
        assert 0.05 < views["side"] / N_MIX < 0.3
        assert framings["small"] > 5 and framings["crop"] > 5
        for rec in tree_records:
            cam = _truth(rec)["camera"]
            assert -20.0 <= cam.elevation <= 10.0  # MuJoCo sign: 10 deg below to 20 above.
            assert cam.position[2] >= 0.25 - 1e-9  # Never under the floor.
            assert np.abs(cam.position[:2]).max() < 40.0  # Inside the room.


class TestProportionVariants:
    @staticmethod
    def _bones(humanoid) -> np.ndarray:
        kp = humanoid.keypoint_positions(humanoid.neutral_qpos())
        k = KEYPOINT_INDEX
        pairs = [
            ("left_hip", "left_knee"),
            ("left_knee", "left_ankle"),
            ("left_shoulder", "left_elbow"),
            ("left_elbow", "left_wrist"),
            ("neck", "left_hip"),
        ]
        return np.array([np.linalg.norm(kp[k[a]] - kp[k[b]]) for a, b in pairs])

    def test_variant_zero_is_the_model_as_shipped(self):
        from humanoid_pose.robot.model import load_humanoid

        shipped = self._bones(load_humanoid())
        np.testing.assert_allclose(
            self._bones(_variant("humanoid", 0.1, 0, 640, 480).humanoid), shipped, atol=1e-9
        )

    def test_variants_differ_within_the_jitter(self):
        base = self._bones(_variant("humanoid", 0.1, 0, 640, 480).humanoid)
        ratios = np.array(
            [self._bones(_variant("humanoid", 0.1, v, 640, 480).humanoid) / base for v in (1, 2, 3)]
        )
        assert np.abs(ratios - 1).max() <= 0.1 + 1e-6  # Lengths within +-10 %.
        assert np.abs(ratios - 1).max() > 0.01  # And they do vary.
        # Symmetric: the left and right legs keep equal lengths within a variant.
        h = _variant("humanoid", 0.1, 2, 640, 480).humanoid
        kp = h.keypoint_positions(h.neutral_qpos())
        k = KEYPOINT_INDEX
        assert np.linalg.norm(kp[k["left_hip"]] - kp[k["left_ankle"]]) == pytest.approx(
            np.linalg.norm(kp[k["right_hip"]] - kp[k["right_ankle"]]), abs=1e-9
        )


class TestGroundTruth:
    def test_joint_noise_is_bounded(self, lib, tree_records):
        cfg = lib.config
        for rec in tree_records[:60]:
            t = _truth(rec)
            if t["group"] != "strong":
                continue
            h = _variant(
                cfg.body_model, cfg.proportion_jitter, t["variant"], cfg.width, cfg.height
            ).humanoid
            clean = posture_qpos("tree pose", h, mirrored=t["mirrored"])
            delta = np.rad2deg(np.abs(t["qpos"][h.qpos_adr] - clean[h.qpos_adr]))
            assert delta.max() <= cfg.joint_noise_deg + 1e-6
            assert delta.mean() > 1.0  # Noise is there.
            lo, hi = h.joint_ranges.T
            q = t["qpos"][h.qpos_adr]
            assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)

    def test_bodies_rest_on_the_floor(self, lib, tree_records):
        cfg = lib.config
        for rec in tree_records[:40]:
            t = _truth(rec)
            if t["group"] == "empty":
                continue
            h = _variant(
                cfg.body_model, cfg.proportion_jitter, t["variant"], cfg.width, cfg.height
            ).humanoid
            lowest = h.place_on_floor(t["qpos"], support="seated")[h.root_qpos_adr + 2]
            assert lowest == pytest.approx(t["qpos"][h.root_qpos_adr + 2], abs=1e-6)

    def test_t_pose_record_is_the_hand_built_one(self):
        """Known answer: with no joint noise and no proportion variants, a t-pose
        record's 3D keypoints are _T_POSE_BODY turned about the vertical by the
        library's +-15 deg yaw (fitted here), and its 2D keypoints are that body
        through a pinhole written out in this file."""
        lib = RenderedLibrary(
            seed=0, strong=1.0, weak=0.0, outlier=0.0, joint_noise_deg=0.0, proportion_jitter=0.0
        )
        for index in range(6):
            t = _truth(lib.record("t-pose", index))
            kp3 = t["keypoints_3d"]
            across = kp3[KEYPOINT_INDEX["left_wrist"]] - kp3[KEYPOINT_INDEX["right_wrist"]]
            yaw = np.arctan2(-across[0], across[1])  # The body's left is +y at yaw 0.
            assert abs(np.rad2deg(yaw)) <= 15.0 + 1e-9
            c, s_ = np.cos(yaw), np.sin(yaw)
            want = _T_POSE_BODY @ np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]]).T
            np.testing.assert_allclose(kp3, want, atol=1e-3)  # [m]
            px = _pinhole(t["camera"], lib.config.width, lib.config.height, kp3)
            np.testing.assert_allclose(t["keypoints_2d_unclipped"], px, atol=1e-6)  # [px]

    def test_2d_keypoints_are_the_pinhole_view_of_the_3d_ones(self, tree_records):
        """Every record's 2D keypoints against the pinhole written out here, NaN
        exactly where they fall outside [-0.5, size - 0.5]."""
        for rec in tree_records[:40]:
            t = _truth(rec)
            if t["group"] == "empty":
                assert np.isnan(t["keypoints_2d"]).all()
                continue
            px = _pinhole(t["camera"], 640, 480, t["keypoints_3d"])
            np.testing.assert_allclose(t["keypoints_2d_unclipped"], px, atol=1e-6)
            inside = (px >= -0.5).all(axis=1) & (px <= [639.5, 479.5]).all(axis=1)
            assert np.isnan(t["keypoints_2d"][~inside]).all()
            np.testing.assert_allclose(t["keypoints_2d"][inside], px[inside], atol=1e-6)

    def test_frontal_views_show_the_left_on_image_right(self, tree_records):
        """Within +-45 deg of the body's front, its left shoulder is right of its right one."""
        checked = ok = 0
        for rec in tree_records:
            t = _truth(rec)
            if t["group"] == "strong" and t["view"] == "front":
                px = t["keypoints_2d_unclipped"]
                checked += 1
                left, right = KEYPOINT_INDEX["left_shoulder"], KEYPOINT_INDEX["right_shoulder"]
                ok += px[left, 0] > px[right, 0]
        assert checked > 50 and ok / checked > 0.95

    def test_person_size_follows_framing(self, tree_records):
        heights = {"small": [], "full": [], "crop": []}
        for rec in tree_records:
            t = _truth(rec)
            if t["group"] in ("strong", "weak"):
                heights[t["framing"]].append(t["person_height_px"] / 480)
        assert max(heights["small"]) < 0.3
        assert np.median(heights["full"]) > 0.35
        assert np.median(heights["crop"]) > np.median(heights["full"])


@pytest.fixture(scope="module")
def small_lib() -> RenderedLibrary:
    return RenderedLibrary(seed=2, width=320, height=240, n_variants=2)


@needs_gl
class TestPixels:
    def test_shape_and_the_person_where_projected(self, small_lib):
        """Each image's person (its pixels against an empty render of the same view)
        covers its projected keypoints; an empty frame is the empty render."""
        for rec in small_lib.search("warrior ii", 6):
            img = _load(rec)
            assert img.shape == (240, 320, 3) and img.dtype == np.uint8
            if _truth(rec)["group"] == "empty":
                assert not _silhouette(rec).any(), rec.id
                continue
            on, total = _on_silhouette(rec)
            assert total >= 10 and on == total, (rec.id, on, total)  # Measured: all, 10-14.

    def test_same_record_same_pixels_and_pickles(self, small_lib):
        rec = small_lib.record("squat", 3)
        first = rec.load()
        clone = pickle.loads(pickle.dumps(rec))
        np.testing.assert_array_equal(clone.load(), first)
        np.testing.assert_array_equal(
            RenderedLibrary(seed=2, width=320, height=240, n_variants=2).record("squat", 3).load(),
            first,
        )

    def test_keypoints_fall_on_the_rendered_body(self, small_lib):
        """Silhouette check: the person's pixels are where an empty render of the same
        view differs; in-frame projected keypoints (inside the limbs) must lie on them."""
        on_body = total = 0
        for rec in small_lib.search("t-pose", 16):
            t = _truth(rec)
            if t["group"] == "empty":
                continue
            on, n = _on_silhouette(rec)
            on_body, total = on_body + on, total + n
            # And the silhouette sits in the projected keypoint box, grown by a limb width.
            ys, xs = np.nonzero(_silhouette(rec))
            if len(xs) > 50 and t["framing"] != "crop":
                x0, y0, x1, y1 = t["bbox_px"]
                grow = 0.25 * t["person_height_px"] + 6
                assert x0 - grow <= np.percentile(xs, 2) and np.percentile(xs, 98) <= x1 + grow
                assert y0 - grow <= np.percentile(ys, 2) and np.percentile(ys, 98) <= y1 + grow
        assert total > 100
        assert on_body / total > 0.97

    def test_empty_frames_show_no_person(self, small_lib):
        rec = next(r for r in small_lib.search("squat", 60) if _truth(r)["group"] == "empty")
        spec = rec.loader.spec
        person = LibraryImageLoader(rec.loader.config, dataclasses.replace(spec, group="outlier"))
        # Rendering the same spec with the body shown changes pixels; empty equals itself.
        assert not np.array_equal(person(), rec.load())


class TestOtherBodies:
    """Catalog postures retargeted (IK) onto the dm_control humanoids."""

    @staticmethod
    def _check(lib: RenderedLibrary, query: str) -> None:
        """A t-pose (no joint noise) on another body, known by its shape: upright, arms
        out level with the shoulders (within 10 % of the height; measured 1.8 % on
        dm_suite, 7.8 % on CMU, whose IK lifts the arms), the arm span about the
        height (a t-pose's span is its height; within 25 %, measured 1.08 and 0.87),
        feet on the floor; drawn where projected."""
        cfg = lib.config
        k = KEYPOINT_INDEX
        for rec in lib.search(query, 3):
            t = _truth(rec)
            assert t["group"] == "strong" and t["body_model"] == cfg.body_model
            kp = t["keypoints_3d"]
            assert np.isfinite(kp).all()
            height = kp[k["head"], 2] - kp[[k["left_ankle"], k["right_ankle"]], 2].min()
            assert kp[k["head"], 2] > kp[k["left_hip"], 2] > kp[k["left_ankle"], 2]
            assert kp[[k["left_ankle"], k["right_ankle"]], 2].min() < 0.2
            for side in ("left", "right"):
                for joint in ("elbow", "wrist"):
                    drop = kp[k[f"{side}_shoulder"], 2] - kp[k[f"{side}_{joint}"], 2]
                    assert abs(drop) < 0.1 * height, (rec.id, side, joint, drop)
            span = np.linalg.norm(kp[k["left_wrist"], :2] - kp[k["right_wrist"], :2])
            assert 0.75 * height < span < 1.25 * height, (rec.id, span, height)
            img = _load(rec)
            assert img.shape == (cfg.height, cfg.width, 3)
            on, total = _on_silhouette(rec)
            assert total >= 10 and on == total, (rec.id, on, total)  # Measured: all, 10-14.

    @pytest.mark.slow
    @pytest.mark.parametrize("body_model", ["dm_suite", "cmu"])
    def test_other_body(self, body_model):
        from humanoid_pose.robot.retarget import solve_qpos

        with pytest.raises(ValueError, match="pose_solver"):  # The library has no IK of its own.
            RenderedLibrary(body_model=body_model)
        lib = RenderedLibrary(
            body_model=body_model,
            pose_solver=solve_qpos,
            strong=1.0,
            weak=0.0,
            outlier=0.0,
            joint_noise_deg=0.0,
            n_variants=1,
            width=160,
            height=120,
        )
        self._check(lib, "t-pose")


def _load_in_worker(record):
    return record.load()


@needs_gl
@pytest.mark.slow
def test_records_render_identically_in_a_spawn_pool(small_lib):
    """Worker processes (spawn, as the extraction pool uses) render the same pixels."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    records = list(small_lib.search("lunge", 4))
    local = [_load(r) for r in records]
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        remote = list(pool.map(_load_in_worker, records, timeout=120))
    for a, b in zip(local, remote):
        np.testing.assert_array_equal(a, b)


def test_a_record_names_what_its_picture_is_drawn_from():
    """The fingerprint the pose database checks: the same for the same picture (another
    library instance), another when what is drawn changes under the same record id
    (here the pose by a hundredth of a radian), so no stale skeleton is served."""
    from humanoid_pose.images.sources.base import FINGERPRINT_KEY

    a = next(iter(RenderedLibrary().search("tree pose", 1)))
    b = next(iter(RenderedLibrary().search("tree pose", 1)))
    assert a.id == b.id and a.metadata[FINGERPRINT_KEY] == b.metadata[FINGERPRINT_KEY]
    spec = a.loader.spec
    moved = dataclasses.replace(spec, qpos=spec.qpos + 0.01)
    assert moved.fingerprint() != spec.fingerprint() == a.metadata[FINGERPRINT_KEY]
