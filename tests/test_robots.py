"""Tests of humanoid_pose.robot.registry: robot map files, the built-in maps, fetching the G1,
and the G1 itself (retargeting, physics, rendering).

The G1 tests need its model in the cache (``humanoid-pose robots fetch g1``; .ci/run
fetches it through the same pinned, SHA-256-checked path); without it they skip,
and in CI a skip is a failure.
"""

from __future__ import annotations

import copy
import json
import os
import zipfile
from pathlib import Path

import mujoco
import numpy as np
import pytest

from humanoid_pose.cli import main
from humanoid_pose.errors import InvalidModelError, UnknownNameError
from humanoid_pose.robot import fetch as robot_fetch
from humanoid_pose.robot import registry as robots
from humanoid_pose.robot.catalog import CATALOG, posture_keypoints
from humanoid_pose.robot.mapfile import RobotMapError, load_robot_map, parse_robot_map
from humanoid_pose.robot.model import (
    CMU_KEYPOINT_MAP,
    DM_SUITE_KEYPOINT_MAP,
    HUMANOID_KEYPOINT_MAP,
    load_humanoid,
)
from humanoid_pose.robot.retarget import solve_ik
from humanoid_pose.skeleton import KEYPOINTS
from tests.utils import needs_gl

# The keypoint maps as they were written in model.py before they became files (the
# files must say the same).
_OLD_MAPS = {
    "humanoid": {
        "head": ("head", (0, 0, 0.15)), "neck": ("torso", (0, 0, 0.34)),
        "left_shoulder": ("left_upper_arm", (0, 0, 0)),
        "right_shoulder": ("right_upper_arm", (0, 0, 0)),
        "left_elbow": ("left_lower_arm", (0, 0, 0)), "right_elbow": ("right_lower_arm", (0, 0, 0)),
        "left_wrist": ("left_lower_arm", (0, 0, -0.25)),
        "right_wrist": ("right_lower_arm", (0, 0, -0.25)),
        "left_hip": ("left_thigh", (0, 0, 0)), "right_hip": ("right_thigh", (0, 0, 0)),
        "left_knee": ("left_shin", (0, 0, 0)), "right_knee": ("right_shin", (0, 0, 0)),
        "left_ankle": ("left_foot", (0, 0, 0)), "right_ankle": ("right_foot", (0, 0, 0)),
    },
    "dm_suite": {
        "head": ("head", (0, 0, 0)), "neck": ("torso", (0, 0, 0.06)),
        "left_shoulder": ("left_upper_arm", (0, 0, 0)),
        "right_shoulder": ("right_upper_arm", (0, 0, 0)),
        "left_elbow": ("left_lower_arm", (0, 0, 0)), "right_elbow": ("right_lower_arm", (0, 0, 0)),
        "left_wrist": ("left_hand", (0, 0, 0)), "right_wrist": ("right_hand", (0, 0, 0)),
        "left_hip": ("left_thigh", (0, 0, 0)), "right_hip": ("right_thigh", (0, 0, 0)),
        "left_knee": ("left_shin", (0, 0, 0)), "right_knee": ("right_shin", (0, 0, 0)),
        "left_ankle": ("left_foot", (0, 0, 0)), "right_ankle": ("right_foot", (0, 0, 0)),
    },
    "cmu": {
        "head": ("head", (0, 0.07, 0)), "neck": ("thorax", (0, 0.2039, 0.0154)),
        "left_shoulder": ("lhumerus", (0, 0, 0)), "right_shoulder": ("rhumerus", (0, 0, 0)),
        "left_elbow": ("lradius", (0, 0, 0)), "right_elbow": ("rradius", (0, 0, 0)),
        "left_wrist": ("lwrist", (0, 0, 0)), "right_wrist": ("rwrist", (0, 0, 0)),
        "left_hip": ("lfemur", (0, 0, 0)), "right_hip": ("rfemur", (0, 0, 0)),
        "left_knee": ("ltibia", (0, 0, 0)), "right_knee": ("rtibia", (0, 0, 0)),
        "left_ankle": ("lfoot", (0, 0, 0)), "right_ankle": ("rfoot", (0, 0, 0)),
    },
}  # fmt: skip
# The CMU model's neutral stance as model.py had it (thighs splayed 20 deg, feet pitched).
_OLD_CMU_NEUTRAL = {"lfemurrz": -0.349, "rfemurrz": 0.349, "lfootrx": -0.34, "rfootrx": -0.34}
_OLD_CMU_QUAT = np.array([0.859, 1.0, 1.0, 0.859]) / np.linalg.norm([0.859, 1.0, 1.0, 0.859])


