"""Tests for humanoid_pose.lifting (lifter, kinematic, pmp, corpus): cameras, metrics,
projected matching pursuit, the kinematic fit, the BlazePose baseline, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize
from scipy.spatial.transform import Rotation

from humanoid_pose import lifting
from humanoid_pose.errors import InvalidKeypointsError, UnknownNameError
from humanoid_pose.lifting import (
    ProjectionCamera,
    build_dictionary,
    canonicalize,
    fit_camera,
    flip_signature,
    lift,
    mirror_3d,
    pa_mpjpe,
    procrustes_align,
    scale_translation_mpjpe,
)
from humanoid_pose.lifting import camera as camera_mod
from humanoid_pose.lifting import corpus as corpus_mod
from humanoid_pose.lifting import pmp as pmp_mod
from humanoid_pose.skeleton import PARTS, mirror
from tests.utils import STANDING_2D, assert_close, kp

# Body frame -> camera frame of a camera in front of the body (+x) looking back at it:
# body +y (its left) is image right, body +z is image up (camera y is down).
_FRONT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def _view(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Rotation body -> camera for a camera at an azimuth (about z) and elevation."""
    body = Rotation.from_euler("zy", [azimuth_deg, elevation_deg], degrees=True).as_matrix()
    return _FRONT @ body.T


def _camera(az=20.0, el=10.0, model="weak-perspective", focal=1.0, depth=4.0) -> ProjectionCamera:
    pp = np.zeros(2) if model == "weak-perspective" else np.array([320.0, 240.0])
    return ProjectionCamera(_view(az, el), np.array([0.05, -0.1, depth]), focal, pp, model)


@pytest.fixture(scope="module")
def humanoid():
    from humanoid_pose.robot.model import load_humanoid

    return load_humanoid()


@pytest.fixture(scope="module")
def corpus(humanoid, tmp_path_factory):
    return corpus_mod.build_corpus(humanoid, n=1500, seed=0, cache=False)


@pytest.fixture(scope="module")
def dictionary(corpus):
    return build_dictionary(corpus, n_exemplars=600)


def _model_pose(humanoid, joints):
    return canonicalize(humanoid.keypoint_positions(humanoid.qpos_from_joints(joints)))[0]


def test_all_names_resolve():
    for name in lifting.__all__:
        assert hasattr(lifting, name), name
    for name in corpus_mod.__all__:
        assert hasattr(corpus_mod, name), name


# ----------------------------------------------------------------------------- cameras


def test_camera_projection_hand_computed():
    cam = ProjectionCamera(
        np.eye(3), np.array([0.0, 0.0, 2.0]), 100.0, np.array([10.0, 20.0]), "perspective"
    )
    # (0.5, -0.2, 2) in camera frame -> 100 * (0.25, -0.1) + (10, 20).
    assert_close(cam.project([0.5, -0.2, 0.0]), [35.0, 10.0], 1e-12, "perspective")
    weak = cam.replace(model="weak-perspective")
    # Weak perspective divides by the origin's depth (2), not the point's (3).
    assert_close(weak.project([0.5, -0.2, 1.0]), [35.0, 10.0], 1e-12, "weak")
    assert weak.scale == pytest.approx(50.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(rotation=np.diag([1.0, 1.0, -1.0])),  # improper
        dict(rotation=np.eye(2)),
        dict(translation=np.array([0.0, 0.0, -1.0])),
        dict(focal_length=0.0),
        dict(model="fisheye"),
    ],
)
def test_camera_rejects_bad_fields(kwargs):
    fields = dict(rotation=np.eye(3), translation=np.array([0, 0, 3.0]), focal_length=1.0)
    fields.update(kwargs)
    with pytest.raises((ValueError, UnknownNameError)):
        ProjectionCamera(**fields)


@pytest.mark.parametrize("model", ["weak-perspective", "perspective"])
def test_fit_camera_recovers_known_camera(humanoid, model):
    x = _model_pose(humanoid, {"left_shoulder_y": 0.8, "right_hip_y": 0.6, "right_knee": 1.0})
    focal = 1.0 if model == "weak-perspective" else 800.0
    cam = _camera(35.0, 15.0, model, focal)
    u = cam.project(x)
    fitted = fit_camera(x, u, model=model, focal_length=focal, principal_point=cam.principal_point)
    assert_close(fitted.project(x), u, 1e-6 * focal, "reprojection")
    assert_close(fitted.rotation, cam.rotation, 1e-5, "rotation")
    if model == "perspective":
        assert_close(fitted.translation, cam.translation, 1e-5, "translation")


