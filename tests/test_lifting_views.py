"""Tests for humanoid_pose.lifting.views: one 3D pose from many member photos.

Ground truth: catalog postures of the humanoid seen by known scaled orthographic
cameras (azimuth within +-45 deg of the front, elevation -10 to +20 deg, upright),
every view normalized to the unit box as the clustering does, and by pinhole
phone cameras 2.5-4 m away (640 x 480 px, f = 512 px).
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.lifting import (
    Pose3D,
    box_lenses,
    canonicalize,
    lift_views,
    mirror_3d,
    pa_mpjpe,
)
from humanoid_pose.lifting.camera import upright_rotation, view_angles
from humanoid_pose.robot.catalog import posture_keypoints
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.run.learned import LearnedPose
from humanoid_pose.run.report import lifted_row
from humanoid_pose.skeleton import MIRROR_PERMUTATION, mirror, normalize
from tests.utils import kp


def _views(pose, n, rng, spread=45.0, noise=0.0):
    """(n, 14, 2) box-normalized views of a body-frame pose, with their angles."""
    az = rng.uniform(-spread, spread, n)
    el = rng.uniform(-10.0, 20.0, n)
    out = []
    for a, e in zip(az, el):
        uv = pose @ upright_rotation(a, e)[:2].T
        out.append(uv + rng.normal(0.0, noise * np.ptp(uv, axis=0).max(), uv.shape))
    return normalize(np.array(out)), az, el


@pytest.fixture(scope="module")
def tree():
    return canonicalize(posture_keypoints("tree pose"))[0]


@pytest.fixture(scope="module")
def exact_tree(tree):
    rng = np.random.default_rng(0)
    u, az, el = _views(tree, 12, rng)
    return u, az, el, lift_views(u, noise=0.0)


@pytest.mark.parametrize("posture", ["tree pose", "lunge"])
def test_exact_views_recover_the_pose(posture, exact_tree):
    # Measured 0.2 mm (tree) and 0.1 mm (lunge); the bound leaves room for the solver.
    if posture == "tree pose":
        gt, res = canonicalize(posture_keypoints(posture))[0], exact_tree[3]
    else:
        gt = canonicalize(posture_keypoints(posture))[0]
        res = lift_views(_views(gt, 12, np.random.default_rng(1))[0], noise=0.0)
    assert isinstance(res, Pose3D) and res.method == "views"
    assert res.noise == 0.0  # What the fit was told, recorded with it.
    assert pa_mpjpe(res.keypoints, gt) < 0.005
    # The depth reflection is the rival candidate, and it is far worse.
    assert len(res.candidates) == 2 and res.candidates[0].score < res.candidates[1].score
    assert pa_mpjpe(res.candidates[1].keypoints, gt) > 0.05
    assert res.ambiguity is None  # Anatomy rules the reflection out: the views decide.


def test_a_reflection_that_anatomy_allows_is_reported_undecided(caplog):
    # A stride with straight knees and elbows: its front/back reflection (the other leg
    # and arm forward) is as feasible, and scaled orthographic views of the two are
    # identical, so no fit can choose. Measured: chosen 213 mm from the truth, 0.1 mm
    # from the reflection, rival cost +0.0 %.
    h = load_humanoid()
    q = h.qpos_from_joints(
        {"right_hip_y": 0.35, "left_hip_y": -0.35, "left_shoulder_y": 0.7, "right_shoulder_y": -0.5}
    )
    gt = canonicalize(h.keypoint_positions(q))[0]
    reflection = gt * [-1.0, 1.0, 1.0]
    assert pa_mpjpe(gt, reflection) > 0.15  # The two are far apart.
    with caplog.at_level(logging.WARNING, logger="humanoid_pose.lifting.views"):
        res = lift_views(_views(gt, 12, np.random.default_rng(0))[0], noise=0.0)
    assert res.ambiguity is not None and "candidates[1]" in res.ambiguity
    assert res.ambiguity in caplog.text  # Not only in the result: the log says it.
    # The pose and its rival are the truth and its reflection, in some order.
    pose, rival = res.keypoints, res.candidates[1].keypoints
    pair = min(
        max(pa_mpjpe(pose, gt), pa_mpjpe(rival, reflection)),
        max(pa_mpjpe(pose, reflection), pa_mpjpe(rival, gt)),
    )
    assert pair < 0.005
    # The run's summary says so too, and pose.json keeps the words.
    run = LearnedPose("stride", "test", 0, 0.8, "humanoid", True, "test", pose_3d=res)
    assert res.ambiguity in lifted_row(run)
    assert run.to_dict()["lifting"]["views"]["ambiguity"] == res.ambiguity


def test_planar_posture_is_recovered_within_its_ambiguity():
    # A standing body is nearly planar: views that turn about the vertical leave its
    # width against their obliqueness to the priors. Measured 5.0 mm; flat guess 12.6.
    gt = canonicalize(posture_keypoints("standing"))[0]
    res = lift_views(_views(gt, 12, np.random.default_rng(2))[0], noise=0.0)
    assert pa_mpjpe(res.keypoints, gt) < 0.010


def test_member_cameras_are_where_the_photos_were_taken(exact_tree):
    u, az, el, res = exact_tree
    m = res.members
    assert len(m) == len(u) and m.inlier.all() and not m.swapped.any()
    assert np.abs(m.azimuth - az).max() < 2.0, (m.azimuth - az).round(1)
    assert np.abs(m.elevation - el).max() < 2.0, (m.elevation - el).round(1)
    # Each member camera reprojects the pose onto its member.
    for i, cam in enumerate(m.cameras):
        assert np.abs(cam.project(res.keypoints) - u[i]).max() < 2e-3
    assert res.reprojection_error_normalized < 1e-3


def test_result_does_not_depend_on_member_order(exact_tree):
    u, _, _, res = exact_tree
    order = np.random.default_rng(5).permutation(len(u))
    again = lift_views(u[order], noise=0.0)
    assert np.abs(again.keypoints - res.keypoints).max() < 1e-3
    assert np.abs(again.members.azimuth - res.members.azimuth[order]).max() < 0.1


def test_mirrored_members_give_the_mirrored_pose(exact_tree):
    u, az, _, res = exact_tree
    mirrored = lift_views(mirror(u, axis_x=0.5), noise=0.0)
    assert np.abs(mirrored.keypoints - mirror_3d(res.keypoints)).max() < 5e-3
    assert np.abs(mirrored.members.azimuth + res.members.azimuth).max() < 1.0


def test_another_posture_is_flagged_not_averaged_in(tree):
    rng = np.random.default_rng(3)
    u, _, _ = _views(tree, 16, rng, noise=0.01)
    squat = canonicalize(posture_keypoints("squat"))[0]
    others, _, _ = _views(squat, 2, rng, noise=0.01)
    res = lift_views(np.concatenate([u, others]), noise=0.01)
    assert not res.members.inlier[-2:].any()
    assert res.members.inlier[:-2].mean() >= 0.9
    assert res.members.weight[-2:].max() < 0.2 * res.members.weight[:-2].min()
    # Measured 9 mm; with the two squats averaged in, the approximate pose is off.
    assert pa_mpjpe(res.keypoints, tree) < 0.02


def test_swapped_labels_are_swapped_back(tree):
    rng = np.random.default_rng(4)
    u, _, _ = _views(tree, 14, rng, noise=0.005)
    u[3] = u[3][MIRROR_PERMUTATION]  # The detector called the left side right.
    res = lift_views(u, noise=0.005)
    assert res.members.swapped[3] and res.members.inlier[3]
    assert res.members.swapped.sum() == 1
    assert pa_mpjpe(res.keypoints, tree) < 0.015


def test_missing_keypoints_are_skipped(tree):
    rng = np.random.default_rng(6)
    u, _, _ = _views(tree, 12, rng, noise=0.005)
    u[0, kp("left_wrist")] = np.nan
    u[1, [kp("head"), kp("right_ankle")]] = np.nan
    u[2, :8] = np.nan  # Six left: too few, skipped.
    res = lift_views(u, noise=0.005)
    assert res.members.cameras[2] is None and not res.members.inlier[2]
    assert np.isnan(res.members.azimuth[2])
    assert res.members.inlier[[0, 1]].all()
    assert pa_mpjpe(res.keypoints, tree) < 0.015


def test_input_is_left_unmodified(exact_tree):
    u = exact_tree[0][:4].copy()
    before = u.copy()
    lift_views(u, noise=0.0)
    np.testing.assert_array_equal(u, before)


@pytest.mark.parametrize(
    "poses",
    [
        np.zeros((3, 14, 3)),  # wrong shape
        np.zeros((14, 2)),  # one pose, not a stack
        np.full((3, 14, 2), np.nan),  # nothing visible
    ],
)
def test_bad_shapes_are_clear_errors(poses):
    with pytest.raises(InvalidKeypointsError):
        lift_views(poses)


def test_fewer_than_two_usable_members_is_a_clear_error(exact_tree):
    u = exact_tree[0][:3].copy()
    u[1:, :10] = np.nan
    with pytest.raises(InvalidKeypointsError, match="at least 2 usable members"):
        lift_views(u)
    inf = exact_tree[0][:3].copy()
    inf[0, 0, 0] = np.inf
    with pytest.raises(InvalidKeypointsError, match="infinite"):
        lift_views(inf)


def test_bad_arguments(exact_tree):
    u = exact_tree[0][:4]
    with pytest.raises(ValueError, match="weights"):
        lift_views(u, weights=[1.0, -1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="noise"):
        lift_views(u, noise=float("nan"))
    with pytest.raises(ValueError, match="perspective"):
        lift_views(u, camera="perspective")


def _phone_photos(pose, n, rng, distance=(2.5, 4.0)):
    """(n, 14, 2) pinhole photos [px] of a body-frame pose: 640 x 480, f = 512 px."""
    out = []
    for a, e in zip(rng.uniform(-45.0, 45.0, n), rng.uniform(-10.0, 20.0, n)):
        x = pose @ upright_rotation(a, e).T + [rng.uniform(-0.4, 0.4), 0.0, rng.uniform(*distance)]
        out.append(512.0 * x[:, :2] / x[:, 2:] + [320.0, 240.0])
    return np.array(out)


@pytest.fixture(scope="module")
def phone_warrior():
    gt = canonicalize(posture_keypoints("warrior ii"))[0]
    return gt, _phone_photos(gt, 12, np.random.default_rng(11))


def test_phone_photos_are_fitted_as_pinhole_views(phone_warrior):
    gt, px = phone_warrior
    got = lift_views(px, noise=0.0, image_size=(640, 480))
    # Measured 0.3 mm; fitted as scaled orthographic views the same photos give
    # 43 mm (the near arm looks longer: a twisted body explains it).
    assert pa_mpjpe(got.keypoints, gt) < 0.005
    weak = lift_views(normalize(px), noise=0.0)
    assert pa_mpjpe(weak.keypoints, gt) > 0.015
    cams = got.members.cameras
    # The typical lens (0.8 x 640 px) is a prior; the fit keeps it within 1 % here.
    assert all(c.model == "perspective" and abs(c.focal_length / 512.0 - 1) < 0.03 for c in cams)
    for i, cam in enumerate(cams):  # Measured under 0.1 px.
        assert np.abs(cam.project(got.keypoints) - px[i]).max() < 1.0
    assert got.reprojection_error < 0.5  # [px]


def test_a_wider_lens_than_the_typical_one_is_found():
    gt = canonicalize(posture_keypoints("warrior ii"))[0]
    rng = np.random.default_rng(13)
    px = []  # Photos taken 2-3 m away with f = 350 px: the prior says 512.
    for a, e in zip(rng.uniform(-45.0, 45.0, 12), rng.uniform(-10.0, 20.0, 12)):
        x = gt @ upright_rotation(a, e).T + [rng.uniform(-0.4, 0.4), 0.0, rng.uniform(2.0, 3.0)]
        px.append(350.0 * x[:, :2] / x[:, 2:] + [320.0, 240.0])
    got = lift_views(np.array(px), noise=0.0, image_size=(640, 480))
    # Measured 0.4 mm, focal lengths 351-370 px.
    assert pa_mpjpe(got.keypoints, gt) < 0.005
    focal = np.array([c.focal_length for c in got.members.cameras])
    assert np.median(focal) == pytest.approx(350.0, rel=0.03) and focal.max() < 400.0


def test_box_lenses_keep_normalized_members_pinhole_views(phone_warrior):
    gt, px = phone_warrior
    # Photos of the mirror-image person, mirrored by the alignment, are photos of
    # the person: normalized and mirrored, with their lenses carried along.
    rng = np.random.default_rng(12)
    other = _phone_photos(mirror_3d(gt), 6, rng)
    both = np.concatenate([px, other])
    flip = np.r_[np.zeros(len(px), bool), np.ones(len(other), bool)]
    boxes = normalize(both)
    boxes[flip] = mirror(boxes[flip], axis_x=0.5)
    focal, principal = box_lenses(both, np.tile([640, 480], (len(both), 1)), 512.0, flip)
    got = lift_views(boxes, noise=0.0, focal_length=focal, principal_point=principal)
    assert pa_mpjpe(got.keypoints, gt) < 0.005 and got.members.inlier.all()


def test_box_lenses_known_answer():
    # A pose whose box spans x 100..300, y 50..450 px: extent 400 px, centre (200, 250).
    kp_px = np.zeros((1, 14, 2))
    kp_px[0, :, 0] = np.linspace(100.0, 300.0, 14)
    kp_px[0, :, 1] = np.linspace(50.0, 450.0, 14)
    focal, principal = box_lenses(kp_px, [[640, 480]], 512.0)
    assert focal == pytest.approx([512.0 / 400.0])
    # Image centre (320, 240) -> ((320 - 200) / 400 + 0.5, (240 - 250) / 400 + 0.5).
    np.testing.assert_allclose(principal, [[0.8, 0.475]])
    _, mirrored = box_lenses(kp_px, [[640, 480]], 512.0, [True])
    np.testing.assert_allclose(mirrored, [[0.2, 0.475]])
    with pytest.raises(InvalidKeypointsError, match="image_sizes"):
        box_lenses(kp_px, [[640, 480], [640, 480]], 512.0)


def test_bad_lenses_are_clear_errors(exact_tree):
    u = exact_tree[0][:4]
    with pytest.raises(ValueError, match="image_size"):
        lift_views(u, image_size=(640, 480, 3))
    with pytest.raises(ValueError, match="focal_length"):
        lift_views(u, focal_length=[1.0, 2.0])
    with pytest.raises(ValueError, match="focal_length"):
        lift_views(u, focal_length=-1.0)
    with pytest.raises(ValueError, match="principal_point"):
        lift_views(u, focal_length=2.0, principal_point=[np.nan, 0.5])


@pytest.mark.parametrize("az, el", [(0.0, 0.0), (30.0, 10.0), (-120.0, -5.0), (179.0, 45.0)])
def test_upright_camera_angles_round_trip(az, el):
    rot = upright_rotation(az, el)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert abs(rot[0, 2]) < 1e-12  # Level: the image x axis is horizontal.
    got = view_angles(rot)
    assert got[0] == pytest.approx(az) and got[1] == pytest.approx(el)
    # A frontal camera sees the body's left (+y) on the image's right (+x).
    if az == 0.0:
        assert (rot @ [0.0, 1.0, 0.0])[0] > 0.99


def test_keypoint_jacobian_is_the_derivative_of_the_keypoints():
    """Known answer: the skeleton fit's analytic Jacobian (hinges, root rotation
    vector, segment factors) against central differences of its own keypoints,
    at random configurations within the bounds; tolerance 1e-6 m per unit."""
    from humanoid_pose.lifting.skeleton_fit import HumanoidViewsFit

    fit = HumanoidViewsFit(load_humanoid(), 0.02)
    rng = np.random.default_rng(3)
    lo = np.where(np.isfinite(fit.lo), fit.lo, -1.0)
    hi = np.where(np.isfinite(fit.hi), fit.hi, 1.0)
    for _ in range(3):
        params = rng.uniform(0.9 * lo, 0.9 * hi)
        kp, jac = fit.keypoint_jacobian(params)
        np.testing.assert_allclose(kp, fit.keypoints(params), atol=1e-12)
        # The forward-difference fallback (models with other joint types) agrees.
        np.testing.assert_allclose(fit._differenced_jacobian(params)[1], jac, atol=1e-5)
        for j in range(fit.size):
            if fit.s_pos.start <= j < fit.s_pos.stop:
                assert not jac[:, :, j].any()  # The root position is a gauge.
                continue
            step = np.zeros(fit.size)
            step[j] = 1e-6
            numeric = (fit.keypoints(params + step) - fit.keypoints(params - step)) / 2e-6
            np.testing.assert_allclose(jac[:, :, j], numeric, atol=1e-6, err_msg=f"column {j}")


@pytest.fixture(scope="module")
def other_bodies():
    """Ground truth that is not our humanoid (tests/data/other_bodies_README.md): real
    motion capture (DeepMimic frames, each segment group's length varied +-20 %) and
    the CMU humanoid, every 7th DeepMimic frame and every 5th CMU sample."""
    from pathlib import Path

    with np.load(Path(__file__).parent / "data" / "other_bodies.npz") as npz:
        names, poses = [str(n) for n in npz["names"]], npz["poses"]
    deepmimic = [i for i, n in enumerate(names) if n.startswith("deepmimic/")][::7]
    cmu = [i for i, n in enumerate(names) if n.startswith("cmu/")][::5]
    return {names[i]: canonicalize(poses[i])[0] for i in deepmimic + cmu}


@pytest.mark.slow
def test_other_bodies_are_lifted_from_their_views(other_bodies):
    """lift_views on bodies the humanoid is not, 12 views within +-45 deg, 1 % noise.
    Measured on all 40 varied DeepMimic frames: median 10.7 mm, worst 25.9 mm (kick);
    on the 20 CMU samples (two view draws each): median 13 mm, worst 64 mm (cmu/5,
    an arm across the body), and 4 of 40 lifts chose the depth reflection (165-216 mm;
    the rival candidate 10-43 mm), 2 of them flagged as ambiguous. The flat guess of
    one view: median 131 mm."""
    errors, flats, rivals = {}, {}, {}
    for k, (name, truth) in enumerate(sorted(other_bodies.items())):
        u, _, _ = _views(truth, 12, np.random.default_rng(k), noise=0.01)
        res = lift_views(u, noise=0.01)
        errors[name] = float(pa_mpjpe(res.keypoints, truth))
        rivals[name] = min(float(pa_mpjpe(c.keypoints, truth)) for c in res.candidates[1:])
        flat = np.column_stack([np.zeros(14), u[0, :, 0], -u[0, :, 1]])
        flats[name] = float(pa_mpjpe(flat, truth))
    shown = {n: round(1000 * e) for n, e in errors.items()}
    deepmimic = [e for n, e in errors.items() if n.startswith("deepmimic/")]
    cmu = [e for n, e in errors.items() if n.startswith("cmu/")]
    assert len(deepmimic) == 6 and len(cmu) == 4
    assert np.median(deepmimic) < 0.015 and max(deepmimic) < 0.035, shown
    assert np.median(cmu) < 0.025 and max(cmu) < 0.07, shown
    assert all(errors[n] < 0.5 * flats[n] for n in errors), (shown, flats)
    # The lift is the better of its candidates wherever one is near the truth.
    assert all(errors[n] <= rivals[n] for n in errors), (shown, rivals)


def test_bundle_adjustment_agrees_with_scipy_least_squares():
    """The hand-kept bundle adjustment (Levenberg-Marquardt, cameras eliminated by the
    Schur complement, whitened, robust weights; kept by hand for its speed: many small
    solves inside the lift's budget) against scipy's trust-region least squares on the
    same small problem: six exact scaled-orthographic views of a known configuration
    (joints and proportions varied), both from the same perturbed start, scipy on the
    plain reprojection residual over the noise floor plus the fit's own priors.
    Tolerances: each within 5 mm of the truth after similarity alignment, and of each
    other within 3 mm."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    from humanoid_pose.lifting.skeleton_fit import HumanoidViewsFit

    fit = HumanoidViewsFit(load_humanoid(), 0.01)
    rng = np.random.default_rng(5)
    nq, n = fit.s_q.stop, 6
    truth = np.zeros(fit.size)
    lo, hi = fit.lo[fit.s_q] + 0.1, fit.hi[fit.s_q] - 0.1
    truth[fit.s_q] = np.clip(fit.q0 + rng.normal(0.0, 0.25, nq), lo, hi)
    truth[fit.s_scale] = rng.normal(0.0, 0.04, fit.s_scale.stop - fit.s_scale.start)
    body = fit.keypoints(truth)
    rot = np.stack(
        [upright_rotation(a, e) for a, e in zip(np.linspace(-60, 60, n), rng.uniform(-5, 20, n))]
    )
    scale = rng.uniform(0.8, 1.2, n) / fit.height
    trans = rng.normal(0.0, 0.05, (n, 2))
    un = scale[:, None, None] * (body @ rot[:, :2].transpose(0, 2, 1)) + trans[:, None]
    mask = np.ones((n, 14), dtype=bool)
    start = truth.copy()
    start[fit.s_q] = np.clip(
        truth[fit.s_q] + rng.normal(0.0, 0.08, nq), fit.lo[fit.s_q], fit.hi[fit.s_q]
    )
    turn = Rotation.from_rotvec(rng.normal(0.0, 0.05, (n, 3))).as_matrix()
    cams0 = (turn @ rot, scale * 1.05, trans + 0.01)
    floor = 0.005

    params, *_ = fit.bundle_adjust(start, cams0, un, mask, np.ones(n), floor)

    def unpack(x):
        c = x[fit.size :].reshape(n, 6)
        return x[: fit.size], Rotation.from_rotvec(c[:, :3]).as_matrix(), np.exp(c[:, 3]), c[:, 4:]

    def residuals(x):
        p, r, s, t = unpack(x)
        proj = s[:, None, None] * (fit.keypoints(p) @ r[:, :2].transpose(0, 2, 1)) + t[:, None]
        return np.concatenate([((proj - un) / floor).ravel(), fit.priors(p)])

    x0 = np.concatenate(
        [
            start,
            np.column_stack(
                [Rotation.from_matrix(cams0[0]).as_rotvec(), np.log(cams0[1]), cams0[2]]
            ).ravel(),
        ]
    )
    bounds = (
        np.concatenate([np.where(np.isfinite(fit.lo), fit.lo, -np.inf), np.full(6 * n, -np.inf)]),
        np.concatenate([np.where(np.isfinite(fit.hi), fit.hi, np.inf), np.full(6 * n, np.inf)]),
    )
    reference = unpack(least_squares(residuals, x0, bounds=bounds, x_scale="jac").x)[0]

    ours, theirs = fit.keypoints(params), fit.keypoints(reference)
    assert pa_mpjpe(ours, body) < 0.005, pa_mpjpe(ours, body)
    assert pa_mpjpe(theirs, body) < 0.005, pa_mpjpe(theirs, body)
    assert pa_mpjpe(ours, theirs) < 0.003
