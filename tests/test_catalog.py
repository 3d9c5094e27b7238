"""Tests of humanoid_pose.robot.catalog: lookups, data sanity, floor contact, mirror images."""

from __future__ import annotations

import json

import numpy as np
import pytest

from humanoid_pose.errors import UnknownNameError
from humanoid_pose.robot.catalog import (
    CATALOG,
    CATALOG_PATH,
    Posture,
    get_posture,
    mirror_joints,
    posture_keypoints,
    posture_qpos,
    posture_support,
    related_postures,
    root_quat_from_rpy,
)
from humanoid_pose.robot.floor import FLOOR_CONTACTS, is_floor_support, parts_on_floor
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.skeleton import MIRROR_PERMUTATION
from tests.utils import assert_close, kp

REQUIRED = (
    "standing",
    "tree pose",
    "warrior ii",
    "t-pose",
    "arms raised",
    "squat",
    "lunge",
    "sitting",
    "star",
)


@pytest.fixture(scope="module")
def humanoid():
    return load_humanoid()


def test_required_postures_present():
    assert set(REQUIRED) <= set(CATALOG)


@pytest.mark.parametrize(
    ("query", "name"),
    [
        ("Standing Pose", "standing"),
        ("tree", "tree pose"),
        ("VRKSASANA", "tree pose"),
        ("warrior pose", "warrior ii"),
        ("warrior 2", "warrior ii"),
        ("Virabhadrasana II", "warrior ii"),
        ("T_pose", "t-pose"),
        ("  arms-up ", "arms raised"),
        ("jumping jack", "star"),
    ],
)
def test_lookup_by_synonym(query, name):
    assert get_posture(query).name == name


def test_unknown_posture_lists_every_posture():
    with pytest.raises(UnknownNameError) as info:
        get_posture("handstand")
    for name in CATALOG:
        assert name in str(info.value)
    with pytest.raises(TypeError):
        get_posture(3)


def test_names_and_synonyms_are_unique():
    seen: dict[str, str] = {}
    for p in CATALOG.values():
        for n in (p.name, *p.synonyms):
            key = " ".join(n.replace("-", " ").replace("_", " ").split())
            assert seen.setdefault(key, p.name) == p.name, f"{n!r} names two postures"


def test_json_entries_complete():
    raw = json.loads(CATALOG_PATH.read_text())
    for e in raw["postures"]:
        assert {"name", "synonyms", "tags", "support", "mirrorable", "description"} <= set(e)
        assert e["description"]


def test_joints_exist_and_within_limits(humanoid):
    for p in CATALOG.values():
        for name, value in p.joints.items():
            lo, hi = humanoid.joint_ranges[humanoid.joint_index(name)]
            assert lo - 1e-9 <= value <= hi + 1e-9, (p.name, name, np.rad2deg(value))
        for mirrored in (False, True):
            q = posture_qpos(p, humanoid, mirrored=mirrored)
            v = humanoid.joint_vector(q)
            lo, hi = humanoid.joint_ranges.T
            assert np.all(v >= lo - 1e-9) and np.all(v <= hi + 1e-9), p.name


def _signed_margin(point, poly):
    n = len(poly)
    dists = []
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        e = b - a
        normal = np.array([e[1], -e[0]]) / np.linalg.norm(e)
        dists.append(-(point - a) @ normal)
    return min(dists)