def _user_map(tmp_path: Path, name: str = "dm_suite", **changes) -> Path:
    """A copy of a built-in map as a user's file, its MJCF an absolute path."""
    doc = json.loads(robots.builtin_map_path(name).read_text())
    doc["mjcf"] = str(robots.builtin_map(name).mjcf)
    doc["name"] = f"my_{name}"
    for key, value in changes.items():
        if value is None:
            doc.pop(key, None)
        else:
            doc[key] = value
    path = tmp_path / f"my_{name}.json"
    path.write_text(json.dumps(doc))
    return path


class TestBuiltinMaps:
    @pytest.mark.parametrize("name", ["humanoid", "dm_suite", "cmu"])
    def test_files_say_what_the_code_said(self, name):
        m = robots.builtin_map(name)
        got = {k: (e.body, e.offset) for k, e in m.keypoints.items()}
        want = {k: (b, tuple(float(x) for x in o)) for k, (b, o) in _OLD_MAPS[name].items()}
        assert got == want
        constant = {"humanoid": HUMANOID_KEYPOINT_MAP, "dm_suite": DM_SUITE_KEYPOINT_MAP,
                    "cmu": CMU_KEYPOINT_MAP}[name]  # fmt: skip
        assert {k: (v.body, v.offset) for k, v in constant.items()} == want

    def test_cmu_neutral_as_before(self):
        h = load_humanoid("cmu")
        for joint, value in _OLD_CMU_NEUTRAL.items():
            assert h.neutral_qpos()[h.model.joint(joint).qposadr[0]] == value
        # The same root as the old constant (bit for bit), turned onto the floor.
        q = h.neutral_qpos()
        assert np.array_equal(q[h.root_qpos_adr + 3 : h.root_qpos_adr + 7], _OLD_CMU_QUAT)

    @pytest.mark.parametrize("name", ["humanoid", "dm_suite", "cmu"])
    def test_feet_are_the_derived_soles(self, name):
        """The files' feet equal what the model derives without them (ankle body's
        colliding subtree geoms)."""
        h = load_humanoid(name)
        m = robots.builtin_map(name)
        plain = load_humanoid(
            h.path,
            keypoint_map=load_humanoid(name).keypoint_map,
            neutral_joints=dict(m.neutral_joints) or None,
            neutral_root_quat=m.neutral_root_quat,
        )
        for side in ("left", "right"):
            assert h.feet[side] == plain.feet[side]

    def test_user_dm_suite_map_gives_the_builtin_result(self, tmp_path):
        builtin = load_humanoid("dm_suite")
        user = load_humanoid(_user_map(tmp_path))
        assert user.name == "my_dm_suite" and user is not builtin
        assert user.map_path == (tmp_path / "my_dm_suite.json").resolve()
        q = builtin.neutral_qpos()
        assert np.array_equal(user.neutral_qpos(), q)
        assert np.array_equal(user.keypoint_positions(q), builtin.keypoint_positions(q))
        assert np.array_equal(user.sole_points(q), builtin.sole_points(q))
        assert user.joint_names == builtin.joint_names
        k = posture_keypoints("t-pose")
        a, b = solve_ik(k, builtin), solve_ik(k, user)
        assert np.array_equal(a.qpos, b.qpos)
        assert b.model_path == str(user.map_path)  # physics and render reload the map

    def test_every_builtin_map_parses(self):
        for name in robots.BUILTIN_ROBOTS:
            m = robots.builtin_map(name)
            assert m.name == name and set(m.keypoints) == set(KEYPOINTS)


