"""Tests of the joint table and the exports (humanoid_pose.run.joint_table and
humanoid_pose.run.exports).

Known answers on hand-made runs (a trajectory written here, so each exported value
has one right answer); the exports of a real run are tested in test_pipeline.py.
The motion CSV is read back as mjlab 1.6.0 reads it (``scripts/csv_to_npz.py``,
``MotionLoader._load_motion``): ``np.loadtxt(path, delimiter=",")``, columns 0-2 the
base position, 3-6 the base quaternion (x, y, z, w; taken to w, x, y, z by
``[:, [3, 0, 1, 2]]``), 7- the joints in ``joint_names`` order.
"""

from __future__ import annotations

import dataclasses
import json
import math

import mujoco
import numpy as np
import pytest

from humanoid_pose.cli import _EXPORT_FORMATS
from humanoid_pose.errors import UnknownNameError
from humanoid_pose.robot import fetch as robot_fetch
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.run import exports
from humanoid_pose.run.joint_table import NEAR_LIMIT, joint_rows
from humanoid_pose.run.learned import LearnedPose
from humanoid_pose.run.records import SavedBalance, SavedTrajectory


def _mjlab_read(path):
    motion = np.loadtxt(path, delimiter=",")
    return motion[:, :3], motion[:, 3:7][:, [3, 0, 1, 2]], motion[:, 7:]


def _random_qpos(h, rng, scale=0.3):
    lo, hi = h.joint_ranges.T
    q = h.neutral_qpos()
    q[h.qpos_adr] = np.clip(q[h.qpos_adr] + scale * rng.standard_normal(len(lo)), lo, hi)
    return q


def _run(h, qpos, trajectory=None, query="tree pose") -> LearnedPose:
    balance = None
    if trajectory is not None:
        t, q = trajectory
        traj = SavedTrajectory(
            time=t, qpos=q, torso_height=None, tilt=None, com_margin=None, phase=None,
            reference_height=None, phase_names=(), phase_starts=np.zeros(0),
            model_name=h.name, model_path=str(h.path),
        )  # fmt: skip
        balance = SavedBalance(
            upright=True, fell_at=None, fell_phase=None, phases=(), repaired=False,
            duration=float(t[-1]), document={}, trajectory=traj,
        )  # fmt: skip
    return LearnedPose(
        query=query,
        source="test",
        seed=0,
        threshold=0.8,
        model=h.name,
        converged=True,
        reason="test",
        joint_targets=h.joints_from_qpos(qpos),
        joint_limits={n: tuple(r) for n, r in zip(h.joint_names, h.joint_ranges)},
        qpos=qpos,
        balance=balance,
    )


@pytest.fixture(scope="module")
def humanoid():
    return load_humanoid()


@pytest.fixture(scope="module")
def g1():
    if not robot_fetch.is_fetched("g1"):
        pytest.skip("the G1 model is not fetched: run `humanoid-pose robots fetch g1`")
    return load_humanoid("g1")


def test_joint_rows_known_answers():
    rows = joint_rows(
        {"knee": math.radians(138.0), "hip": 0.0, "free": 1.0, "out": -0.2},
        {"knee": (math.radians(-5), math.radians(140)), "hip": (-1.0, 2.0), "out": (0.0, 1.0)},
    )
    assert [r.name for r in rows] == ["knee", "hip", "free", "out"]  # The given order.
    knee, hip, free, out = rows
    assert knee.margin == pytest.approx(math.radians(2.0)) and knee.near_limit
    assert knee.target_deg == pytest.approx(138.0)
    assert hip.margin == pytest.approx(1.0) and not hip.near_limit
    assert free.lower is None and free.margin is None and not free.near_limit
    assert out.margin == pytest.approx(-0.2) and out.near_limit  # Outside: negative.
    assert NEAR_LIMIT == pytest.approx(math.radians(5.0))
    with pytest.raises(ValueError, match="finite"):
        joint_rows({"a": float("nan")})
    with pytest.raises(ValueError, match="lower, upper"):
        joint_rows({"a": 0.0}, {"a": (1.0, -1.0)})


