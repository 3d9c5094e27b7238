"""Tests of humanoid_pose.robot.physics: balance check, simulation, transitions."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from humanoid_pose.robot.balance_report import Trajectory
from humanoid_pose.robot.catalog import get_posture, posture_keypoints, posture_names
from humanoid_pose.robot.floor import is_floor_support
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.robot.motion import PHASE_NAMES, plan_motion
from humanoid_pose.robot.physics import (
    MAX_TILT,
    UPRIGHT_HEIGHT_RATIO,
    check_balance,
    simulate,
    static_torques,
)
from humanoid_pose.robot.retarget import solve_ik
from humanoid_pose.skeleton import MIRROR_PERMUTATION
from tests.utils import assert_close

# The postures on their feet or seat; those on the floor (hands, knees, back) have
# their own verdict and tests (tests/test_floor.py).
STANDING = [n for n in posture_names() if not is_floor_support(get_posture(n).support)]
CATALOG = [(name, mirrored) for name in STANDING for mirrored in (False, True)]


@pytest.fixture(scope="module")
def humanoid():
    return load_humanoid()


@pytest.fixture(scope="module")
def ik(humanoid):
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = solve_ik(posture_keypoints(name, humanoid), humanoid)
        return cache[name]

    return get


@pytest.fixture(scope="module")
def catalog_report(humanoid):
    cache = {}

    def get(name, mirrored):
        if (name, mirrored) not in cache:
            k = posture_keypoints(name, humanoid, mirrored=mirrored)
            cache[name, mirrored] = check_balance(solve_ik(k, humanoid), humanoid, duration=5.0)
        return cache[name, mirrored]

    return get


# Measured per posture (mirror image separate), 5 s hold: the largest torso tilt in
# each phase [deg], the hold's mean keypoint error [mm] and the lowest torso height
# over the planned one. Star lands with 17.7 deg (within the 20 deg fall line, a
# visible lurch; issue 31 asks the motion to improve). With a 1.6 s landing star fell
# (held after a repair, landing at 19.0 deg) and warrior II landed at 12.1 deg; sitting
# sat down with 18.7 deg until its sit-down keyframe put the arms and torso further
# forward (now 9.9).
_MEASURED = {
    ("standing", False): ({"settle": 0.1, "into pose": 0.1, "hold": 0.1}, 0.6, 1.0),
    ("standing", True): ({"settle": 0.1, "into pose": 0.1, "hold": 0.1}, 0.6, 1.0),
    ("tree pose", False): (
        {"settle": 0.1, "weight shift": 0.5, "swing": 1.0, "into pose": 0.8, "hold": 0.4},
        0.0,
        0.999,
    ),
    ("tree pose", True): (
        {"settle": 0.1, "weight shift": 0.6, "swing": 1.0, "into pose": 0.8, "hold": 0.4},
        0.0,
        0.999,
    ),
    ("warrior ii", False): (
        {
            "settle": 0.1,
            "weight shift": 0.6,
            "swing": 1.0,
            "step": 1.8,
            "land": 8.0,
            "into pose": 6.3,
            "hold": 2.9,
        },
        9.2,
        0.975,
    ),
    ("warrior ii", True): (
        {
            "settle": 0.1,
            "weight shift": 0.5,
            "swing": 1.0,
            "step": 1.8,
            "land": 7.8,
            "into pose": 6.0,
            "hold": 2.7,
        },
        7.4,
        0.97,
    ),
    ("t-pose", False): ({"settle": 0.1, "into pose": 0.1, "hold": 0.1}, 0.6, 1.0),
    ("t-pose", True): ({"settle": 0.1, "into pose": 0.1, "hold": 0.1}, 0.6, 1.0),
    ("arms raised", False): ({"settle": 0.1, "into pose": 0.1, "hold": 0.1}, 0.5, 1.0),
    ("arms raised", True): ({"settle": 0.1, "into pose": 0.1, "hold": 0.1}, 0.5, 1.0),
    ("squat", False): ({"settle": 0.1, "into pose": 1.2, "hold": 0.6}, 0.9, 0.997),
    ("squat", True): ({"settle": 0.1, "into pose": 1.2, "hold": 0.6}, 0.9, 0.997),
    ("lunge", False): (
        {
            "settle": 0.1,
            "weight shift": 0.6,
            "swing": 1.0,
            "step": 1.3,
            "land": 4.7,
            "into pose": 2.7,
            "hold": 1.4,
        },
        2.4,
        1.0,
    ),
    ("lunge", True): (
        {
            "settle": 0.1,
            "weight shift": 0.5,
            "swing": 1.0,
            "step": 1.3,
            "land": 4.5,
            "into pose": 3.1,
            "hold": 1.7,
        },
        2.3,
        1.0,
    ),
    ("sitting", False): (
        {"settle": 0.1, "crouch": 2.6, "sit down": 9.9, "into pose": 10.7, "hold": 3.1},
        5.7,
        0.875,
    ),
    ("star", False): (
        {
            "settle": 0.1,
            "weight shift": 0.6,
            "swing": 1.0,
            "step": 1.5,
            "land": 17.7,
            "into pose": 4.9,
            "hold": 1.3,
        },
        6.6,
        0.933,
    ),
}
# Symmetric postures measured the same both ways (the mirror image's run, to 0.1 deg).
for _name in ("sitting", "star"):
    _MEASURED[_name, True] = _MEASURED[_name, False]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "mirrored"), CATALOG)
def test_catalog_posture_reached_from_standing_and_held(humanoid, catalog_report, name, mirrored):
    """Every catalog posture and its mirror image, started from the neutral stance:
    moved into, reached, and held for 5 s without falling, in one simulation."""
    report = catalog_report(name, mirrored)
    summary = report.summary()
    assert report.upright and report.fell_at is None and report.fell_phase is None, summary
    assert report.reached and report.pose_error < 0.05, summary  # [m], mean keypoint.
    names = [p["name"] for p in report.phases]
    assert names[0] == "settle" and names[-1] == "hold", names
    assert report.hold_duration == 5.0
    assert report.duration == pytest.approx(report.phases[-1]["end"], abs=0.05)
    assert report.min_height_ratio >= UPRIGHT_HEIGHT_RATIO and report.max_tilt <= MAX_TILT
    assert not report.joint_limit_violations, summary  # Beyond 2 deg of soft-limit play.
    assert max(report.foot_slip.values(), default=0.0) < 0.02, summary  # [m] in the hold.
    seated = get_posture(name).support == "seated"
    if not seated:
        assert not report.non_foot_contacts, summary
        assert report.com_margin_min > 0.0, summary
    if report.stance_foot_down is not None:  # One foot lifted or stepped: it stayed down.
        assert report.stance_foot_down, summary
        assert report.stance_foot_slip < 0.04, summary  # [m], all motion long.
    json.dumps(report.to_dict())


def test_trajectory_is_the_one_the_verdict_describes(humanoid, catalog_report):
    """The report's trajectory starts in the neutral stance, spans every phase, and
    its own samples give the verdict: none below the fall line or past the tilt limit."""
    report = catalog_report("tree pose", False)
    traj = report.trajectory
    assert_close(traj.qpos[0], humanoid.neutral_qpos(), 1e-9, "starts standing")
    assert traj.phase_names == tuple(p["name"] for p in report.phases)
    assert_close(traj.phase_starts, [p["start"] for p in report.phases], 1e-12, "phase starts")
    assert traj.time[-1] == pytest.approx(report.duration, abs=1e-9)
    assert set(np.unique(traj.phase)) == set(range(len(report.phases)))  # All phases sampled.
    assert traj.phase_at(traj.time[-1]) == "hold"
    assert np.all(traj.torso_height >= UPRIGHT_HEIGHT_RATIO * traj.reference_height)
    assert np.all(traj.tilt <= MAX_TILT)
    assert report.min_torso_height == pytest.approx(traj.torso_height.min(), abs=0.02)
    # In the hold the body is where the IK put it (mean keypoint error [m]).
    held = humanoid.keypoint_positions(traj.qpos[-1])
    assert report.pose_error < 0.01 and np.isfinite(held).all()


def test_phases_of_the_plan(humanoid):
    def names(posture):
        ik = solve_ik(posture_keypoints(posture, humanoid), humanoid)
        plan = plan_motion(humanoid, ik, hold=2.0)
        assert plan.phases[-1].duration == 2.0 and plan.phases[0].start == 0.0
        for a, b in zip(plan.phases, plan.phases[1:]):
            assert b.start == pytest.approx(a.end)
        got = [p.name for p in plan.phases]
        assert got == sorted(got, key=PHASE_NAMES.index)  # Listed in the order they occur.
        return got

    assert names("standing") == ["settle", "into pose", "hold"]
    assert names("tree pose") == ["settle", "weight shift", "swing", "into pose", "hold"]
    # Star's feet are wider apart than a leg reaches with the CoM over the other
    # foot: it hovers at its reach, then lands as the body falls onto it.
    star = ["settle", "weight shift", "swing", "step", "land", "into pose", "hold"]
    assert names("star") == star
    assert names("sitting")[:3] == ["settle", "crouch", "sit down"]


def test_longest_step_and_lead(humanoid, ik):
    """Star's step, planned by the default search and by ``longest_step``: the latter
    hovers the foot at least as far out (measured: 0.28 and 0.35 m of the 0.70 m to
    its spot; catalog warrior II 0.23 and 0.39 of 0.77), the stance foot the one not
    leading; a bad lead is refused."""

    def hover(plan):
        step = next(p for p in plan.phases if p.name == "step")
        land = next(p for p in plan.phases if p.name == "land")
        way = np.subtract(land.swing_to, step.swing_from)[:2]
        return float(np.subtract(step.swing_to, step.swing_from)[:2] @ way / (way @ way))

    star = ik("star")
    default = plan_motion(humanoid, star, hold=1.0)
    longest = plan_motion(humanoid, star, hold=1.0, longest_step=True)
    assert hover(longest) > hover(default) + 0.05, (hover(default), hover(longest))
    for lead in ("left", "right"):
        plan = plan_motion(humanoid, star, hold=1.0, lead=lead)
        assert plan.stance == ("right" if lead == "left" else "left")
        assert next(p for p in plan.phases if p.name == "step").swing == lead
    with pytest.raises(ValueError, match="lead must be"):
        plan_motion(humanoid, star, lead="both")


def _leaning_skeleton(humanoid, degrees):
    """Standing keypoints turned forward about the ankles: leaning far past the toes."""
    k = posture_keypoints("standing", humanoid)
    a = np.deg2rad(degrees)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    pivot = k[12]
    leaning = (k - pivot) @ rot.T + pivot
    leaning[[12, 13], 2] = k[[12, 13], 2]  # Feet stay put.
    return leaning


def test_unbalanced_pose_reported_falling_in_its_phase(humanoid):
    # No CoM task: the IK keeps the lean, the feet flat, the CoM ~0.4 m past the ankles.
    result = solve_ik(_leaning_skeleton(humanoid, 25.0), humanoid, com_cost=0.0)
    assert result.com_margin < -0.1
    report = check_balance(result, humanoid, duration=3.0, repair=False)
    assert not report.upright and not report.reached
    assert not report.statically_stable
    assert report.min_height_ratio < 0.85 or report.max_tilt > MAX_TILT
    # It leans out of its support while moving into the pose (or at the latest once
    # there), and the phase named is the one running at fell_at.
    assert report.fell_phase in ("into pose", "hold")
    phase = next(p for p in report.phases if p["start"] <= report.fell_at < p["end"])
    assert phase["name"] == report.fell_phase
    assert report.trajectory.phase_at(report.fell_at) == report.fell_phase
    doc = json.loads(json.dumps(report.to_dict()))
    assert doc["upright"] is False and doc["fell_phase"] == report.fell_phase


@pytest.mark.slow
def test_balance_repair_changes_pose_and_says_so(humanoid):
    result = solve_ik(_leaning_skeleton(humanoid, 12.0), humanoid, com_cost=0.0)
    assert result.com_margin < 0.0
    report = check_balance(result, humanoid, duration=3.0, repair=True)
    assert report.repair["attempted"] and "statically unstable" in report.repair["reason"]
    assert report.original is not None and report.original["upright"] is False
    assert report.original["fell_phase"] in report.repair["reason"]
    assert report.repaired and report.upright
    assert report.repair["joint_changes_deg"]  # Some joints moved, in degrees.
    # [m] from the lifted pose: the repair gave up some of it for balance.
    assert report.repair["pa_mpjpe_unrepaired"] < report.repair["pa_mpjpe"] < 0.1
    assert report.repair["com_margin_after"] > report.repair["com_margin_before"]
    assert report.ik is not result and report.com_margin_start > 0.0
    json.dumps(report.to_dict())


# |statics - settled servos| [N m] as measured (MuJoCo 3, 2 s settle): the servos hold
# the pose a little sagged, so the two differ by the torque of that sag. Tree pose on
# the left foot, every joint: hip_x 0.5, hip_y 1.3, hip_z 0.5, knee 2.8, ankle_y 3.7,
# ankle_x 5.8, upper body at most 1.1 (abdomen_y). Squat, left + right of each sagittal
# leg joint: hip_y 1.5, knee 0.7, ankle_y 1.5; upper body at most 1.2. Bounds: the
# measured difference x 1.5 + 0.5 N m.
_TORQUE_MEASURED = {
    "tree pose": {
        "hip_x": 0.5,
        "hip_y": 1.3,
        "hip_z": 0.5,
        "knee": 2.8,
        "ankle_y": 3.7,
        "ankle_x": 5.8,
    },
    "squat": {"hip_y": 1.5, "knee": 0.7, "ankle_y": 1.5},
}
_UPPER_BODY_MEASURED = {"tree pose": 1.1, "squat": 1.2}


@pytest.mark.parametrize(("name", "feet"), [("tree pose", ("left",)), ("squat", ("left", "right"))])
def test_static_torques_match_settled_servos(humanoid, ik, name, feet):
    """Known answer: after settling without feed-forward, the servos' torques are the
    statics' torques, within 1.5x the measured difference + 0.5 N m, on every leg joint
    and every upper-body joint. With two feet down the split between the legs is
    indeterminate, so for the (symmetric) squat the left + right sum of each sagittal
    leg joint is compared (the lateral ones, hip_x, hip_z and ankle_x, depend on the
    split: the statics give 9 N m where the servos give 1 for hip_x)."""
    result = ik(name)
    tau = static_torques(humanoid, result.qpos, feet)
    m = humanoid.model
    data = mujoco.MjData(m)
    data.qpos[:] = result.qpos
    act_q = [m.jnt_qposadr[m.actuator_trnid[a, 0]] for a in range(m.nu)]
    data.ctrl[:] = data.qpos[act_q]
    for _ in range(1000):  # 2 s.
        mujoco.mj_step(m, data)
    settled = {m.joint(m.actuator_trnid[a, 0]).name: data.actuator_force[a] for a in range(m.nu)}
    want = dict(zip(humanoid.joint_names, tau))
    for joint, measured in _TORQUE_MEASURED[name].items():
        names = [f"{f}_{joint}" for f in feet]
        err = abs(sum(want[n] for n in names) - sum(settled[n] for n in names))
        assert err <= 1.5 * measured + 0.5, (joint, err)
    upper = [n for n in humanoid.joint_names if not n.startswith(("left_hip", "right_hip"))]
    upper = [n for n in upper if not any(j in n for j in ("knee", "ankle"))]
    assert len(upper) == 13  # abdomen x3, neck x2, shoulders x3 and elbows, both sides.
    worst = max(abs(want[n] - settled[n]) for n in upper)
    assert worst <= 1.5 * _UPPER_BODY_MEASURED[name] + 0.5, worst
    assert abs(want[f"{feet[0]}_knee"]) + abs(want[f"{feet[0]}_hip_y"]) > 20.0  # Loaded.


def test_simulate_same_seed_same_trajectory(humanoid):
    start = humanoid.neutral_qpos()
    targets = {"left_shoulder_x": 1.0}
    a = simulate(humanoid, start, targets, 0.5, ctrl_noise=0.02, seed=7)
    b = simulate(humanoid, start, targets, 0.5, ctrl_noise=0.02, seed=7)
    c = simulate(humanoid, start, targets, 0.5, ctrl_noise=0.02, seed=8)
    assert np.array_equal(a.qpos, b.qpos)
    assert not np.array_equal(a.qpos, c.qpos)


def test_simulate_tracks_a_schedule(humanoid):
    start = humanoid.neutral_qpos()
    schedule = [(0.0, {}), (0.5, {"left_shoulder_x": 1.2, "right_elbow": 1.0})]
    traj = simulate(humanoid, start, schedule, 1.5, sample_hz=50)
    assert len(traj) == 76 and traj.fps == pytest.approx(50.0)
    assert traj.qpos.shape == (76, humanoid.model.nq)
    end = humanoid.joints_from_qpos(traj.qpos[-1])
    # Position servos hold the arm within 3 deg of its target under gravity.
    assert abs(end["left_shoulder_x"] - 1.2) < np.deg2rad(3.0)
    assert abs(end["right_elbow"] - 1.0) < np.deg2rad(3.0)
    assert traj.tilt.max() < np.deg2rad(5.0)
    assert np.all(traj.com_margin > 0.0)


def test_motor_driven_model_runs():
    suite = load_humanoid("dm_suite")
    traj = simulate(suite, suite.neutral_qpos(), {}, 0.3)
    assert np.isfinite(traj.qpos).all() and len(traj) >= 9  # 0.3 s at ~30 Hz (5 ms steps).


def test_bad_inputs(humanoid, ik):
    start = humanoid.neutral_qpos()
    with pytest.raises(ValueError, match=r"start_qpos must be finite of shape \(32,\)"):
        simulate(humanoid, start[:5], {}, 1.0)
    with pytest.raises(ValueError, match="duration"):
        simulate(humanoid, start, {}, 0.0)
    with pytest.raises(ValueError, match="no floor"):
        bare = load_humanoid(scene=False)
        simulate(bare, bare.neutral_qpos(), {}, 0.1)
    with pytest.raises(ValueError, match="increase"):
        simulate(humanoid, start, [(1.0, {}), (0.5, {})], 1.0)
    with pytest.raises(KeyError, match="left_knee"):
        simulate(humanoid, start, {"knee": 0.1}, 0.1)
    with pytest.raises(ValueError, match="duration"):
        check_balance(ik("standing"), humanoid, duration=-1)
    with pytest.raises(ValueError, match="qpos must have shape"):
        Trajectory(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))


def test_joint_limit_violation_is_reported():
    """A neutral stance beyond a joint's range (knee hyperextended 15 deg, range
    -5..140) is reported with its excursion, from the first instant of the motion
    (standing on a knee bent backwards, it then falls, and other joints are pushed
    past their ranges too)."""
    bent = load_humanoid(neutral_joints={"left_knee": np.deg2rad(-20.0)})
    ik = solve_ik(posture_keypoints("standing", bent), bent)
    report = check_balance(ik, bent, duration=0.5, repair=False)
    assert "left_knee" in report.joint_limit_violations
    assert report.joint_limit_violations["left_knee"] == pytest.approx(np.deg2rad(15.0), abs=0.02)
    knee = bent.qpos_adr[bent.joint_index("left_knee")]
    assert report.trajectory.qpos[0, knee] == pytest.approx(np.deg2rad(-20.0))  # From t = 0.


@pytest.mark.parametrize(
    "module", ["model", "catalog", "retarget", "physics", "motion", "controller"]
)
def test_public_names_resolve(module):
    import importlib

    mod = importlib.import_module(f"humanoid_pose.robot.{module}")
    for name in mod.__all__:
        assert hasattr(mod, name), f"humanoid_pose.robot.{module}.__all__ lists missing {name!r}"


@pytest.mark.slow
@pytest.mark.parametrize(("name", "mirrored"), list(_MEASURED))
def test_each_phase_stays_within_its_measured_bounds(catalog_report, name, mirrored):
    """Per posture and phase, the bound is what was measured plus a stated margin (tilt:
    25 % and 0.5 deg, never past the 20 deg fall line; pose error: 50 % and 2 mm;
    height: 0.02 below), so a standing humanoid that starts to sway by 1 deg fails
    where the verdict's own 20 deg would pass it."""
    tilts, error_mm, ratio = _MEASURED[name, mirrored]
    report = catalog_report(name, mirrored)
    traj = report.trajectory
    assert traj.phase_names == tuple(tilts), traj.phase_names
    for k, phase in enumerate(traj.phase_names):
        seen = float(np.degrees(traj.tilt[traj.phase == k].max()))
        bound = min(1.25 * tilts[phase] + 0.5, np.degrees(MAX_TILT))
        assert seen <= bound, f"{name} {phase}: tilt {seen:.1f} deg > {bound:.1f}"
    assert 1000 * report.pose_error <= 1.5 * error_mm + 2.0, report.summary()
    assert report.min_height_ratio >= max(ratio - 0.02, UPRIGHT_HEIGHT_RATIO), report.summary()