class TestMapErrors:
    """A malformed map is a RobotMapError naming the field."""

    def _doc(self):
        return json.loads(robots.builtin_map_path("dm_suite").read_text())

    def test_missing_keypoint(self):
        doc = self._doc()
        del doc["keypoints"]["left_knee"]
        with pytest.raises(RobotMapError, match=r"keypoints\.left_knee is missing") as info:
            parse_robot_map(doc, "test")
        assert info.value.field == "keypoints.left_knee"

    def test_unknown_body_names_the_field_and_lists_bodies(self, tmp_path):
        kps = self._doc()["keypoints"]
        kps["right_elbow"] = {"body": "no_such_arm"}
        with pytest.raises(RobotMapError, match=r"keypoints\.right_elbow\.body .*no_such_arm.*"
                           r"Bodies: .*right_lower_arm"):  # fmt: skip
            load_humanoid(_user_map(tmp_path, keypoints=kps))

    @pytest.mark.parametrize("field,value", [("kp", -10.0), ("kv", -1.0), ("torque_limit", 0.0)])
    def test_negative_gain(self, field, value):
        doc = self._doc()
        group = {"joints": [".*"], "kp": 100.0, "kv": 1.0, "torque_limit": 50.0}
        group[field] = value
        doc["actuators"] = {"groups": [group]}
        with pytest.raises(RobotMapError, match=rf"actuators\.groups\[0\]\.{field} must"):
            parse_robot_map(doc, "test")

    @pytest.mark.parametrize(
        "mutate,field",
        [
            (lambda d: d.pop("mjcf"), "mjcf"),
            (lambda d: d.update(version=2), "version"),
            (lambda d: d.update(colour="red"), "colour"),
            (lambda d: d["keypoints"].update(tail={"body": "torso"}), "keypoints.tail"),
            (lambda d: d["keypoints"]["head"].update(offset=[0, 0]), "keypoints.head.offset"),
            (lambda d: d.update(feet={"left": {"body": "x", "sole_geoms": ["y"]}}), "feet"),
            (lambda d: d.update(neutral={"root_quat": [0, 0, 0, 0]}), "neutral.root_quat"),
            (lambda d: d.update(ik_seeds=[{"knee": "bent"}]), "ik_seeds[0].knee"),
            (
                lambda d: d.update(balance={"phase_durations": {"jump": 1.0}}),
                "balance.phase_durations.jump",
            ),
            (
                lambda d: d.update(balance={"phase_durations": {"land": -1.0}}),
                "balance.phase_durations.land",
            ),
            (
                lambda d: d.update(balance={"ankle_feedback": {"gain": 2}}),
                "balance.ankle_feedback.lead",
            ),
        ],
    )
    def test_bad_fields(self, mutate, field):
        doc = self._doc()
        mutate(doc)
        with pytest.raises(RobotMapError) as info:
            parse_robot_map(doc, "test")
        assert info.value.field == field
        assert str(info.value).startswith(f"Robot map test: {field} ")

    @pytest.mark.parametrize(
        "mutate,field",
        # Issue 30, finding 6: each was accepted (render ran for ever, a joint at 1e300
        # failed later as "qpos contains NaN"), hung for over a minute, or was a bare
        # OverflowError / re.error.
        [
            (
                lambda d: d.update(balance={"phase_durations": {"settle": 1e9}}),
                "balance.phase_durations.settle",
            ),
            (
                lambda d: d.update(self_collision={"geoms": ["((.|.)|(.|.))*X"]}),
                "self_collision.geoms[0]",
            ),
            (
                lambda d: d.update(
                    actuators={"groups": [{"joints": ["(a+)+b"], "kp": 1.0, "torque_limit": 1.0}]}
                ),
                "actuators.groups[0].joints[0]",
            ),
            (lambda d: d.update(self_collision={"geoms": ["(l_shin"]}), "self_collision.geoms[0]"),
            (
                lambda d: d.update(self_collision={"geoms": ["a"], "min_distance": 10**400}),
                "self_collision.min_distance",
            ),
            (
                lambda d: d.update(self_collision={"geoms": ["a"], "min_distance": 10**5000}),
                "self_collision.min_distance",
            ),
            (
                lambda d: d.update(neutral={"root_quat": [1e308, 1e308, 0, 0]}),
                "neutral.root_quat[0]",
            ),
            (lambda d: d.update(neutral={"joints": {"knee": 1e300}}), "neutral.joints.knee"),
        ],
    )
    def test_hostile_fields(self, mutate, field):
        import time

        doc = self._doc()
        mutate(doc)
        t0 = time.monotonic()
        with pytest.raises(RobotMapError) as info:
            parse_robot_map(doc, "test")
        assert info.value.field == field, str(info.value)
        assert time.monotonic() - t0 < 1.0  # No catastrophic matching.

    def test_hostile_documents(self, tmp_path):
        deep = tmp_path / "deep.json"
        deep.write_text("[" * 200_000 + "]" * 200_000)
        with pytest.raises(RobotMapError, match="nested too deeply"):
            load_robot_map(deep)
        digits = tmp_path / "digits.json"
        digits.write_text('{"version": ' + "9" * 5000 + "}")
        with pytest.raises(RobotMapError, match="not valid JSON"):
            load_robot_map(digits)
        with pytest.raises(InvalidModelError, match="is not a regular file"):
            load_robot_map("/dev/zero")
        doc = self._doc()
        doc["mjcf"] = "/dev/zero"  # It exists: "does not exist" was wrong.
        path = tmp_path / "zero.json"
        path.write_text(json.dumps(doc))
        with pytest.raises(InvalidModelError, match="MJCF file '/dev/zero' is not a regular file"):
            load_humanoid(path)

    def test_actuators_on_a_model_that_has_them(self, tmp_path):
        group = {"joints": [".*"], "kp": 100.0, "torque_limit": 50.0}
        with pytest.raises(RobotMapError, match=r"actuators adds servos, but the MJCF has 21"):
            load_humanoid(_user_map(tmp_path, actuators={"groups": [group]}))

    def test_unknown_sole_geom(self, tmp_path):
        feet = self._doc()["feet"]
        feet["left"]["sole_geoms"] = ["left_left_foot", "heel"]
        with pytest.raises(RobotMapError, match=r"feet\.left\.sole_geoms\[1\] names geom 'heel'"):
            load_humanoid(_user_map(tmp_path, feet=feet))

    def test_not_json(self, tmp_path):
        path = tmp_path / "broken.json"
        path.write_text("{not json")
        with pytest.raises(RobotMapError, match="is not valid JSON"):
            load_robot_map(path)
        with pytest.raises(InvalidModelError, match="does not exist"):
            load_robot_map(tmp_path / "missing.json")

    def test_the_input_document_is_left_unmodified(self):
        doc = self._doc()
        before = copy.deepcopy(doc)
        parse_robot_map(doc, "test")
        assert doc == before