def test_the_cli_offers_every_format():
    assert _EXPORT_FORMATS == exports.FORMATS
    assert set(exports.SCHEMAS) == set(exports.FORMATS)


def test_keyframe_name():
    assert exports.keyframe_name("Warrior II (left)") == "warrior_ii_left"
    assert exports.keyframe_name("  ") == "learned_pose"
    assert exports.keyframe_name("ü" * 10) == "learned_pose"


@pytest.mark.parametrize("robot", ["humanoid", "g1"])
def test_the_keyframe_loads_and_reproduces_qpos(robot, humanoid, request, tmp_path):
    h = humanoid if robot == "humanoid" else request.getfixturevalue("g1")
    rng = np.random.default_rng(1)
    q = _random_qpos(h, rng)
    q[h.root_qpos_adr : h.root_qpos_adr + 3] += [0.3, -0.2, 0.05]
    path = exports.export(_run(h, q), "mjcf-keyframe", tmp_path / "out" / "key.xml")
    m = mujoco.MjModel.from_xml_path(str(path))  # From another folder: assets absolute.
    assert (m.nq, m.nu) == (h.model.nq, h.model.nu)
    data = mujoco.MjData(m)
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "tree_pose")
    assert key >= 0
    mujoco.mj_resetDataKeyframe(m, data, key)
    np.testing.assert_allclose(data.qpos, q, rtol=0, atol=1e-9)
    # Each position servo is told its joint's angle: the pose holds with no error.
    for a in range(m.nu):
        j = m.actuator_trnid[a, 0]
        assert data.ctrl[a] == pytest.approx(m.actuator_gear[a, 0] * q[m.jnt_qposadr[j]], abs=1e-9)


def test_motion_csv_reads_back_as_mjlab_reads_it(humanoid, tmp_path):
    h = humanoid
    rng = np.random.default_rng(2)
    # A 10 Hz trajectory between three poses, resampled to 30 fps: positions and
    # angles linear between samples, the root quaternion on the great circle.
    t = np.array([0.0, 0.1, 0.2])
    q = np.stack([_random_qpos(h, rng) for _ in t])
    a = h.root_qpos_adr
    q[:, a : a + 3] = [[0, 0, 0.9], [0.1, 0, 0.9], [0.3, 0.1, 0.8]]
    half = np.radians([0.0, 20.0, 40.0]) / 2  # Yaw 0, 20, 40 deg.
    q[:, a + 3 : a + 7] = np.column_stack([np.cos(half), 0 * half, 0 * half, np.sin(half)])
    path = exports.export(_run(h, q[-1], (t, q)), "motion-csv", tmp_path / "m.csv", fps=30)
    pos, quat, dofs = _mjlab_read(path)
    assert len(pos) == 7  # 0, 1/30, ..., 0.2 s.
    np.testing.assert_allclose(pos[3], q[1, a : a + 3], atol=1e-12)
    np.testing.assert_allclose(pos[1], q[0, a : a + 3] + (q[1, a : a + 3] - q[0, a : a + 3]) / 3)
    yaw = 2 * np.arctan2(quat[:, 3], quat[:, 0])
    np.testing.assert_allclose(np.degrees(yaw), np.arange(7) * 20 / 3, atol=1e-9)
    names = exports.csv_joint_names(h)
    assert len(names) == dofs.shape[1] == h.model.nq - 7
    col = [h.model.jnt_qposadr[h.model.joint(n).id] for n in names]
    np.testing.assert_allclose(dofs[3], q[1, col], atol=1e-12)
    np.testing.assert_allclose(dofs[5], q[1, col] + 2 / 3 * (q[2, col] - q[1, col]), atol=1e-12)
    header = path.read_text().splitlines()[:2]
    assert header[0].startswith("# schema: humanoid-pose.motion-csv 1;")
    assert header[
        1
    ] == "# columns: root_x,root_y,root_z,root_qx,root_qy,root_qz,root_qw," + ",".join(names)