def test_weak_camera_fit_is_the_least_squares_optimum(rng):
    x = rng.normal(size=(14, 3))
    u = rng.normal(size=(14, 2))  # No exact solution: a genuine fit.
    rot, scale, t = camera_mod.weak_camera_params(x, u)

    def cost(p):
        r = Rotation.from_rotvec(p[:3]).as_matrix()
        return np.sum((p[3] * x @ r[:2].T + p[4:] - u) ** 2)

    ours = np.sum((scale * x @ rot[:2].T + t - u) ** 2)
    best = min(
        optimize.minimize(cost, np.concatenate([rng.normal(size=3), [1.0], [0, 0]])).fun
        for _ in range(10)
    )
    assert ours <= best + 1e-6, f"MM camera cost {ours} vs generic optimum {best}"


def test_limb_constrained_solve_matches_generic_solver(rng):
    for _ in range(4):
        a = rng.normal(size=(12, 5))
        b = rng.normal(size=12)
        ridge = np.full(5, 0.01)
        m = rng.normal(size=(5, 5))
        quad, lin, const = m @ m.T, rng.normal(size=5), rng.normal() * 3 - 1
        w = pmp_mod.solve_limb_constrained(a, b, ridge, quad, lin, const)

        def f(v, a=a, b=b, ridge=ridge):
            return np.sum((a @ v - b) ** 2) + ridge @ v**2

        def g(v, quad=quad, lin=lin, const=const):
            return v @ quad @ v + 2 * lin @ v + const

        assert abs(g(w)) < 1e-9, "constraint not met"
        best = min(
            r.fun
            for r in (
                optimize.minimize(
                    f, rng.normal(size=5), constraints=[{"type": "eq", "fun": g}], method="SLSQP"
                )
                for _ in range(15)
            )
            if r.success and abs(g(r.x)) < 1e-6
        )
        assert f(w) <= best + 1e-6


# ----------------------------------------------------------------------------- metrics


def test_pa_mpjpe_known_answers(rng):
    gt = rng.normal(size=(14, 3))
    rot = Rotation.from_rotvec([0.3, -0.5, 1.0]).as_matrix()
    similar = 2.5 * gt @ rot.T + [1.0, 2.0, 3.0]
    assert pa_mpjpe(similar, gt) == pytest.approx(0.0, abs=1e-12)
    # Translation + scale only leaves the rotation error...
    assert scale_translation_mpjpe(similar, gt) > 0.1
    # ...but recovers a scaled and shifted copy exactly.
    assert scale_translation_mpjpe(0.5 * gt + 7.0, gt) == pytest.approx(0.0, abs=1e-12)
    # A mirror image is not a rotation: PA does not undo it.
    assert pa_mpjpe(gt * [1, -1, 1], gt) > 0.1
    # Hand-computed: two points at +-1 on x vs. +-1 on x with a constant offset
    # in y of one point: PA gives the least-squares residual.
    two = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    assert pa_mpjpe(two, two) == 0.0
    batch = np.stack([similar, gt + 0.01])
    assert pa_mpjpe(batch, np.stack([gt, gt])).shape == (2,)


def test_scale_translation_mpjpe_hand_computed():
    gt = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    pred = np.array([[0.0, 0, 0], [0.0, 2.0, 0]])
    # Centred: gt +-(1,0,0), pred +-(0,1,0); orthogonal so best scale is 0 and every
    # point is 1 from its target.
    assert scale_translation_mpjpe(pred, gt) == pytest.approx(1.0)


def test_similarity_transform_known_answers(rng):
    """The package's one Umeyama: recovers a similarity in 3D and 2D, one or a batch,
    agrees with scipy's Kabsch (``Rotation.align_vectors``) on noisy points, and never
    returns a reflection."""
    from humanoid_pose.lifting.metrics import similarity_transform

    src = rng.normal(size=(14, 3))
    rot = Rotation.from_rotvec([0.3, -0.5, 1.0]).as_matrix()
    r, c, t = similarity_transform(src, 2.5 * src @ rot.T + [1.0, 2.0, 3.0])
    assert np.allclose(r, rot, atol=1e-12) and c == pytest.approx(2.5)
    assert np.allclose(t, [1.0, 2.0, 3.0], atol=1e-12)
    noisy = src @ rot.T + 0.05 * rng.normal(size=src.shape)
    r, c, _ = similarity_transform(src, noisy, scale=False)
    ref, _ = Rotation.align_vectors(noisy - noisy.mean(0), src - src.mean(0))
    assert c == 1.0 and np.allclose(r, ref.as_matrix(), atol=1e-9)
    r, _, _ = similarity_transform(src, src * [1, -1, 1])  # A mirror: the best rotation.
    assert np.linalg.det(r) == pytest.approx(1.0)
    turn = np.array([[0.0, -1.0], [1.0, 0.0]])
    r, c, t = similarity_transform(src[:, :2], 0.5 * src[:, :2] @ turn.T + [3.0, 0.0])
    assert np.allclose(r, turn) and c == pytest.approx(0.5) and np.allclose(t, [3.0, 0.0])
    batch = np.stack([src, src + 1.0])
    r, c, t = similarity_transform(batch, batch @ rot.T)
    assert r.shape == (2, 3, 3) and np.allclose(r, rot) and np.allclose(c, 1.0)