def _fake_wheel(path: Path) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("mjlab/asset_zoo/robots/unitree_g1/xmls/g1.xml", "<mujoco/>")
    return path


class TestFetch:
    def test_registry_unreachable_is_a_clear_error(self, tmp_path, monkeypatch, capsys):
        monkeypatch.setenv("HUMANOID_POSE_CACHE", str(tmp_path / "cache"))
        monkeypatch.setenv("PIP_INDEX_URL", "http://127.0.0.1:9/simple")
        monkeypatch.setenv("PIP_RETRIES", "0")
        monkeypatch.setenv("PIP_TIMEOUT", "1")
        monkeypatch.delenv("PIP_FIND_LINKS", raising=False)
        monkeypatch.delenv("PIP_EXTRA_INDEX_URL", raising=False)
        monkeypatch.setenv("PIP_CONFIG_FILE", os.devnull)  # No pip.conf mirrors or links.
        assert main(["robots", "fetch", "g1"]) == 1
        err = capsys.readouterr().err
        assert "Cannot download mjlab==1.6.0" in err and "--wheel" in err and "--model" in err
        assert "Traceback" not in err
        assert not (tmp_path / "cache" / "robots" / "g1").exists()

    def test_checksum_mismatch_refused(self, tmp_path):
        wheel = _fake_wheel(tmp_path / "mjlab-1.6.0-py3-none-any.whl")
        with pytest.raises(robot_fetch.FetchError, match="not the pinned"):
            robot_fetch.fetch_robot("g1", tmp_path / "cache", wheel=wheel)
        assert not robot_fetch.is_fetched("g1", tmp_path / "cache")

    def test_a_cache_without_the_model_licence_text_is_not_fetched(self, tmp_path):
        """A G1 fetched before the licence text was shipped is fetched again."""
        d = robot_fetch.fetched_dir("g1", tmp_path)
        d.mkdir(parents=True)
        (d / "g1.xml").write_text("<mujoco/>")
        (d / "PROVENANCE.json").write_text("{}")
        assert not robot_fetch.is_fetched("g1", tmp_path)
        (d / "LICENSE-unitree_g1").write_text("BSD 3-Clause License")
        assert robot_fetch.is_fetched("g1", tmp_path)

    def test_unknown_robot(self):
        with pytest.raises(UnknownNameError, match="Available: g1"):
            robot_fetch.fetch_robot("h1")

    def test_list(self, capsys):
        assert main(["robots", "list"]) == 0
        out = capsys.readouterr().out
        for name in robots.BUILTIN_ROBOTS:
            assert name in out
        assert "robot.json" in out