def test_g1_motion_csv_has_mjlabs_joint_order(g1, tmp_path):
    rng = np.random.default_rng(3)
    q = np.stack([_random_qpos(g1, rng) for _ in range(2)])
    path = exports.export(
        _run(g1, q[-1], (np.array([0.0, 0.5]), q)), "motion-csv", tmp_path / "g1.csv", fps=2
    )
    _, quat, dofs = _mjlab_read(path)
    assert dofs.shape == (2, 29)
    assert exports.csv_joint_names(g1) == exports.G1_CSV_JOINTS
    for k, name in enumerate(exports.G1_CSV_JOINTS):
        adr = g1.model.jnt_qposadr[g1.model.joint(name).id]
        np.testing.assert_allclose(dofs[:, k], q[:, adr], atol=1e-12)
    np.testing.assert_allclose(quat, q[:, g1.root_qpos_adr + 3 : g1.root_qpos_adr + 7], atol=1e-12)


def test_motion_npz_bodies_follow_the_frames(humanoid, tmp_path):
    h = humanoid
    rng = np.random.default_rng(4)
    t = np.array([0.0, 0.5, 1.0])
    q = np.stack([_random_qpos(h, rng) for _ in t])
    path = exports.export(_run(h, q[-1], (t, q)), "motion-npz", tmp_path / "m.npz", fps=2)
    with np.load(path) as z:
        assert str(z["schema"]) == "humanoid-pose.motion-npz" and int(z["schema_version"]) == 1
        assert float(z["fps"]) == 2.0 and z["qpos"].shape == (3, h.model.nq)
        np.testing.assert_allclose(z["qpos"], q, atol=1e-12)
        data = mujoco.MjData(h.model)
        data.qpos[:] = q[1]
        mujoco.mj_kinematics(h.model, data)
        np.testing.assert_allclose(z["body_pos_w"][1], data.xpos, atol=1e-12)
        # qvel integrates one frame to the next.
        nxt = q[0].copy()
        mujoco.mj_integratePos(h.model, nxt, z["qvel"][0], 0.5)
        np.testing.assert_allclose(nxt, q[1], atol=1e-9)
        names = list(z["body_names"])
        assert names[0] == "world" and len(names) == h.model.nbody


def test_joints_exports_agree_with_the_run(humanoid, tmp_path):
    q = _random_qpos(humanoid, np.random.default_rng(5))
    run = _run(humanoid, q)
    doc = json.loads(exports.export(run, "joints-json", tmp_path / "j.json").read_text())
    assert (doc["schema"], doc["schema_version"], doc["units"]) == (
        "humanoid-pose.joints-json",
        1,
        "rad",
    )
    assert {j["name"]: j["target"] for j in doc["joints"]} == run.joint_targets
    text = exports.export(run, "joints-csv", tmp_path / "j.csv").read_text().splitlines()
    assert text[0].startswith("# schema: humanoid-pose.joints-csv 1;")
    assert text[1].split(",")[:3] == ["name", "target_rad", "target_deg"]
    rows = {line.split(",")[0]: float(line.split(",")[1]) for line in text[2:]}
    assert rows == run.joint_targets  # repr(): every bit of the float.


def test_what_cannot_be_exported_says_so(humanoid, tmp_path):
    q = humanoid.neutral_qpos()
    run = _run(humanoid, q)
    with pytest.raises(UnknownNameError):
        exports.export(run, "fbx", tmp_path / "x")
    for bad in (0, -1, float("nan"), 1e6, "30"):
        with pytest.raises(ValueError, match="fps"):
            exports.export(run, "joints-json", tmp_path / "x", fps=bad)
    with pytest.raises(exports.ExportError, match="no balance trajectory"):
        exports.export(run, "motion-csv", tmp_path / "x.csv")
    failed = LearnedPose(
        query="sitting", source="t", seed=0, threshold=0.8, model="humanoid",
        converged=False, reason="no cluster reached silhouette 0.8",
    )  # fmt: skip
    with pytest.raises(exports.ExportError, match="no learned pose"):
        exports.export(failed, "joints-json", tmp_path / "x.json")
    other = dataclasses.replace(_run(humanoid, q), qpos=q[:10])
    with pytest.raises(exports.ExportError, match="nq"):
        exports.export(other, "mjcf-keyframe", tmp_path / "x.xml")
    assert not list(tmp_path.iterdir())  # Nothing half-written.