def test_procrustes_rejects_mismatched_shapes():
    with pytest.raises(InvalidKeypointsError):
        procrustes_align(np.zeros((14, 3)), np.zeros((13, 3)))


def test_canonicalize_frame(humanoid):
    world = humanoid.keypoint_positions(humanoid.neutral_qpos())
    yaw = Rotation.from_euler("z", 70, degrees=True).as_matrix()
    canon, rot, origin = canonicalize(world @ yaw.T + [1.0, -2.0, 0.0])
    assert_close(0.5 * (canon[kp("left_hip")] + canon[kp("right_hip")]), np.zeros(3), 1e-12)
    hips = canon[kp("left_hip")] - canon[kp("right_hip")]
    assert hips[1] > 0 and abs(hips[0]) < 1e-12
    ref = canonicalize(world)[0]
    assert_close(canon, ref, 1e-12, "yaw and shift removed")
    assert ref[kp("head"), 2] > 0.5  # z up


def test_flip_signature_hand_made(humanoid):
    pose = _model_pose(humanoid, {"left_shoulder_y": 1.2})  # left arm forward (+x)
    sig = dict(zip([p.name for p in PARTS], flip_signature(pose, _camera(0.0, 0.0))))
    assert sig["left_upper_arm"] == 1  # Towards a frontal camera.
    assert sig["right_upper_arm"] == 0  # Hanging: level in depth.
    assert flip_signature(pose, _camera(180.0, 0.0))[1] == -1  # Away, seen from behind.


# ----------------------------------------------------------------------------- corpus


def test_corpus_is_feasible_and_deterministic(humanoid, corpus):
    assert corpus.shape == (1500, 14, 3) and np.isfinite(corpus).all()
    mid = 0.5 * (corpus[:, kp("left_hip")] + corpus[:, kp("right_hip")])
    assert_close(mid, np.zeros_like(mid), 1e-9, "mid-hip origin")
    first = corpus_mod.build_corpus(humanoid, n=50, seed=1, cache=False)
    again = corpus_mod.build_corpus(humanoid, n=50, seed=1, cache=False)
    assert_close(again, first, 0.0, "same seed, same corpus")
    # Variety: limbs go well beyond the neutral stance.
    neutral = canonicalize(humanoid.keypoint_positions(humanoid.neutral_qpos()))[0]
    assert np.median(np.linalg.norm(corpus - neutral, axis=2).max(axis=1)) > 0.3


def test_corpus_rejects_self_penetration(humanoid):
    import mujoco

    model = corpus_mod._self_collision_model(humanoid.model)
    data = mujoco.MjData(model)

    def deepest(joints):
        data.qpos[:] = humanoid.qpos_from_joints(joints)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        return -data.contact.dist[: data.ncon].min() if data.ncon else 0.0

    # The neutral stance passes; thighs crossed through each other do not.
    assert deepest({}) < corpus_mod._PENETRATION
    assert deepest({"left_hip_x": -0.5, "right_hip_x": -0.5}) > corpus_mod._PENETRATION