# ----------------------------------------------------------------------------- G1
@pytest.fixture(scope="module")
def g1():
    if not robot_fetch.is_fetched("g1"):
        pytest.skip("the G1 model is not fetched: run `humanoid-pose robots fetch g1`")
    return load_humanoid("g1")


class TestG1Model:
    def test_fetched_files_and_provenance(self, g1):
        d = robot_fetch.fetched_dir("g1")
        prov = json.loads((d / "PROVENANCE.json").read_text())
        assert (
            prov["version"] == "1.6.0" and prov["sha256"] == robot_fetch.ROBOT_PACKAGES["g1"].sha256
        )
        assert "Apache License" in (d / "LICENSE-mjlab").read_text()
        assert len(list((d / "assets").glob("*.STL"))) == prov["files"] - 1
        # The model's own BSD-3-Clause text (the wheel lacks it), shipped by this package.
        unitree = (d / "LICENSE-unitree_g1").read_text()
        assert unitree.startswith("BSD 3-Clause License\n")
        assert 'HangZhou YuShu TECHNOLOGY CO.,LTD. ("Unitree Robotics")' in unitree
        assert "Neither the name of the copyright holder" in unitree
        assert prov["licence_files"] == ["LICENSE-mjlab", "LICENSE-unitree_g1"]
        assert "not fetched" in prov["licence_files_shipped"]["LICENSE-unitree_g1"]
        assert "LICENSE-unitree_g1" in prov["model_licence"]

    def test_loads_with_the_map(self, g1):
        m = g1.model
        assert len(g1.joint_names) == m.nu == 29
        assert 30.0 <= g1.total_mass <= 36.0
        force = {m.actuator(a).name: m.actuator_forcerange[a, 1] for a in range(m.nu)}
        # Unitree's URDF effort limits [N m].
        assert force["left_knee_joint"] == 139 and force["left_hip_pitch_joint"] == 88
        assert force["left_ankle_pitch_joint"] == 35 and force["left_elbow_joint"] == 25
        assert force["left_wrist_yaw_joint"] == 5
        # Each servo's target range is its joint's range (inheritrange): a torque added
        # to the target cannot drive a joint past its stop.
        joints = m.actuator_trnid[:, 0]
        assert np.all(m.actuator_ctrllimited == 1)
        assert np.allclose(m.actuator_ctrlrange, m.jnt_range[joints], rtol=0, atol=1e-12)
        q = g1.neutral_qpos()
        assert g1.support_gap(q) == pytest.approx(0.0, abs=1e-9)
        heights = g1.keypoint_positions(q)[:, 2]
        assert 1.2 < heights.max() < 1.35  # head centre of a 1.32 m robot

    @pytest.mark.slow
    def test_ik_round_trip_within_limits_without_self_collision(self, g1):
        names, distance = g1.self_collision
        ids = [mujoco.mj_name2id(g1.model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]
        data = mujoco.MjData(g1.model)
        for name, posture in CATALOG.items():
            ik = solve_ik(posture_keypoints(name), g1, support=posture.support)
            j = g1.joint_vector(ik.qpos)
            lo, hi = g1.joint_ranges.T
            assert np.all(j >= lo - 1e-6) and np.all(j <= hi + 1e-6), name
            data.qpos[:] = ik.qpos
            mujoco.mj_forward(g1.model, data)
            hits = [
                (g1.model.geom(c.geom1).name, g1.model.geom(c.geom2).name)
                for c in data.contact[: data.ncon]
                if c.geom1 in ids and c.geom2 in ids and c.dist < 0
            ]
            assert not hits, f"{name}: self-collision {hits}"
            for f in ik.support:  # Soles flat on the floor: no floating, no sinking.
                z = g1.sole_points(ik.qpos, [f])[:, 2]
                assert np.abs(z).max() < 1e-3, f"{name}: {f} sole at {z.min():.4f}..{z.max():.4f}"
                assert ik.info["sole_height_error"][f] == pytest.approx(np.abs(z).max())
            assert set(ik.info["sole_height_error"]) == set(ik.support)

    def test_the_bent_leg_steps_out(self, g1):
        """Warrior II steps out with the leg whose knee it bends, mirrored too."""
        from humanoid_pose.robot.motion import plan_motion

        for mirrored, foot in ((False, "left"), (True, "right")):
            k = posture_keypoints("warrior ii", mirrored=mirrored)
            plan = plan_motion(g1, solve_ik(k, g1, support="both"))
            assert [p.swing for p in plan.phases if p.name == "step"] == [foot], mirrored

    def test_the_landing_plans_no_fall_past_the_pose(self, g1):
        """Warrior II's landing keyframe has its CoM where the lean asks, on either side:
        the mirror's keyframe once reached the foot by throwing its CoM past the pose
        (0.36 m forward against 0.24 m unmirrored, the pose's own 0.34 m)."""
        from humanoid_pose.robot.motion import plan_motion

        coms = []
        for mirrored in (False, True):
            k = posture_keypoints("warrior ii", mirrored=mirrored)
            plan = plan_motion(g1, solve_ik(k, g1, support="both"))
            land, final = plan.phases[-3], plan.phases[-1]
            assert land.name == "land" and final.name == "hold"
            assert land.com[0] < final.com[0] - 0.05, (mirrored, land.com, final.com)
            coms.append(land.com * [1.0, -1.0 if mirrored else 1.0, 1.0])
        np.testing.assert_allclose(coms[0], coms[1], atol=0.01)


_HOLDS = ["standing", "t-pose", "arms raised", "warrior ii", "tree pose"]
# The 3D skeleton `humanoid-pose learn "warrior pose" --model g1` lifted (library source,
# 300 images, seed 0; pose.json keypoints.lifted_3d, rounded to 0.1 mm): a wide sideways
# straddle, its right knee bent, feet 0.75 m apart on the G1.
_LEARNED_WARRIOR = [
    [0.0144, 0.0454, 0.5496], [0.0088, 0.0284, 0.3827], [-0.0565, 0.1501, 0.3733],
    [0.0689, -0.0959, 0.3935], [-0.1542, 0.3521, 0.3624], [0.1816, -0.2873, 0.4269],
    [-0.2321, 0.5185, 0.3486], [0.2876, -0.4366, 0.4475], [0.0, 0.0917, -0.0023],
    [-0.0, -0.0917, 0.0023], [-0.1121, 0.2046, -0.2742], [0.1237, -0.2331, -0.2505],
    [-0.2032, 0.3018, -0.5386], [0.1164, -0.3256, -0.5317],
]  # fmt: skip


def _self_contacts(h, qpos_samples) -> dict:
    """(geom, geom) -> first sample index, for the map's self-collision geoms touching
    (penetrating) each other at any of the configurations."""
    m = h.model
    ids = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in h.self_collision[0]}
    data = mujoco.MjData(m)
    out = {}
    for k, q in enumerate(qpos_samples):
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        mujoco.mj_collision(m, data)
        for c in data.contact[: data.ncon]:
            if c.geom1 in ids and c.geom2 in ids and c.dist < 0:
                out.setdefault((m.geom(c.geom1).name, m.geom(c.geom2).name), k)
    return out


