"""Postures on the floor: the parts that carry them, their IK, motion and verdict."""

from __future__ import annotations

import copy
import json

import mujoco
import numpy as np
import pytest

from humanoid_pose.robot.balance_report import MAX_CONTACT_SLIP, verdict_of, verdict_short
from humanoid_pose.robot.catalog import CATALOG, get_posture, posture_keypoints, posture_qpos
from humanoid_pose.robot.floor import (
    FLOOR_CONTACTS,
    PARTS,
    ContactPointTask,
    body_parts,
    feature_point,
    floor_support_from_keypoints,
    is_floor_support,
    parts_on_floor,
    point_world,
    rest_on_floor,
)
from humanoid_pose.robot.floor_motion import plan_floor_motion
from humanoid_pose.robot.humanoid import FLOOR_SUPPORTS
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.robot.motion import PHASE_NAMES, plan_motion
from humanoid_pose.robot.physics import check_balance, judge_floor_hold, simulate
from humanoid_pose.robot.retarget import detect_support, solve_ik

FLOOR = [n for n, p in CATALOG.items() if is_floor_support(p.support)]


@pytest.fixture(scope="module")
def humanoid():
    return load_humanoid()


def test_the_catalog_has_a_posture_on_every_floor_support():
    assert {CATALOG[n].support for n in FLOOR} == set(FLOOR_SUPPORTS)
    assert {"downward dog", "plank", "kneeling", "child's pose", "lying on the back"} <= set(FLOOR)
    assert get_posture("push-up").name == "plank" and get_posture("savasana").name == (
        "lying on the back"
    )
    for contacts in FLOOR_CONTACTS.values():
        assert set(contacts.required) <= set(PARTS) and contacts.planned <= set(PARTS)


def test_every_body_belongs_to_one_part(humanoid):
    owner = body_parts(humanoid)
    m = humanoid.model
    assert set(owner) == set(range(1, m.nbody))
    assert set(owner.values()) == set(PARTS)  # Our humanoid has a body for each part.
    assert owner[m.body("left_lower_arm").id] == "left_hand"
    assert owner[m.body("right_shin").id] == "right_shin"
    assert owner[m.body("pelvis").id] == "pelvis" and owner[m.body("head").id] == "head"


def test_features_are_where_their_names_say(humanoid):
    data = mujoco.MjData(humanoid.model)
    data.qpos[:] = humanoid.neutral_qpos()
    mujoco.mj_kinematics(humanoid.model, data)

    def at(part, feature):
        return point_world(data, *feature_point(humanoid, part, feature))

    toes, heel = at("left_foot", "toes"), at("left_foot", "heel")
    assert toes[2] == pytest.approx(0.0, abs=1e-6) and heel[2] == pytest.approx(0.0, abs=1e-6)
    assert toes[0] - heel[0] == pytest.approx(0.25, abs=1e-6)  # The sole's length [m].
    assert at("left_foot", "toe tops")[2] == pytest.approx(0.075, abs=1e-6)  # Its height.
    knee = at("left_shin", "knee")
    assert knee[0] > 0.04 and knee[1] > 0.0  # In front of the left knee.
    palm = at("right_hand", "palm")  # The end of the hanging hand: its lowest point.
    from humanoid_pose.robot.floor import part_geoms

    low = humanoid.geom_points(data, part_geoms(humanoid, ["right_hand"])["right_hand"])
    assert palm[1] < 0.0 and palm[2] == pytest.approx(low[:, 2].min(), abs=1e-6)
    with pytest.raises(ValueError, match="no feature"):
        feature_point(humanoid, "left_hand", "toes")


def test_contact_point_task_jacobian_is_the_derivative(humanoid, rng):
    """The task's Jacobian against central differences of its error (1e-6 rad)."""
    import mink

    m = humanoid.model
    q = humanoid.neutral_qpos()
    q[humanoid.qpos_adr] += rng.uniform(-0.3, 0.3, len(humanoid.qpos_adr))
    task = ContactPointTask(m.body("left_lower_arm").id, [0.0, 0.0, -0.36], cost=1.0)
    task.set_target([0.3, 0.2, 0.0])
    config = mink.Configuration(m, q)
    jac = task.compute_jacobian(config)
    eps = 1e-6
    for dof in (*range(6), *humanoid.dof_adr[:8]):
        step = np.zeros(m.nv)
        step[dof] = eps
        plus, minus = mink.Configuration(m, q), mink.Configuration(m, q)
        plus.integrate_inplace(step, 1.0)
        minus.integrate_inplace(-step, 1.0)
        num = (task.compute_error(plus) - task.compute_error(minus)) / (2 * eps)
        np.testing.assert_allclose(jac[:, dof], num, atol=1e-6)


