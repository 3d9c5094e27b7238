"""Tests of humanoid_pose.robot.model: loading, keypoint maps, kinematics, floor and support."""

from __future__ import annotations

import pickle
from pathlib import Path

import mujoco
import numpy as np
import pytest

from humanoid_pose.errors import InvalidModelError, UnknownNameError
from humanoid_pose.robot.humanoid import KeypointSite
from humanoid_pose.robot.model import (
    CMU_KEYPOINT_MAP,
    DM_SUITE_KEYPOINT_MAP,
    HUMANOID_KEYPOINT_MAP,
    load_humanoid,
)
from humanoid_pose.skeleton import KEYPOINTS
from tests.utils import assert_close, kp

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
MODEL_FILES = sorted(MODELS_DIR.glob("*.xml"))


@pytest.fixture(scope="module")
def humanoid():
    return load_humanoid()


def _trajectory(model: mujoco.MjModel, seed: int, steps: int = 150) -> np.ndarray:
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    rng = np.random.default_rng(seed)
    lo, hi = model.actuator_ctrlrange.T
    out = []
    for _ in range(steps):
        data.ctrl[:] = np.clip(rng.normal(0.0, 0.2, model.nu), lo, hi)
        mujoco.mj_step(model, data)
        out.append(data.qpos.copy())
    return np.array(out)


@pytest.mark.parametrize("path", MODEL_FILES, ids=lambda p: p.name)
class TestModelFiles:
    """Structure tests over every MJCF in models/ (after dm_control's suite_test)."""

    def test_loads_with_keypoint_sites_and_camera(self, path):
        h = load_humanoid(path)
        names = [h.model.site(i).name for i in h.keypoint_site_ids]
        assert names == list(KEYPOINTS)
        assert h.model.ncam >= 1
        assert len(h.joint_names) == h.model.nu == 25
        assert 60.0 <= h.total_mass <= 75.0

    def test_same_seed_same_trajectory(self, path):
        model = load_humanoid(path).model
        a, b = _trajectory(model, seed=3), _trajectory(model, seed=3)
        assert np.array_equal(a, b)
        assert np.isfinite(a).all()
        assert not np.array_equal(a, _trajectory(model, seed=4))


def test_model_files_exist():
    assert {p.name for p in MODEL_FILES} >= {"humanoid.xml", "scene.xml"}


def test_scene_has_floor_and_track_camera(humanoid):
    assert humanoid.floor_geom >= 0
    assert mujoco.mj_name2id(humanoid.model, mujoco.mjtObj.mjOBJ_CAMERA, "track") >= 0
    bare = load_humanoid(scene=False)
    assert bare.floor_geom == -1


def test_neutral_stance_dimensions(humanoid):
    q = humanoid.neutral_qpos()
    k = humanoid.keypoint_positions(q)
    # Height: head centre 1.60 m plus the head radius 0.095 m (tolerance 2 cm of 1.7 m).
    top = k[kp("head"), 2] + 0.095
    assert abs(top - 1.70) < 0.02
    # Left is +y, z up, symmetric about the sagittal plane (1e-9 m).
    for side in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
        left, right = k[kp(f"left_{side}")], k[kp(f"right_{side}")]
        assert left[1] > 0 > right[1]
        assert_close(left * [1, -1, 1], right, 1e-9, side)
    assert k[kp("head"), 2] > k[kp("neck"), 2] > k[kp("left_hip"), 2] > k[kp("left_ankle"), 2]
    # The neck keypoint is the midpoint of the shoulders (same rule as the 2D estimator).
    assert_close(k[kp("neck")], 0.5 * (k[kp("left_shoulder")] + k[kp("right_shoulder")]), 1e-9)
    # Soles flat on the floor: every bottom corner at z = 0 (1e-9 m).
    sole = humanoid.sole_points(q)
    assert_close(np.sort(sole[:, 2])[:8], np.zeros(8), 1e-9, "bottom corners")


def test_joint_conventions(humanoid):
    """Positive angles mean abduction / flexion / external rotation on both sides."""
    base = humanoid.keypoint_positions(humanoid.neutral_qpos())

    def pos(joints, name):
        return humanoid.keypoint_positions(humanoid.qpos_from_joints(joints))[kp(name)]

    h90 = np.pi / 2
    for side, sign in (("left", 1), ("right", -1)):
        wrist = pos({f"{side}_shoulder_x": h90}, f"{side}_wrist")
        assert sign * wrist[1] > 0.6  # Arm out sideways: 0.18 + 0.55 m from the midline.
        assert abs(wrist[2] - base[kp("neck"), 2]) < 1e-6
        assert pos({f"{side}_shoulder_y": h90}, f"{side}_wrist")[0] > 0.5  # Forward.
        assert pos({f"{side}_hip_y": h90}, f"{side}_knee")[0] > 0.4  # Thigh forward.
        assert pos({f"{side}_knee": h90}, f"{side}_ankle")[0] < -0.4  # Shank backward.
        assert sign * pos({f"{side}_hip_x": 0.5}, f"{side}_ankle")[1] > 0.2  # Abduction.
        # External rotation turns a bent forearm outwards.
        bent = {f"{side}_elbow": h90, f"{side}_shoulder_z": 0.5}
        assert sign * pos(bent, f"{side}_wrist")[1] > 0.18 + 0.1
    assert pos({"abdomen_y": 0.5}, "head")[0] > 0.2  # Forward flexion.
    assert pos({"abdomen_x": 0.5}, "head")[1] > 0.2  # Bend to the left.