def test_corpus_cache_and_user_file(humanoid, tmp_path, monkeypatch):
    monkeypatch.setenv("HUMANOID_POSE_CACHE", str(tmp_path / "cache"))
    first = corpus_mod.build_corpus(humanoid, n=40, seed=3)
    assert list((tmp_path / "cache").glob("corpus_*.npz"))
    assert_close(corpus_mod.build_corpus(humanoid, n=40, seed=3), first, 0.0, "cached")
    path = corpus_mod.save_corpus(tmp_path / "mine.npz", first)
    assert_close(corpus_mod.load_corpus(path), first, 0.0, "round trip")
    np.savez(tmp_path / "bad.npz", poses=np.zeros((5, 13, 3)))
    with pytest.raises(InvalidKeypointsError, match=r"\(M, 14, 3\)"):
        corpus_mod.load_corpus(tmp_path / "bad.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InvalidKeypointsError):
        corpus_mod.load_corpus(tmp_path / "junk.npz")


def test_dictionary_is_closed_under_mirroring(dictionary):
    flat = dictionary.atoms.reshape(len(dictionary.atoms), -1)
    mirrored = mirror_3d(dictionary.atoms).reshape(len(flat), -1)
    best = np.abs(mirrored @ flat.T).max(axis=1)
    assert best.min() > 1 - 1e-9
    assert_close(mirror_3d(dictionary.mean), dictionary.mean, 1e-12, "symmetric mean")


# ----------------------------------------------------------------------------- PMP


def test_pmp_round_trip_on_an_exemplar(dictionary):
    # An exact projection of a pose the dictionary holds lifts back within 20 mm PA-MPJPE.
    e = 5
    atom = dictionary.atoms[dictionary.exemplars[e]]
    truth = dictionary.mean + dictionary.exemplar_norms[e] * atom
    u = _camera(25.0, 10.0).project(truth)
    pose = lift(u, "pmp", corpus=dictionary)
    assert pose.method == "pmp"
    assert pose.noise is None  # PMP takes no noise level.
    assert pa_mpjpe(pose.keypoints, truth) < 0.02
    assert pose.reprojection_error_normalized < 0.02  # 2 % of the box


def test_pmp_scaling_and_translating_input_changes_only_the_camera(dictionary, corpus):
    u = _camera(30.0, 5.0).project(canonicalize(corpus[7])[0])
    a = lift(u, "pmp", corpus=dictionary)
    b = lift(3.0 * u + [100.0, -40.0], "pmp", corpus=dictionary)
    assert_close(b.keypoints, a.keypoints, 1e-6, "3D pose")
    assert b.camera.scale == pytest.approx(3.0 * a.camera.scale, rel=1e-6)
    assert b.reprojection_error == pytest.approx(3.0 * a.reprojection_error, rel=1e-5)


def test_pmp_mirrored_input_gives_mirrored_pose(dictionary, corpus):
    u = _camera(20.0, 10.0).project(canonicalize(corpus[11])[0])
    a = lift(u, "pmp", corpus=dictionary)
    b = lift(mirror(u), "pmp", corpus=dictionary)
    assert_close(b.keypoints, mirror_3d(a.keypoints), 1e-4, "mirrored 3D pose")


def test_pmp_candidates_sorted_and_distinct(dictionary):
    pose = lift(STANDING_2D, "pmp", corpus=dictionary)
    scores = [c.score for c in pose.candidates]
    assert scores == sorted(scores) and pose.score == scores[0]
    assert_close(pose.candidates[0].keypoints, pose.keypoints, 0.0)
    assert pose.candidates[0].flip_signature == pose.flip_signature
    assert set(pose.flips) == {p.name for p in PARTS}


def test_user_corpus_path(tmp_path, corpus):
    path = corpus_mod.save_corpus(tmp_path / "c.npz", corpus[:300])
    pose = lift(STANDING_2D, "pmp", corpus=str(path))
    assert pose.keypoints.shape == (14, 3) and np.isfinite(pose.keypoints).all()


# ----------------------------------------------------------------------------- kinematic


def test_kinematic_round_trip_perspective(humanoid):
    truth = _model_pose(humanoid, {"left_shoulder_x": 1.5, "right_shoulder_x": 1.5})  # T-pose
    cam = _camera(20.0, 10.0, "perspective", 800.0)
    u = cam.project(truth)
    # Our humanoid's own projection: exact 2D, and the fit is told so.
    pose = lift(u, "kinematic", focal_length=800.0, principal_point=(320.0, 240.0), noise=0.0)
    assert pose.method == "kinematic" and pose.camera.model == "perspective"
    # The best minimum is the truth; the pose returned is the minima's posterior
    # mean, which hedges where the priors tell two depth flips apart by little.
    assert pa_mpjpe(pose.candidates[1].keypoints, truth) < 0.01  # 10 mm
    assert pa_mpjpe(pose.keypoints, truth) < 0.025
    assert pose.reprojection_error < 1.0  # [px]
    # Same humanoid, so the metric scale is right too.
    assert scale_translation_mpjpe(pose.keypoints, truth) < 0.03


def test_kinematic_depth_flip_list_contains_the_truth(humanoid):
    # Left arm reaching forward and down towards a frontal camera: in 2D it is a
    # short arm that could as well reach backwards.
    truth = _model_pose(humanoid, {"left_shoulder_y": 0.7})
    u = _camera(0.0, 5.0).project(truth)
    pose = lift(u, "kinematic", noise=0.0)
    errors = [pa_mpjpe(c.keypoints, truth) for c in pose.candidates]
    assert min(errors) < 0.03, errors
    arm = [c.flip_signature[1] for c in pose.candidates]  # left_upper_arm
    assert 1 in arm and -1 in arm, "both depth hypotheses of the arm are listed"


def test_kinematic_mirrored_input_gives_mirrored_pose(humanoid):
    truth = _model_pose(humanoid, {"left_hip_y": 0.9, "left_knee": 1.2, "right_shoulder_x": 1.2})
    u = _camera(25.0, 10.0).project(truth)
    a = lift(u, "kinematic")
    b = lift(mirror(u), "kinematic")
    assert_close(b.keypoints, mirror_3d(a.keypoints), 1e-3, "mirrored 3D pose [m]")
    assert pa_mpjpe(a.keypoints, truth) < 0.05


def test_kinematic_noise_keeps_limbs_near_the_image_plane(humanoid, rng):
    truth = _model_pose(humanoid, {"left_shoulder_x": 1.5, "right_shoulder_x": 1.5})  # T-pose
    clean = _camera(0.0, 0.0).project(truth)
    noisy = clean + rng.normal(scale=0.05 * np.ptp(clean[:, 1]), size=clean.shape)

    def limb_depth(pose):
        depth = pose.camera.to_camera(pose.keypoints)[:, 2]
        limbs = [kp(n) for n in ("left_elbow", "left_wrist", "right_elbow", "right_wrist")]
        return np.abs(depth[limbs] - depth[kp("neck")]).mean()

    told = lift(noisy, "kinematic", noise=0.05)
    blind = lift(noisy, "kinematic", noise=0.0)  # Told the 2D is exact.
    assert limb_depth(told) < limb_depth(blind)
    assert pa_mpjpe(told.keypoints, truth) < pa_mpjpe(blind.keypoints, truth)
    with pytest.raises(ValueError, match="noise"):
        lift(noisy, "kinematic", noise=-0.1)


def test_kinematic_exact_2d_outweighs_the_prior(humanoid):
    # Arms raised overhead and a knee bent: far from the neutral stance, which
    # the joint prior favours. Told the 2D is exact, the fit must follow it.
    truth = _model_pose(
        humanoid,
        {"left_shoulder_x": 2.6, "right_shoulder_x": 2.6, "left_hip_y": 0.6, "left_knee": 1.0},
    )
    cam = _camera(15.0, 10.0, "perspective", 800.0)
    u = cam.project(truth)
    kwargs = {"focal_length": 800.0, "principal_point": (320.0, 240.0)}
    exact = lift(u, "kinematic", noise=0.0, **kwargs)
    noisy = lift(u, "kinematic", noise=0.05, **kwargs)
    assert exact.reprojection_error < 1.0  # [px]
    assert exact.reprojection_error < noisy.reprojection_error
    # 30 mm when the proportions were held near the humanoid's; free ones (for
    # other people) leave the arms' depth less determined.
    assert pa_mpjpe(exact.keypoints, truth) < 0.04


def test_kinematic_scale_invariance(humanoid):
    truth = _model_pose(humanoid, {"left_hip_y": 0.9, "left_knee": 1.2})
    u = _camera(30.0, 10.0).project(truth)
    a = lift(u, "kinematic")
    b = lift(2.0 * u + 50.0, "kinematic")
    assert_close(b.keypoints, a.keypoints, 2e-3, "3D pose [m]")


def test_kinematic_jacobian_matches_finite_differences(humanoid, rng):
    from scipy.optimize._numdiff import approx_derivative

    from humanoid_pose.lifting.kinematic import KinematicFit

    truth = _model_pose(humanoid, {"left_shoulder_y": 0.7, "right_knee": 1.0, "left_hip_x": 0.4})
    for model, noise in (("perspective", 0.0), ("weak-perspective", 0.03)):
        focal = 800.0 if model == "perspective" else 1.0
        cam = _camera(25.0, 10.0, model, focal)
        u = cam.project(truth)
        fit = KinematicFit(
            humanoid,
            u,
            np.ones(14, bool),
            model,
            focal,
            cam.principal_point,
            float(np.ptp(u, axis=0).max()),
            noise,
        )
        params = fit.initial() + rng.normal(scale=0.1, size=fit.size)
        # Strictly inside every bound and joint range: the limit prior has a kink there.
        params[fit.s_q] = rng.uniform(fit.lim_lo + 0.05, fit.lim_hi - 0.05)
        params[fit.s_q][:3] = fit.lim_hi[:3] + 0.1  # Past the range: the limit prior's slope.
        numeric = approx_derivative(fit.residuals, params, method="3-point")
        assert_close(fit.jacobian(params), numeric, 1e-6, f"Jacobian ({model})")


def test_bounded_lm_solves_a_hand_made_problem():
    from humanoid_pose.lifting.kinematic import _bounded_lm

    # min (x0 - 3)^2 + (x1 + 1)^2 + (x0 x1 - 1)^2 / 10 with x0 <= 2: x0 sits on its bound.
    def fun(x):
        return np.array([x[0] - 3.0, x[1] + 1.0, (x[0] * x[1] - 1.0) / np.sqrt(10.0)])

    def jac(x):
        return np.array([[1.0, 0.0], [0.0, 1.0], [x[1], x[0]] / np.sqrt(10.0)])

    lo, hi = np.array([-np.inf, -np.inf]), np.array([2.0, np.inf])
    x = _bounded_lm(fun, jac, np.zeros(2), lo, hi, 50)
    # With x0 = 2 held, d/dx1: (x1 + 1) + 2 (2 x1 - 1) / 10 = 0 -> x1 = -0.8 / 1.4.
    assert_close(x, [2.0, -0.8 / 1.4], 1e-6, "solution")
    ref = optimize.least_squares(fun, np.zeros(2), jac=jac, bounds=(lo, hi)).x
    assert_close(x, ref, 1e-6, "scipy's solution")


def test_initializer_finds_a_projected_corpus_view(humanoid, tmp_path, monkeypatch):
    from humanoid_pose.lifting import initializer
    from humanoid_pose.lifting.kinematic import SEGMENTS, scale_segments_batch

    table = initializer.start_table(humanoid, scale_segments_batch, len(SEGMENTS))
    m = 1234
    u = table.points[m] * 300.0 + 50.0  # Any scale and shift.
    joints, lean, factors, rotation = initializer.nearest_starts(table, u, np.ones(14, bool), 3)[0]
    c = table.config[m]
    assert_close(joints, table.joints[c], 0.0, "joints")
    assert_close(factors, table.log_factors[m], 1e-6, "log factors")
    # Missing keypoints are left out of the comparison, not matched as zeros.
    u[[kp("left_wrist"), kp("head")]] = np.nan
    vis = np.isfinite(u).all(axis=1)
    masked = initializer.nearest_starts(table, np.nan_to_num(u, nan=1e6), vis, 1)[0]
    assert_close(masked[0], table.joints[c], 0.0, "joints, two keypoints missing")
    # The table is built once and cached on disk, keyed by the corpus.
    monkeypatch.setenv("HUMANOID_POSE_CACHE", str(tmp_path))
    monkeypatch.setattr(initializer, "_TABLES", {})
    assert corpus_mod.cache_dir() == tmp_path
    monkeypatch.setattr(
        initializer,
        "sample_configurations",
        lambda h: corpus_mod.sample_configurations(h, n=200, seed=3),
    )
    built = initializer.start_table(humanoid, scale_segments_batch, len(SEGMENTS))
    assert len(list(tmp_path.glob("starts_*.npz"))) == 1
    monkeypatch.setattr(initializer, "_TABLES", {})
    again = initializer.start_table(humanoid, scale_segments_batch, len(SEGMENTS))
    np.testing.assert_array_equal(again.points, built.points)


@pytest.fixture(scope="module")
def other_bodies():
    from pathlib import Path

    with np.load(Path(__file__).parent / "data" / "other_bodies.npz") as npz:
        return dict(zip([str(n) for n in npz["names"]], npz["poses"]))


# Measured PA-MPJPE [mm] plus a margin; the flat guess beside (issue: the fit
# was 76 / 75 / 265 mm on standing, t-pose and lunge, against flat 8 / 6 / 144).
@pytest.mark.parametrize(
    "name, azimuth, tolerance",
    [
        ("hand/standing", 0.0, 0.03),
        ("hand/t_pose", 0.0, 0.03),
        ("hand/lunge", 0.0, 0.1),
        ("hand/lunge", 25.0, 0.1),
    ],
)
def test_kinematic_takes_other_proportions(other_bodies, name, azimuth, tolerance):
    # Another person's proportions: torso 20 % longer, head keypoint 30 % nearer
    # the neck; exact 2D through a perspective phone camera.
    truth = canonicalize(other_bodies[name])[0]
    cam = ProjectionCamera(
        _view(azimuth, 10.0),
        np.array([0.05, -0.1, 4.0]),
        1536.0,
        np.array([960.0, 540.0]),
        "perspective",
    )
    u = cam.project(truth)
    pose = lift(u, image_size=(1920, 1080))
    error, flat = pa_mpjpe(pose.keypoints, truth), pa_mpjpe(lifting.flat_lift(u), truth)
    assert pose.method == "kinematic" and pose.fallback is None
    assert pose.reprojection_error < 1.0  # [px]: the skeleton takes the shape.
    assert error < tolerance, f"{error * 1000:.0f} mm"
    assert error < flat + 0.01, f"{error * 1000:.0f} mm, flat {flat * 1000:.0f} mm"


@pytest.mark.slow
def test_the_default_lift_assumes_another_body(other_bodies):
    """Every fifth pose of the shipped other bodies (DeepMimic motion capture, the
    CMU humanoid, hand-made), exact 2D through a phone camera 0-30 deg off the
    front: the default lift, which assumes 1 % 2D noise (``DEFAULT_NOISE``), beats
    the fit told the 2D is exact (the default before), which turns the other
    body's difference from ours into depth, and no pose is worse than the flat
    guess by more than 10 mm. Measured [mm] mean: default 73.6, told exact 93.1,
    flat 146.8; poses over flat + 10 mm: 0 and 3."""
    assert lifting.DEFAULT_NOISE == 0.01
    rng = np.random.default_rng(0)
    names = list(other_bodies)[::5]
    default, exact, flat = [], [], []
    for name in names:
        truth = canonicalize(other_bodies[name])[0]
        az, el = rng.uniform(0.0, 30.0) * rng.choice([-1.0, 1.0]), rng.uniform(-10.0, 30.0)
        cam = ProjectionCamera(
            _view(az, -el),
            np.array([0.05, -0.1, 4.0]),
            1536.0,
            np.array([960.0, 540.0]),
            "perspective",
        )
        u = cam.project(truth)
        pose = lift(u, image_size=(1920, 1080))
        assert pose.noise == lifting.DEFAULT_NOISE  # The noise it assumed, recorded.
        default.append(pa_mpjpe(pose.keypoints, truth))
        exact.append(pa_mpjpe(lift(u, image_size=(1920, 1080), noise=0.0).keypoints, truth))
        flat.append(pa_mpjpe(lifting.flat_lift(u), truth))
    default, exact, flat = (1000 * np.array(v) for v in (default, exact, flat))
    assert default.mean() < exact.mean() - 10.0, (default.mean(), exact.mean())
    assert default.mean() < flat.mean() - 50.0, (default.mean(), flat.mean())
    assert np.max(default - flat) <= 10.0, dict(zip(names, np.round(default - flat)))


def test_bad_reprojection_falls_back_to_flat(caplog):
    # The neck keypoint far off the shoulders' midpoint (a detector's mistake): in
    # the humanoid, as in people, it lies on the shoulder line in any view.
    u = STANDING_2D.copy()
    u[kp("neck")] = [75.0, 28.0]
    with caplog.at_level("WARNING", logger="humanoid_pose.lifting.lifter"):
        pose = lift(u)
    assert pose.method == "flat" and "flat pose" in pose.fallback
    assert any("reprojects" in r.message for r in caplog.records)
    assert pose.reprojection_error_normalized < 1e-6  # The flat pose explains the 2D.
    assert_close(pose.candidates[0].keypoints, pose.keypoints, 0.0, "candidates[0]")
    assert len(pose.candidates) > 1  # The fit's solutions follow.
    assert_close(pose.keypoints, canonicalize(lifting.flat_lift(u))[0], 1e-9, "flat pose")
    # Nothing falls back on a pose the humanoid can take.
    assert lift(STANDING_2D).fallback is None


# ----------------------------------------------------------------------------- BlazePose


def test_blazepose_median_of_aligned_members(humanoid, rng):
    truth = _model_pose(humanoid, {"left_shoulder_x": 1.0, "right_hip_y": 0.8})
    members = []
    for _ in range(9):  # Seen from different headings, in the estimator's z-up frame.
        yaw = Rotation.from_euler("z", rng.uniform(-40, 40), degrees=True).as_matrix()
        members.append(truth @ yaw.T + rng.normal(scale=0.005, size=(14, 3)))
    members.append(rng.normal(size=(14, 3)))  # one wild member
    world = np.asarray(members)
    u = _camera(0.0, 0.0).project(truth)
    pose = lift(u, "blazepose", world_keypoints=world)
    assert pa_mpjpe(pose.keypoints, truth) < 0.01
    assert scale_translation_mpjpe(pose.keypoints, truth) < 0.05  # body frame recovered
    # Raw BlazePose landmarks (x right, y down, z away from the camera) with world_up.
    to_bp = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    raw = lift(u, "blazepose", world_keypoints=world @ to_bp.T, world_up=(0.0, -1.0, 0.0))
    assert scale_translation_mpjpe(raw.keypoints, truth) < 0.05
    with pytest.raises(InvalidKeypointsError, match="world_keypoints"):
        lift(u, "blazepose")
    with pytest.raises(InvalidKeypointsError, match=r"\(M, 14, 3\)"):
        lift(u, "blazepose", world_keypoints=np.zeros((3, 14, 2)))


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((14, 3)), "shape"),
        (np.zeros((13, 2)), "shape"),
        (np.zeros((2, 14, 2)), "one pose"),
        (np.full((14, 2), np.nan), "visible"),
        (np.where(np.arange(14)[:, None] < 7, np.nan, STANDING_2D), "visible"),
        (np.where(np.arange(14)[:, None] == 3, np.inf, STANDING_2D), "infinite"),
        (np.ones((14, 2)), "collapsed"),
        (np.column_stack([np.arange(14.0), 2 * np.arange(14.0)]), "collapsed"),
    ],
)
@pytest.mark.parametrize("method", ["pmp", "kinematic"])
def test_bad_input_raises_clear_errors(bad, match, method, dictionary):
    with pytest.raises(InvalidKeypointsError, match=match):
        lift(bad, method, corpus=dictionary)