@pytest.mark.parametrize("name", FLOOR)
def test_support_is_read_from_the_pose(humanoid, name):
    """From its keypoints alone (no catalog): the support, then an IK pose resting on
    every part that support names and on none it does not."""
    keypoints = posture_keypoints(name, humanoid)
    assert floor_support_from_keypoints(keypoints) == CATALOG[name].support
    ik = solve_ik(keypoints, humanoid)
    assert ik.support_mode == CATALOG[name].support and ik.support == ()
    contacts = FLOOR_CONTACTS[ik.support_mode]
    down = set(parts_on_floor(humanoid, ik.qpos, tol=0.01))
    assert set(contacts.required) <= down <= contacts.planned, down


@pytest.mark.parametrize("name", ["standing", "tree pose", "warrior ii", "squat", "sitting"])
def test_postures_off_the_floor_have_no_floor_support(humanoid, name):
    keypoints = posture_keypoints(name, humanoid)
    assert floor_support_from_keypoints(keypoints) is None
    assert detect_support(keypoints - keypoints.min(axis=0)) == CATALOG[name].support


def test_rest_on_floor_puts_a_lifted_hand_down(humanoid):
    q = posture_qpos("downward dog", humanoid)
    a = humanoid.root_qpos_adr
    tilted = q.copy()  # Pitched back by 4 deg: the hands off the floor.
    c, s = np.cos(np.deg2rad(-2.0)), np.sin(np.deg2rad(-2.0))
    rot = np.empty(4)
    mujoco.mju_mulQuat(rot, np.array([c, 0.0, s, 0.0]), q[a + 3 : a + 7])
    tilted[a + 3 : a + 7] = rot
    tilted = humanoid.place_on_floor(tilted, "seated")
    assert "left_hand" not in parts_on_floor(humanoid, tilted, tol=0.01)
    rested = rest_on_floor(humanoid, tilted, FLOOR_CONTACTS["hands_feet"].required)
    assert set(FLOOR_CONTACTS["hands_feet"].required) <= set(parts_on_floor(humanoid, rested))


def test_a_floor_pose_is_not_planned_as_a_standing_one(humanoid):
    ik = solve_ik(posture_keypoints("plank", humanoid), humanoid)
    with pytest.raises(ValueError, match="plan_floor_motion"):
        plan_motion(humanoid, ik)
    standing = solve_ik(posture_keypoints("standing", humanoid), humanoid)
    with pytest.raises(ValueError, match="floor supports"):
        plan_floor_motion(humanoid, standing)


@pytest.mark.parametrize("name", FLOOR)
def test_floor_plan_phases_and_contacts(humanoid, name):
    """From standing, each phase named and in order, each planned contact with its point,
    the hold on exactly the parts the support requires."""
    ik = solve_ik(posture_keypoints(name, humanoid), humanoid)
    plan = plan_floor_motion(humanoid, ik, hold=2.0)
    names = [p.name for p in plan.phases]
    assert names[0] == "settle" and names[-1] == "hold" and plan.phases[-1].duration == 2.0
    assert names == sorted(names, key=PHASE_NAMES.index)
    for a, b in zip(plan.phases, plan.phases[1:]):
        assert b.start == pytest.approx(a.end)
    for ph in plan.phases:
        assert set(ph.contacts) | set(ph.touchdown) == set(ph.contact_points)
        assert not (set(ph.contacts) & set(ph.touchdown))
    hold = plan.phases[-1]
    assert hold.floor and set(hold.contacts) == set(FLOOR_CONTACTS[ik.support_mode].required)
    assert plan.floor_contacts == FLOOR_CONTACTS[ik.support_mode]


def _weakened(humanoid, joints, share):
    h = copy.deepcopy(humanoid)
    m = h.model
    for i in range(m.nu):
        if any(j in m.actuator(i).name for j in joints):
            m.actuator_gainprm[i, 0] *= share
            m.actuator_biasprm[i, 1:3] *= share
    return h


def test_a_sagging_plank_fails_the_verdict(humanoid):
    """Held in the pose by its servos for 3 s: the plank rests on hands and feet alone;
    with the hip, spine and knee servos given out it sags onto the floor, and the
    verdict says collapsed, naming what touched."""
    q = posture_qpos("plank", humanoid)
    targets = humanoid.joints_from_qpos(q)
    verdict, summary = judge_floor_hold(humanoid, simulate(humanoid, q, targets, 3.0), "hands_feet")
    assert verdict == "held", summary
    assert summary["max_slip"] < MAX_CONTACT_SLIP and not summary["unplanned_contacts"]
    weak = _weakened(humanoid, ("hip_y", "abdomen_y", "knee"), 0.0)
    verdict, summary = judge_floor_hold(weak, simulate(weak, q, targets, 3.0), "hands_feet")
    assert verdict == "collapsed", summary
    assert {"left_thigh", "right_thigh"} <= set(summary["unplanned_contacts"]), summary
    with pytest.raises(ValueError, match="floor support"):
        judge_floor_hold(humanoid, simulate(humanoid, q, targets, 0.1), "both")