@pytest.mark.parametrize("name", list(CATALOG))
def test_support_on_floor_and_com_inside(name, humanoid):
    p = CATALOG[name]
    for mirrored in (False, True) if p.mirrorable else (False,):
        q = posture_qpos(p, humanoid, mirrored=mirrored)
        support = posture_support(p, mirrored=mirrored)
        if support == "seated":
            # The pelvis rests on the floor; the feet do not carry the body.
            assert q[2] < 0.3
            continue
        if is_floor_support(support):
            # Every part its support names is on the floor (1 cm), no part it does not
            # name touches it, and the CoM is 1.5 cm inside what touches.
            contacts = FLOOR_CONTACTS[support]
            down = set(parts_on_floor(humanoid, q, tol=0.01))
            assert set(contacts.required) <= down, (name, down)
            assert down <= contacts.planned, (name, down - contacts.planned)
            poly = humanoid.support_polygon(q, "seated", contact_tol=0.01)
            assert _signed_margin(humanoid.com(q)[:2], poly) > 0.015, name
            continue
        feet = ("left", "right") if support == "both" else (support,)
        for foot in feet:
            z = np.sort(humanoid.sole_points(q, (foot,))[:, 2])[:4]
            # Each support sole is flat on the floor (2 mm).
            assert_close(z, np.zeros(4), 2e-3, f"{name} {foot} sole")
        for foot in {"left", "right"} - set(feet):
            assert humanoid.sole_points(q, (foot,))[:, 2].min() > 0.05  # Lifted foot.
        # Statically stable: the CoM is at least 1.5 cm inside the support polygon.
        poly = humanoid.support_polygon(q, feet)
        assert _signed_margin(humanoid.com(q)[:2], poly) > 0.015, name


@pytest.mark.parametrize("name", [n for n, p in CATALOG.items() if p.mirrorable])
def test_mirrored_posture_is_reflection(name, humanoid):
    k = posture_keypoints(name, humanoid)
    km = posture_keypoints(name, humanoid, mirrored=True)
    reflected = k[MIRROR_PERMUTATION] * [1.0, -1.0, 1.0]
    assert_close(km, reflected, 1e-9, name)
    assert not np.allclose(km, k, atol=1e-3)


def test_mirror_joints_random_configurations(humanoid, rng):
    lo, hi = humanoid.joint_ranges.T
    for _ in range(3):
        joints = dict(zip(humanoid.joint_names, rng.uniform(lo, hi)))
        k = humanoid.keypoint_positions(humanoid.qpos_from_joints(joints))
        km = humanoid.keypoint_positions(humanoid.qpos_from_joints(mirror_joints(joints)))
        assert_close(km, k[MIRROR_PERMUTATION] * [1.0, -1.0, 1.0], 1e-9)
    assert mirror_joints(mirror_joints(joints)) == joints


def test_tree_pose_on_one_leg_and_symmetric_postures(humanoid):
    tree = get_posture("tree")
    assert tree.support == "left" and tree.mirrorable
    assert posture_support(tree, mirrored=True) == "right"
    k = posture_keypoints("tree pose", humanoid)
    # The right ankle sits near the inner left thigh, above the left knee.
    ankle, knee = k[kp("right_ankle")], k[kp("left_knee")]
    assert ankle[2] > knee[2] + 0.05
    assert abs(ankle[1] - knee[1]) < 0.15
    for name in ("standing", "t-pose", "arms raised", "squat", "star"):
        assert not CATALOG[name].mirrorable


def test_related_postures_share_words():
    related = {p.name for p in related_postures("warrior ii")}
    assert "lunge" in related and "tree pose" in related
    for p in related_postures("standing"):
        assert p.words & get_posture("standing").words


def test_root_quaternion():
    q = root_quat_from_rpy((0.0, 0.0, np.pi / 2))
    assert_close(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], 1e-12)
    assert np.linalg.norm(root_quat_from_rpy((0.3, -0.2, 1.0))) == pytest.approx(1.0)


def test_posture_validation():
    with pytest.raises(UnknownNameError, match="seated"):
        Posture("x", (), (), {}, "hands", False, "")
    with pytest.raises(ValueError, match="not finite"):
        Posture("x", (), (), {"left_knee": float("nan")}, "both", False, "")
    p = Posture("x", ["a"], ["b"], {"left_knee": 0.1}, "both", False, "")
    with pytest.raises(TypeError):
        p.joints["left_knee"] = 0.2  # Read-only mapping: the catalog cannot be edited.