def test_keypoint_positions_batch_matches_single(humanoid, rng):
    lo, hi = humanoid.joint_ranges.T
    qs = []
    for _ in range(4):
        joints = dict(zip(humanoid.joint_names, rng.uniform(lo, hi)))
        qs.append(humanoid.qpos_from_joints(joints))
    qs = np.array(qs)
    batch = humanoid.keypoint_positions(qs)
    assert batch.shape == (4, 14, 3)
    for q, k in zip(qs, batch):
        assert_close(humanoid.keypoint_positions(q), k, 1e-12)
    copy = qs.copy()
    humanoid.keypoint_positions(qs)
    assert np.array_equal(copy, qs)  # Input left unmodified.


def test_joints_round_trip(humanoid, rng):
    lo, hi = humanoid.joint_ranges.T
    joints = dict(zip(humanoid.joint_names, rng.uniform(lo, hi)))
    back = humanoid.joints_from_qpos(humanoid.qpos_from_joints(joints))
    assert list(back) == list(humanoid.joint_names)
    assert_close(list(back.values()), list(joints.values()), 1e-12)
    clipped = humanoid.qpos_from_joints({"left_knee": 10.0}, clip=True)
    assert clipped[humanoid.qpos_adr[humanoid.joint_index("left_knee")]] == pytest.approx(
        np.deg2rad(140)
    )


def test_com_is_mass_weighted_mean(humanoid, rng):
    lo, hi = humanoid.joint_ranges.T
    q = humanoid.qpos_from_joints(dict(zip(humanoid.joint_names, rng.uniform(lo, hi))))
    m = humanoid.model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    want = (m.body_mass[:, None] * d.xipos).sum(0) / m.body_mass.sum()
    assert_close(humanoid.com(q), want, 1e-12, "com")


def test_place_on_floor_no_interpenetration(humanoid, rng):
    lo, hi = humanoid.joint_ranges.T
    for support in ("both", "left", "right", "seated"):
        for _ in range(3):
            q = humanoid.qpos_from_joints(dict(zip(humanoid.joint_names, rng.uniform(lo, hi))))
            q[2] += rng.uniform(-1, 1)
            placed = humanoid.place_on_floor(q, support=support)
            assert_close(placed[[0, 1, 3, 4, 5, 6]], q[[0, 1, 3, 4, 5, 6]], 0.0, "only z moves")
            m, d = humanoid.model, mujoco.MjData(humanoid.model)
            d.qpos[:] = placed
            mujoco.mj_forward(m, d)
            dist = [
                mujoco.mj_geomDistance(m, d, humanoid.floor_geom, g, 0.5, None)
                for g in range(m.ngeom)
                if m.geom_bodyid[g] != 0 and m.geom_contype[g]
            ]
            # Nothing below the floor, something touching it (1e-6 m).
            assert min(dist) > -1e-6 and min(dist) < 1e-6, (support, min(dist))


def test_support_polygon(humanoid):
    q = humanoid.neutral_qpos()
    both = humanoid.support_polygon(q, "both")
    # Two 0.25 x 0.096 m soles 0.18 m apart: hull x [-0.065, 0.185], y +-0.138.
    assert_close(both.min(0), [-0.065, -0.138], 1e-9)
    assert_close(both.max(0), [0.185, 0.138], 1e-9)
    left = humanoid.support_polygon(q, ["left"])
    assert len(left) == 4 and np.all(left[:, 1] > 0)
    with pytest.raises(UnknownNameError, match="Available: back, both, hands_feet, .*, seated"):
        humanoid.support_polygon(q, "middle")
    seat = humanoid.support_polygon(humanoid.place_on_floor(q, "seated"), "seated")
    assert len(seat) >= 3  # Standing, the lowest points are the soles.
    with pytest.raises(UnknownNameError, match="foot"):
        humanoid.support_polygon(q, ["tail"])