@pytest.fixture(scope="module")
def lying(humanoid):
    ik = solve_ik(posture_keypoints("lying on the back", humanoid), humanoid)
    return check_balance(ik, humanoid, duration=3.0)


@pytest.mark.slow
def test_lying_on_the_back_from_standing_is_held(humanoid, lying):
    """Crouch, sit down, legs out, lie back, and 3 s on the back: held on the planned
    contacts, none other, slip under 2 cm, reached, in one simulation from standing."""
    report = lying
    summary = report.summary()
    assert report.verdict == "held" and report.ok and report.upright, summary
    names = [p["name"] for p in report.phases]
    assert names == ["settle", "crouch", "sit down", "into pose", "lie back", "hold"]
    floor = report.floor
    assert set(floor["required"]) == {"pelvis", "torso"}
    assert all(v >= 0.95 for v in floor["touching_share"].values()), floor
    assert floor["max_slip"] < MAX_CONTACT_SLIP and not floor["unplanned_contacts"], floor
    assert report.reached and report.pose_error < 0.05
    assert not report.joint_limit_violations
    doc = report.to_dict()
    assert doc["verdict"] == "held" and doc["floor"]["required"] == ["pelvis", "torso"]
    json.dumps(doc)
    assert verdict_short(report) == "held" and verdict_of(report) == ("held", None, None)
    # The body ends on its back: pelvis and chest low, the torso about level.
    k = humanoid.keypoint_positions(report.trajectory.qpos[-1])
    assert k[:, 2].max() < 0.3


# Not yet, measured: each gets down onto hands and knees, then kneeling kneels upright
# but its feet slide (collapsed in the hold), child's pose tips over in its hold, plank
# and downward dog fall moving from all fours into the pose (docs/floor_postures.md).
# Strict: a fix shows.
@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="not held from standing yet (issue 26)")
@pytest.mark.parametrize("name", ["downward dog", "plank", "kneeling", "child's pose"])
def test_floor_posture_from_standing_is_held(humanoid, name):
    ik = solve_ik(posture_keypoints(name, humanoid), humanoid)
    report = check_balance(ik, humanoid, duration=2.0)
    assert report.verdict == "held", report.summary()


def test_verdict_of_a_report_written_before_floor_postures():
    class Old:  # upright and fell_at only, as pose.json had them.
        upright = False
        fell_at = 4.25
        fell_phase = "land"
        repaired = False

    assert verdict_of(Old()) == ("fell", 4.25, "land")
    assert verdict_short(Old()) == "fell at 4.2 s (land)"
    Old.upright, Old.repaired = True, True
    assert verdict_short(Old()) == "upright after repair"


# Learned from 150 library images (seed 0): downward dog 40 mm PA-MPJPE (flat baseline
# 150 mm), plank 29 mm (170 mm); bounds x 1.5.
LEARNED_MM = {"downward dog": 60.0, "plank": 44.0}


@pytest.mark.slow
@pytest.mark.parametrize("query", sorted(LEARNED_MM))
def test_floor_posture_is_learned_from_the_library(query, tmp_path):
    """Rendered images of the posture (varied cameras, bodies, floors): a consensus, a
    3D pose near the catalog's and better than the flat guess, on its floor support."""
    from humanoid_pose import learn_pose
    from humanoid_pose.lifting import flat_lift, mirror_3d, pa_mpjpe

    result = learn_pose(
        query, n_images=150, cache_dir=tmp_path, workers=2, progress=False, balance_duration=1.0
    )
    assert result.converged, result.reason
    gt = posture_keypoints(query)

    def error(p):
        return min(float(pa_mpjpe(p, gt)), float(pa_mpjpe(p, mirror_3d(gt))))

    err = error(result.pose_3d.keypoints)
    assert err <= LEARNED_MM[query] / 1000, 1000 * err
    assert err < error(flat_lift(result.pose_2d.keypoints))
    assert result.ik.support_mode == "hands_feet"
    assert result.balance.floor is not None  # Judged as a floor posture.


def test_move_inside_known_answers():
    """A unit square: a point on its edge moved 0.1 in; one deep inside left; the depth
    capped at half the centre's (0.25 of a 0.5 margin asked)."""
    from humanoid_pose.robot.floor import move_inside

    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(move_inside([1.0, 0.5], square, 0.1), [0.9, 0.5], atol=1e-12)
    np.testing.assert_allclose(move_inside([0.5, 0.4], square, 0.1), [0.5, 0.4])
    np.testing.assert_allclose(move_inside([2.0, 0.5], square, 0.5), [0.75, 0.5], atol=1e-12)
    np.testing.assert_allclose(move_inside([3.0, 3.0], square[:2], 0.1), [3.0, 3.0])