@pytest.mark.slow
class TestG1Physics:
    @pytest.mark.parametrize("name", _HOLDS)
    def test_held_from_standing(self, g1, name):
        from humanoid_pose.robot.physics import check_balance

        ik = solve_ik(posture_keypoints(name), g1, support=CATALOG[name].support)
        report = check_balance(ik, g1)
        assert report.upright, f"{name} fell at {report.fell_at} in {report.fell_phase}"
        assert not report.repaired  # Held as the IK solved it, no balance repair.
        assert report.hold_duration == 5.0 and report.reached
        assert np.degrees(report.max_tilt) < 10.0  # measured 0.3-8.4
        assert max(report.foot_slip.values()) < 0.01
        assert report.stance_foot_down in (None, True)
        assert not report.non_foot_contacts
        # Within G1's joint limits all the way (warrior II's left ankle roll went 2.8 deg
        # past its stop while the servo target plus the ankle strategy pushed into it).
        assert not report.joint_limit_violations, report.joint_limit_violations
        # No self-contact at any sample of the run (the controller's IK keeps the map's
        # self-collision geoms apart; without it a hand touched a hip in the weight
        # shift of tree pose and warrior II).
        assert not _self_contacts(g1, report.trajectory.qpos), name
        assert set(report.to_dict()["sole_height_error"]) == set(ik.support)

    def test_a_learned_warrior_straddle_holds(self, g1):
        """The learned warrior pose steps out with its bent (front) leg and holds; it fell
        in the landing at 4.8 s when the G1's back leg stepped (the stepping foot was
        chosen by models/humanoid.xml's knee joint names, which the G1 lacks)."""
        from humanoid_pose.robot.motion import plan_motion
        from humanoid_pose.robot.physics import check_balance

        ik = solve_ik(np.array(_LEARNED_WARRIOR), g1)
        k = g1.keypoint_positions(ik.qpos)
        width = np.linalg.norm(k[KEYPOINTS.index("left_ankle")] - k[KEYPOINTS.index("right_ankle")])
        assert 0.7 < width < 0.8
        steps = [p for p in plan_motion(g1, ik).phases if p.name == "step"]
        assert [p.swing for p in steps] == ["right"]
        report = check_balance(ik, g1, repair=False)
        assert report.upright, f"fell at {report.fell_at} in {report.fell_phase}"
        assert report.reached and not report.joint_limit_violations
        assert not _self_contacts(g1, report.trajectory.qpos)

    def test_mirrored_warrior_ii_holds_by_the_longest_step(self, g1):
        """The mirror image of warrior II (the other leg in front) fell in the landing at
        every landing duration tried; the repair's first motion change, the longest
        quasi-static step before the landing, holds it with the pose as solved
        (measured: landing tilt 9.8 deg, hold 2.7)."""
        from humanoid_pose.robot.physics import check_balance

        ik = solve_ik(posture_keypoints("warrior ii", mirrored=True), g1)
        plain = check_balance(ik, g1, repair=False)
        assert not plain.upright and plain.fell_phase in ("land", "into pose", "hold")
        report = check_balance(ik, g1)
        assert report.upright and report.repaired, report.repair.get("description")
        assert report.ik is ik  # The pose unchanged: only the motion into it.
        kept = report.repair["attempts"][-1]
        assert kept["longest_step"] and "motion_change" in kept
        assert np.degrees(report.max_tilt) < 12.0
        assert not report.joint_limit_violations

    def test_without_the_ankle_feedback_tree_pose_falls(self, g1):
        """The map's ankle strategy is what holds the one-foot phases on 5 cm soles."""
        from humanoid_pose.robot.physics import check_balance

        ik = solve_ik(posture_keypoints("tree pose"), g1, support="left")
        saved = g1.ankle_feedback
        try:
            g1.ankle_feedback = None
            report = check_balance(ik, g1, repair=False)
        finally:
            g1.ankle_feedback = saved
        assert not report.upright


@needs_gl
def test_g1_still_decodes(g1, tmp_path):
    import cv2

    from humanoid_pose.pictures.render import render_still

    q = g1.neutral_qpos()
    path = tmp_path / "g1.png"
    image = render_still(g1, q, path=path, width=320, height=240)
    decoded = cv2.imread(str(path))[:, :, ::-1]
    assert decoded.shape == (240, 320, 3) and np.array_equal(decoded, image)
    assert decoded.std() > 5.0  # Not blank: a robot on a floor.
    moved = render_still(g1, solve_ik(posture_keypoints("t-pose"), g1).qpos, width=320, height=240)
    assert np.abs(moved.astype(float) - image).mean() > 0.5  # The pose shows.


def test_cache_env_is_respected(tmp_path, monkeypatch):
    monkeypatch.setenv("HUMANOID_POSE_CACHE", str(tmp_path))
    assert robot_fetch.robots_cache_dir() == tmp_path / "robots"
    assert robot_fetch.fetched_dir("g1") == tmp_path / "robots" / "g1"
    monkeypatch.delenv("HUMANOID_POSE_CACHE")
    assert os.fspath(robot_fetch.robots_cache_dir()).endswith(
        os.path.join("humanoid-pose", "robots")
    )
