"""Other bodies' ground-truth poses (tests/bodies.py, tests/data/other_bodies.npz)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from humanoid_pose.skeleton import KEYPOINT_INDEX as K
from humanoid_pose.skeleton import KEYPOINTS
from tests import bodies

NPZ = Path(__file__).resolve().parent / "data" / "other_bodies.npz"
# Ankle to sole and head keypoint to crown of our model [m] (0.075 + 0.095).
ANKLE_AND_CROWN = 0.17
OURS = {  # Our humanoid's segment lengths [m] (models/humanoid.xml, neutral stance).
    "torso": 0.485,
    "head": 0.21,
    "shoulder_width": 0.36,
    "hip_width": 0.18,
    "upper_arm": 0.30,
    "forearm": 0.25,
    "thigh": 0.42,
    "shin": 0.41,
}


@pytest.fixture(scope="module")
def shipped() -> tuple[list[str], np.ndarray]:
    return bodies.load_other_bodies(NPZ)


@pytest.fixture(scope="module")
def wheel() -> Path:
    try:
        return bodies.find_pybullet_wheel()
    except FileNotFoundError as exc:
        pytest.skip(f"pybullet wheel absent, DeepMimic FK not checked: {exc}")


def _mid(p: np.ndarray) -> np.ndarray:
    return 0.5 * (p[..., K["left_hip"], :] + p[..., K["right_hip"], :])


def _stature(p: np.ndarray) -> np.ndarray:
    """Head keypoint to ankle along the body, plus the ankle and crown offsets [m]."""
    L = bodies.segment_lengths(p)
    g = bodies.SEGMENT_GROUPS
    chain = sum(L[..., g.index(s)] for s in ("head", "torso", "thigh", "shin"))
    return chain + ANKLE_AND_CROWN


def _standing(p: np.ndarray) -> np.ndarray:
    """Torso within 30 deg of vertical and both ankles well below the hips."""
    L = bodies.segment_lengths(p)
    torso = p[:, K["neck"]] - _mid(p)
    upright = torso[:, 2] / np.linalg.norm(torso, axis=1) > np.cos(np.radians(30))
    leg = L[:, bodies.SEGMENT_GROUPS.index("thigh")] + L[:, bodies.SEGMENT_GROUPS.index("shin")]
    drop = _mid(p)[:, 2] - np.maximum(p[:, K["left_ankle"], 2], p[:, K["right_ankle"], 2])
    return upright & (drop > 0.6 * leg)


def test_our_segment_lengths_are_the_tests_reference():
    ours = bodies.our_segment_lengths()
    assert ours == pytest.approx(OURS, abs=1e-9)


def test_shipped_set_shapes_and_contents(shipped):
    names, poses = shipped
    assert NPZ.stat().st_size < 100_000
    assert poses.dtype == np.float64 and poses.shape == (len(names), 14, 3)
    assert np.isfinite(poses).all()
    kinds = [n.split("/")[0] for n in names]
    assert kinds.count("deepmimic") == 40 and kinds.count("cmu") == 20
    assert {n for n in names if n.startswith("hand/")} == {
        f"hand/{k}" for k in bodies.hand_made_poses()
    }
    clips = {n.split("/")[1] for n in names if n.startswith("deepmimic/")}
    assert clips == set(bodies.DEEPMIMIC_CLIPS)
    with np.load(NPZ) as npz:
        varied, factors = npz["varied"], npz["factors"]
    assert varied.tolist() == [k == "deepmimic" for k in kinds]
    assert np.isfinite(factors[varied]).all() and np.isnan(factors[~varied]).all()


def test_shipped_heights_are_those_of_adults(shipped):
    _, poses = shipped
    stature = _stature(poses)
    assert stature.min() > 1.2 and stature.max() < 2.2


def test_head_above_neck_above_hips_when_standing(shipped):
    names, poses = shipped
    standing = _standing(poses)
    assert standing.sum() >= 30  # Walks, dances, punches, CMU samples, hand-made.
    p = poses[standing]
    assert (p[:, K["head"], 2] > p[:, K["neck"], 2]).all()
    assert (p[:, K["neck"], 2] > _mid(p)[:, 2]).all()
    for side in ("left", "right"):
        assert (_mid(p)[:, 2] > p[:, K[f"{side}_knee"], 2]).all()
        assert (p[:, K[f"{side}_knee"], 2] > p[:, K[f"{side}_ankle"], 2]).all()


def test_left_is_on_the_left_of_where_the_knees_bend(shipped):
    """Knees bend forward: a mirror image (left/right swapped) would bend them backward.

    Forward from the labels is left hip - right hip crossed with the torso's up;
    forward from the anatomy is where a flexed knee sits off its hip-ankle line.
    """
    _, poses = shipped
    fwd = np.cross(
        poses[:, K["left_hip"]] - poses[:, K["right_hip"]], poses[:, K["neck"]] - _mid(poses)
    )
    dots = []
    for side in ("left", "right"):
        h, k, a = (poses[:, K[f"{side}_{j}"]] for j in ("hip", "knee", "ankle"))
        u = (a - h) / np.linalg.norm(a - h, axis=1, keepdims=True)
        off = (k - h) - np.sum((k - h) * u, axis=1, keepdims=True) * u
        thigh, shin = k - h, a - k
        cos = np.sum(thigh * shin, 1) / np.linalg.norm(thigh, axis=1) / np.linalg.norm(shin, axis=1)
        flexed = cos < np.cos(np.radians(20))
        off, f = off[flexed], fwd[flexed]
        d = np.sum(off * f, 1) / np.linalg.norm(off, axis=1) / np.linalg.norm(f, axis=1)
        dots += d.tolist()
    dots = np.asarray(dots)
    assert len(dots) >= 40
    assert np.mean(dots > 0) >= 0.9 and np.mean(dots) > 0.5


def test_hand_made_bones_have_the_intended_lengths(shipped):
    hand = bodies.hand_made_poses()
    names, poses = shipped
    for name, pose in hand.items():
        np.testing.assert_allclose(poses[names.index(f"hand/{name}")], pose, atol=1e-12)
        lengths = dict(zip(bodies.SEGMENT_GROUPS, bodies.segment_lengths(pose)))
        assert lengths == pytest.approx(bodies.ADULT_SEGMENTS, abs=1e-9), name
        for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle")):
            left = np.linalg.norm(pose[K[f"left_{a}"]] - pose[K[f"left_{b}"]])
            right = np.linalg.norm(pose[K[f"right_{a}"]] - pose[K[f"right_{b}"]])
            assert left == pytest.approx(right, abs=1e-9), (name, a, b)
        assert min(pose[K["left_ankle"], 2], pose[K["right_ankle"], 2]) == pytest.approx(0.08)
    ratio = {k: bodies.ADULT_SEGMENTS[k] / OURS[k] for k in OURS}
    assert ratio["torso"] == pytest.approx(1.2, abs=0.01)
    assert ratio["head"] == pytest.approx(0.7, abs=0.01)
    tree = hand["tree"]
    # The right ankle rests on the inner side of the left knee, the right knee out right.
    assert np.linalg.norm(tree[K["right_ankle"]] - tree[K["left_knee"]]) < 0.1
    assert tree[K["right_knee"], 1] < tree[K["right_hip"], 1] - 0.25


def test_apply_proportions_known_answer():
    pose = bodies.hand_made_poses()["lunge"]
    factors = np.ones(9)
    factors[1 + bodies.SEGMENT_GROUPS.index("torso")] = 2.0
    out = bodies.apply_proportions(pose, factors)
    mid = _mid(pose)
    shift = pose[K["neck"]] - mid  # The upper body moves by one more torso.
    upper = [
        K[k]
        for k in KEYPOINTS
        if k.split("_")[-1] in {"head", "neck", "shoulder", "elbow", "wrist"}
    ]
    lower = [i for i in range(14) if i not in upper]
    np.testing.assert_allclose(out[upper], pose[upper] + shift, atol=1e-12)
    np.testing.assert_allclose(out[lower], pose[lower], atol=1e-12)


def test_vary_proportions_keeps_directions_and_scales_by_the_drawn_factors(shipped):
    _, poses = shipped
    poses = poses[-10:]
    out = bodies.vary_proportions(poses, np.random.default_rng(7), spread=0.2)
    # The documented draw order: sizes, then the (N, 8) group factors.
    rng = np.random.default_rng(7)
    size = rng.uniform(0.85, 1.15, len(poses))
    groups = rng.uniform(0.8, 1.2, (len(poses), 8))
    np.testing.assert_allclose(
        bodies.segment_lengths(out), bodies.segment_lengths(poses) * size[:, None] * groups
    )
    np.testing.assert_allclose(_mid(out), _mid(poses), atol=1e-12)
    for child, parent, _ in bodies._CHAIN:

        def bone(p, c=child, q=parent):
            start = _mid(p) if q == "mid_hip" else p[:, K[q]]
            v = p[:, K[c]] - start
            return v / np.linalg.norm(v, axis=1, keepdims=True)

        np.testing.assert_allclose(bone(out), bone(poses), atol=1e-9)


def test_cmu_poses_reproduce_the_shipped_ones(shipped):
    names, poses = shipped
    cmu = bodies.cmu_poses(20, seed=0)
    np.testing.assert_allclose(cmu, poses[[names.index(f"cmu/{i}") for i in range(20)]], atol=1e-6)
    # The CMU model's own proportions, not ours.
    lengths = bodies.segment_lengths(cmu)
    assert abs(lengths[:, bodies.SEGMENT_GROUPS.index("forearm")].mean() - OURS["forearm"]) > 0.05


def test_deepmimic_fk_against_a_hand_computed_knee(wheel):
    with zipfile.ZipFile(wheel) as zf:
        frame = json.loads(zf.read("pybullet_data/data/motions/humanoid3d_walk.txt"))["Frames"][0]

    def rotate(q, v):  # q = (w, x, y, z), unit.
        w, u = q[0], np.asarray(q[1:])
        return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))

    def mul(a, b):
        w1, v1, w2, v2 = a[0], np.asarray(a[1:]), b[0], np.asarray(b[1:])
        return np.array([w1 * w2 - v1 @ v2, *(w1 * v2 + w2 * v1 + np.cross(v1, v2))])

    def unit(q):
        q = np.asarray(q, dtype=float)
        return q / np.linalg.norm(q)

    root, q_root, q_lhip = np.asarray(frame[1:4]), unit(frame[4:8]), unit(frame[30:34])
    # URDF: left_hip joint at (0, 0, -0.339548) in the root, left_knee at (0, -1.686184, 0)
    # in the hip link; pybullet's DeepMimic env scales the URDF by 0.25.
    hip = root + rotate(q_root, 0.25 * np.array([0.0, 0.0, -0.339548]))
    knee = hip + rotate(mul(q_root, q_lhip), 0.25 * np.array([0.0, -1.686184, 0.0]))
    knee_z_up = np.array([knee[0], -knee[2], knee[1]])  # Y up -> z up.
    poses = bodies.deepmimic_poses(wheel, clips=["walk"])["walk"]
    np.testing.assert_allclose(poses[0, K["left_knee"]], knee_z_up, atol=1e-9)


def test_deepmimic_walk_goes_forward_with_its_left_on_the_left(wheel):
    walk = bodies.deepmimic_poses(wheel, clips=["walk"])["walk"]
    mid = _mid(walk)
    heading = mid[-1] - mid[0]
    assert np.linalg.norm(heading[:2]) > 1.0  # Metres walked in the clip.
    left = walk[:, K["left_hip"]] - walk[:, K["right_hip"]]
    up = np.array([0.0, 0.0, 1.0])
    assert (np.cross(up, heading) @ left.T > 0).all()  # up x forward = the body's left.
    stature = _stature(walk)
    assert 1.5 < stature.mean() < 1.8
    assert (walk[:, K["head"], 2] > walk[:, K["neck"], 2]).all()


def test_shipped_deepmimic_rows_regenerate(wheel, shipped):
    arrays = bodies.other_body_arrays(str(wheel), seed=0)
    names, poses = shipped
    assert arrays["names"].tolist() == names
    np.testing.assert_allclose(arrays["poses"], poses, atol=1e-6)