def _estimate(frames):
    from humanoid_pose.images.estimation import BlazePoseEstimator

    with BlazePoseEstimator() as estimator:
        return [estimator.estimate(f) for f in frames]


@pytest.mark.slow
@pytest.mark.parametrize("name", STANDING)
def test_every_phase_of_the_video_is_the_motion(humanoid, catalog_report, name, tmp_path):
    """The saved video of each catalog posture, decoded: in every phase a frame is the
    trajectory's sample at that time seen by that frame's camera (a still rendered
    anew, within the codec's error), and in the hold the estimator finds a person
    where the humanoid's keypoints project, in the posture's shape."""
    from humanoid_pose.pictures import render

    traj = catalog_report(name, False).trajectory
    path = render.render_pose_video(traj, tmp_path / "motion.mp4", humanoid=humanoid)
    video, fps = render.read_video(path)
    idx = render.frame_indices(traj.time, fps)
    assert len(video) == len(idx)
    cams = render.pose_video_cameras(humanoid, traj, fps, 15.0)
    phase = traj.phase[idx]
    h, w = video.shape[1:3]
    with render.SceneRenderer(humanoid.model, w, h, multisample=False) as r:
        for k in np.unique(phase):
            frames = np.flatnonzero(phase == k)
            f = frames[len(frames) // 2]
            still = r.render(traj.qpos[idx[f]], cams[f])
            err = np.abs(still.astype(int) - video[f].astype(int)).mean()
            assert err < 4.0, (traj.phase_names[k], err)  # Codec error only [grey levels].
    hold = np.flatnonzero(phase == traj.phase_names.index("hold"))
    # The camera orbits 75 deg in the hold, centred on the held chest's front-left: the
    # estimator is shown the three hold frames that look at the chest most from the
    # front, as a photo would (from the side the far arm and leg are hidden). The video
    # must show the hold from the front: seen failing when the orbit ignored the body's
    # turn (warrior II's hold seen 74-143 deg off its chest, its arms edge-on).
    off = {f: _off_front(humanoid, traj.qpos[idx[f]], cams[f]) for f in hold}
    picks = sorted(hold, key=off.get)[:3]
    assert min(off.values()) < np.radians(30.0), np.degrees(min(off.values()))
    shapes = []
    for f, people in zip(picks, _estimate(video[picks])):
        assert len(people) == 1, (name, f)
        found = people[0].keypoints
        truth = cams[f].projection(w, h).project(humanoid.keypoint_positions(traj.qpos[idx[f]]))
        size = np.ptp(truth[:, 1])
        # Left and right either way round (BlazePose reads some side and back views
        # swapped); NaN where a keypoint was not found (a limb behind the body).
        err = min(
            (np.linalg.norm(found[perm] - truth, axis=1) / size for perm in _LABELS),
            key=lambda e: np.nanmedian(e),
        )
        # Where the humanoid is: the head, neck, shoulders and hips found within 10 % of
        # the body's height in the picture, the median keypoint within 6 % (BlazePose's
        # joints are not the model's sites, and it misreads some limbs: measured, the
        # tree pose's knees and ankles 17-31 % off in its most frontal hold frame, the
        # seated feet up to 67 %; the median 1-4.5 %).
        assert np.all(err[_TORSO] < 0.10) and np.nanmedian(err) < 0.06, (name, f, np.round(err, 3))
        shapes.append(_shape_seen(name, found, size))
    # The posture's shape as the estimator sees it: in 2 of the 3 frames, and no frame
    # against it (a frame where a keypoint it needs is hidden says nothing).
    assert False not in shapes and shapes.count(True) >= 2, (name, shapes)


def _off_front(humanoid, qpos: np.ndarray, camera) -> float:
    """Angle [rad] between where the chest faces and where the camera is, horizontally."""
    from humanoid_pose.skeleton import KEYPOINT_INDEX as K

    k = humanoid.keypoint_positions(qpos)
    facing = np.cross(k[K["left_shoulder"]] - k[K["right_shoulder"]], [0.0, 0.0, 1.0])[:2]
    to_camera = (np.asarray(camera.position) - k[K["neck"]])[:2]
    cos = facing @ to_camera / (np.linalg.norm(facing) * np.linalg.norm(to_camera))
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def _swapped(parts: tuple[str, ...]) -> np.ndarray:
    """The keypoint order with left and right exchanged for ``parts`` only."""
    from humanoid_pose.skeleton import KEYPOINT_INDEX as K

    perm = np.arange(14)
    for part in parts:
        perm[[K[f"left_{part}"], K[f"right_{part}"]]] = K[f"right_{part}"], K[f"left_{part}"]
    return perm


# As labelled; the legs, the arms or both exchanged left for right (BlazePose reads
# some side views so, one limb pair at a time).
_LEGS, _ARMS = ("hip", "knee", "ankle"), ("shoulder", "elbow", "wrist")
_TORSO = [0, 1, 2, 3, 8, 9]  # head, neck, shoulders, hips (KEYPOINTS order)
_LABELS = (np.arange(14), _swapped(_LEGS), _swapped(_ARMS), MIRROR_PERMUTATION)


def _shape_seen(name: str, k: np.ndarray, size: float) -> bool | None:
    """Whether 2D keypoints (image y down) show the posture's shape; None where a
    keypoint the check needs was not found (hidden), True for postures without one."""
    from humanoid_pose.skeleton import KEYPOINT_INDEX as K

    y = k[:, 1]
    ankles = y[[K["left_ankle"], K["right_ankle"]]]
    wrists = y[[K["left_wrist"], K["right_wrist"]]]
    shoulders = np.mean(y[[K["left_shoulder"], K["right_shoulder"]]])
    checks = {
        "tree pose": (ankles, lambda: np.ptp(ankles) > 0.15 * size),  # Foot raised high.
        "warrior ii": (
            wrists,
            lambda: np.abs(wrists - shoulders).max() < 0.1 * size,
        ),  # Arms level.
        "arms raised": (wrists, lambda: wrists.max() < y[K["head"]]),  # Hands above the head.
        "standing": (ankles, lambda: np.ptp(ankles) < 0.05 * size),  # Both feet down.
        "t-pose": (ankles, lambda: np.ptp(ankles) < 0.05 * size),
    }
    if name not in checks:
        return True
    needed, check = checks[name]
    return bool(check()) if np.isfinite(needed).all() else None