def test_bad_arguments(dictionary):
    with pytest.raises(UnknownNameError, match="kinematic"):
        lift(STANDING_2D, "ramakrishna")
    with pytest.raises(UnknownNameError, match="perspective"):
        lift(STANDING_2D, "pmp", corpus=dictionary, camera="fisheye")
    with pytest.raises(ValueError, match="focal_length"):
        lift(STANDING_2D, "pmp", corpus=dictionary, camera="perspective")
    with pytest.raises(ValueError, match="image_size"):
        lift(STANDING_2D, "pmp", corpus=dictionary, image_size=(0, 10))


def test_missing_keypoints_are_tolerated(dictionary):
    u = STANDING_2D.copy()
    u[kp("left_wrist")] = np.nan
    before = u.copy()
    pose = lift(u, "pmp", corpus=dictionary)
    assert not pose.visible[kp("left_wrist")] and pose.visible.sum() == 13
    assert np.isfinite(pose.keypoints).all()
    np.testing.assert_array_equal(u, before)  # input untouched


def test_flat_baseline():
    flat = lifting.flat_lift(STANDING_2D)
    assert_close(flat[:, 0], np.zeros(14), 0.0, "depth 0")
    assert np.ptp(flat[:, 2]) == pytest.approx(1.7)


def test_scale_segments_keeps_directions_and_scales_lengths(humanoid):
    from humanoid_pose.lifting.kinematic import SEGMENTS, scale_segments

    pose = _model_pose(humanoid, {"left_shoulder_y": 0.7, "right_knee": 1.0})
    assert_close(scale_segments(pose, np.ones(len(SEGMENTS))), pose, 1e-12, "identity")
    factors = np.linspace(0.8, 1.2, len(SEGMENTS))
    out = scale_segments(pose, factors)
    for f, (_, pairs) in zip(factors, SEGMENTS):
        for child, parent in pairs:
            p_in = pose[kp(child)] - (
                0.5 * (pose[kp("left_hip")] + pose[kp("right_hip")])
                if parent == "mid_hip"
                else pose[kp(parent)]
            )
            p_out = out[kp(child)] - (
                0.5 * (out[kp("left_hip")] + out[kp("right_hip")])
                if parent == "mid_hip"
                else out[kp(parent)]
            )
            assert_close(p_out, f * p_in, 1e-12, f"{child} bone")