@pytest.mark.parametrize(
    ("name", "kmap", "joints"),
    [("dm_suite", DM_SUITE_KEYPOINT_MAP, 21), ("cmu", CMU_KEYPOINT_MAP, 56)],
)
def test_dm_control_models(name, kmap, joints):
    h = load_humanoid(name)
    assert len(h.joint_names) == joints
    k = h.keypoint_positions(h.neutral_qpos())
    assert np.isfinite(k).all()
    # Upright, facing +x with the left on +y, feet on the floor.
    assert k[kp("head"), 2] > k[kp("neck"), 2] > k[kp("left_hip"), 2] > k[kp("left_knee"), 2]
    assert k[kp("left_shoulder"), 1] > 0 > k[kp("right_shoulder"), 1]
    assert min(h.sole_points(h.neutral_qpos())[:, 2]) == pytest.approx(0.0, abs=1e-9)
    # Straight legs: each ankle under its hip (5 cm), soles nearly level (2 cm).
    assert_close(k[[12, 13], 1], k[[8, 9], 1], 0.05, "ankles under hips")
    assert np.ptp(h.sole_points(h.neutral_qpos())[:, 2]) < 0.02
    assert set(kmap) == set(KEYPOINTS)
    assert h.feet["left"].sole_geoms and h.feet["right"].sole_geoms


def test_custom_keypoint_map_offsets():
    kmap = dict(HUMANOID_KEYPOINT_MAP)
    kmap["head"] = KeypointSite("head", (0.05, 0.0, 0.15))
    h = load_humanoid(keypoint_map=kmap)
    k = h.keypoint_positions(h.neutral_qpos())
    assert_close(k[kp("head")], [0.05, 0.0, 1.6], 1e-9)


def test_user_neutral_stance():
    """The CMU model from its path with a user map and neutral, as a user would."""
    from humanoid_pose.robot.model import model_path

    h = load_humanoid(
        model_path("cmu"),
        keypoint_map=CMU_KEYPOINT_MAP,
        neutral_joints={"lfemurrz": -0.349, "rfemurrz": 0.349, "lfootrx": -0.34, "rfootrx": -0.34},
        neutral_root_quat=(0.859, 1.0, 1.0, 0.859),
    )
    assert h.name == "humanoid_CMU_V2020"
    k = h.keypoint_positions(h.neutral_qpos())
    assert k[kp("head"), 2] > 1.4 and k[kp("left_shoulder"), 1] > 0  # Upright, left on +y.
    assert_close(k[[12, 13], 1], k[[8, 9], 1], 0.05, "straight legs")
    with pytest.raises(UnknownNameError, match="neutral_joints"):
        load_humanoid(model_path("cmu"), keypoint_map=CMU_KEYPOINT_MAP, neutral_joints={"x": 0})
    with pytest.raises(ValueError, match="quaternion"):
        load_humanoid(neutral_root_quat=(0, 0, 0, 0))


def test_load_is_cached_and_pickles(humanoid):
    assert load_humanoid() is humanoid
    clone = pickle.loads(pickle.dumps(humanoid))
    q = humanoid.neutral_qpos()
    assert_close(clone.keypoint_positions(q), humanoid.keypoint_positions(q), 0.0)


def test_bad_inputs(humanoid, tmp_path):
    with pytest.raises(InvalidModelError, match="does not exist"):
        load_humanoid(tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body name='a'><geom size='x'/></body></worldbody>")
    with pytest.raises(InvalidModelError, match="Cannot read MJCF"):
        load_humanoid(bad)
    kmap = dict(HUMANOID_KEYPOINT_MAP)
    kmap["head"] = KeypointSite("skull")
    with pytest.raises(InvalidModelError, match=r"'skull'.*Bodies: .*pelvis"):
        load_humanoid(keypoint_map=kmap)
    with pytest.raises(InvalidModelError, match="lacks keypoints"):
        load_humanoid(keypoint_map={"head": KeypointSite("head")})
    plain = tmp_path / "plain.xml"
    plain.write_text(
        "<mujoco><worldbody><body name='a'><freejoint/><geom size='0.1'/></body>"
        "</worldbody></mujoco>"
    )
    with pytest.raises(InvalidModelError, match="no keypoint_map"):
        load_humanoid(plain)
    with pytest.raises(UnknownNameError, match="dm_suite"):
        load_humanoid("atlas")
    with pytest.raises(ValueError, match="offset"):
        KeypointSite("head", (0.0, 1.0))
    with pytest.raises(UnknownNameError, match="left_knee"):
        humanoid.qpos_from_joints({"left_kne": 0.1})
    with pytest.raises(ValueError, match="non-finite"):
        humanoid.qpos_from_joints({"left_knee": np.nan})
    with pytest.raises(ValueError, match=r"qpos must have shape \(32,\)"):
        humanoid.keypoint_positions(np.zeros(31))
    with pytest.raises(ValueError, match="NaN"):
        humanoid.com(np.full(32, np.nan))
    with pytest.raises(ValueError, match=r"root must be"):
        humanoid.qpos_from_joints({}, root=np.zeros(6))