def test_lifting_package_has_no_import_loop_and_no_private_names_across_modules():
    import ast
    from pathlib import Path

    import humanoid_pose.lifting as package

    root = Path(package.__file__).parent
    graph: dict[str, set[str]] = {}
    for path in sorted(root.glob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        deps = graph.setdefault(path.stem, set())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("humanoid_pose"):
                # The GL choice is the one private module every MuJoCo user imports
                # first, by design (test_layers.test_the_gl_choice_comes_before_...).
                private = [
                    a.name
                    for a in node.names
                    if a.name.startswith("_") and (node.module, a.name) != ("humanoid_pose", "_gl")
                ]
                assert not private, f"{path.name} imports private {private} from {node.module}"
                if node.module.startswith("humanoid_pose.lifting."):
                    deps.add(node.module.rsplit(".", 1)[1])
            if isinstance(node, ast.Attribute) and node.attr.startswith("_"):
                base = node.value
                assert not (isinstance(base, ast.Name) and base.id in graph | {"lifting": 0}), (
                    f"{path.name} uses {ast.unparse(node)}"
                )
    graph.pop("__init__")

    def visit(name: str, stack: tuple[str, ...]) -> None:
        assert name not in stack, f"import loop: {' -> '.join(stack + (name,))}"
        for dep in graph.get(name, ()):
            visit(dep, stack + (name,))

    for name in graph:
        visit(name, ())


def test_an_unwritable_start_table_cache_is_a_warning_not_a_failure(tmp_path):
    # The cache folder's place is taken by a file (a read-only or broken home): the
    # lift still runs, its start table built in memory and the failure logged. In a
    # fresh process, since a process keeps the table it has built.
    import os
    import subprocess
    import sys

    (tmp_path / "file").write_text("not a folder")
    code = (
        "from humanoid_pose.lifting import lift\n"
        "from humanoid_pose.robot.catalog import posture_keypoints\n"
        "pose = posture_keypoints('t-pose')\n"
        "print(lift(pose[:, 1:] * [1.0, -1.0]).method)\n"
    )
    env = dict(os.environ, HUMANOID_POSE_CACHE=str(tmp_path / "file" / "cache"))
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split()[-1] == "kinematic"
    assert "Cannot cache the start table" in proc.stderr
