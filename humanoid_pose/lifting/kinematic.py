"""Kinematic lifting: fit the humanoid's joint angles and a camera to a 2D pose.

The unknowns are the actuated joint angles (bounded by the joint ranges), the
whole-body lean (root roll and pitch; yaw is the camera's), eight segment-length
factors (left and right alike, within 30 % of the model's: the person is not
the humanoid) and the camera extrinsics. Bounded least squares
(``scipy.optimize.least_squares``, trust region reflective, finite-difference
Jacobian) minimises the reprojection residual of the keypoint sites plus a
prior: joint angles near the neutral stance (a heavy-tailed Cauchy density, so
a few joints may go far), a small lean, proportions near the model's, and the
centre of mass above the feet (a balanced pose). The priors are weighed against
the expected 2D noise (``noise``): for exact 2D they only break ties between
poses that reproject equally well. The fit starts from the neutral stance and
from the corpus configurations whose best view matches the 2D pose; because a
limb seen in 2D may point towards or away from the camera, it is restarted with
each limb of the best solution reflected in depth about its root joint, for a
few rounds while that finds a better minimum, and the minima are ranked.

Use it through :func:`humanoid_pose.lifting.lift` with ``method="kinematic"``.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy import optimize
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from humanoid_pose.lifting.camera import (
    NOMINAL_DEPTH,
    ProjectionCamera,
    batched_weak_cost,
    fit_camera,
)
from humanoid_pose.lifting.corpus import sample_configurations
from humanoid_pose.lifting.frames import TORSO_MASK, flip_signature, mirror_3d, recanonicalize
from humanoid_pose.lifting.results import LiftCandidate
from humanoid_pose.model import Humanoid, load_humanoid
from humanoid_pose.skeleton import KEYPOINT_INDEX, MIRROR_PERMUTATION, mirror

__all__ = ["KinematicFit", "lift_kinematic"]

_JOINT_PRIOR = 0.01  # Weight of the joint prior (below) against normalized reprojection.
_JOINT_SIGMA = 0.3  # Scale of the Cauchy joint prior [rad].
_LEAN_PRIOR = 0.01  # Weight of the root lean / 45 deg.
_BALANCE_PRIOR = 0.015  # Weight of the CoM's horizontal offset from the feet / height.
_SCALE_PRIOR = 0.02 * np.log(1.15) / np.log(1.05)  # Weight of log segment factors / log(1.15).
_MAX_LEAN = np.radians(60.0)  # Bound of root roll and pitch [rad].
_MAX_LOG_SCALE = np.log(1.3)  # Segment lengths may differ from the model's by up to 30 %.
_MAX_NFEV = 40  # Cap of residual evaluations per least-squares iteration budget (x n params).
_VIEW_PLANE_PER_NOISE = 2.0  # View-plane prior weight per unit of relative 2D noise.
_PRIOR_NOISE = 0.02  # The 2D noise (fraction of body height) the prior weights are set for.
_NOISE_FLOOR = 0.0006  # Noise assumed for "exact" 2D: rounding to pixels, 0.5 px on 800 px.
_CORPUS_STARTS = 12  # Restarts from the best-matching corpus configurations (per search).
_FLIP_ROUNDS = 3  # Rounds of depth-flip restarts from the best minimum so far.
_DUPLICATE = 0.01  # Starts closer than this to a found minimum [m, mean keypoint] are skipped.
_FLIPS: tuple[tuple[str, tuple[str, ...], tuple[str, ...]], ...] = (
    # (pivot keypoint, keypoints reflected, joint-name prefix whose angles are refit)
    ("left_shoulder", ("left_elbow", "left_wrist"), ("left_shoulder", "left_elbow")),
    ("right_shoulder", ("right_elbow", "right_wrist"), ("right_shoulder", "right_elbow")),
    ("left_hip", ("left_knee", "left_ankle"), ("left_hip", "left_knee")),
    ("right_hip", ("right_knee", "right_ankle"), ("right_hip", "right_knee")),
    ("left_elbow", ("left_wrist",), ("left_shoulder", "left_elbow")),
    ("right_elbow", ("right_wrist",), ("right_shoulder", "right_elbow")),
    ("left_knee", ("left_ankle",), ("left_hip", "left_knee")),
    ("right_knee", ("right_ankle",), ("right_hip", "right_knee")),
)


# Segments whose lengths the fit may scale (left and right together: people are
# nearly symmetric), as (child keypoint, parent keypoint or "mid_hip").
SEGMENTS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("hips", (("left_hip", "mid_hip"), ("right_hip", "mid_hip"))),
    ("torso", (("neck", "mid_hip"),)),
    ("head", (("head", "neck"),)),
    ("shoulders", (("left_shoulder", "neck"), ("right_shoulder", "neck"))),
    ("upper_arms", (("left_elbow", "left_shoulder"), ("right_elbow", "right_shoulder"))),
    ("forearms", (("left_wrist", "left_elbow"), ("right_wrist", "right_elbow"))),
    ("thighs", (("left_knee", "left_hip"), ("right_knee", "right_hip"))),
    ("shins", (("left_ankle", "left_knee"), ("right_ankle", "right_knee"))),
)
"""Proportion groups, parents before children."""


def _scale_matrices() -> np.ndarray:
    """(S, 14, 15) linear maps: scaled keypoints = sum_s f_s-dependent chain (see below).

    Row k of ``_BONE[s]`` picks the bone vector of keypoint k if it belongs to
    segment group s; column 14 is the mid-hip point.
    """
    n = len(KEYPOINT_INDEX)
    bones = np.zeros((len(SEGMENTS), n, n + 1))
    for s, (_, pairs) in enumerate(SEGMENTS):
        for child, parent in pairs:
            c = KEYPOINT_INDEX[child]
            bones[s, c, c] = 1.0
            bones[s, c, n if parent == "mid_hip" else KEYPOINT_INDEX[parent]] -= 1.0
    return bones


_BONE = _scale_matrices()
_LIMB_BONES = np.zeros((8, len(KEYPOINT_INDEX)))  # The 8 arm and leg bones.
for _i, (_c, _p) in enumerate((c, p) for g in SEGMENTS[4:] for c, p in g[1]):
    _LIMB_BONES[_i, KEYPOINT_INDEX[_c]] = 1.0
    _LIMB_BONES[_i, KEYPOINT_INDEX[_p]] = -1.0

_PARENT = np.full(len(KEYPOINT_INDEX), -1)
for _, _pairs in SEGMENTS:
    for _child, _parent in _pairs:
        _PARENT[KEYPOINT_INDEX[_child]] = -1 if _parent == "mid_hip" else KEYPOINT_INDEX[_parent]
_ORDER = [KEYPOINT_INDEX[c] for _, pairs in SEGMENTS for c, _ in pairs]


def _chain_matrices() -> np.ndarray:
    """(S, 14, 15): scaled keypoints = sum_s f_s * C[s] @ [keypoints; mid_hip] + mid_hip.

    C[s] sums, for each keypoint, the bone vectors of group s on its path from
    the mid-hip point (column 14).
    """
    n = len(KEYPOINT_INDEX)
    chain = np.zeros_like(_BONE)
    for k in range(n):
        node = k
        while node >= 0:
            group = next(
                i
                for i, (_, pairs) in enumerate(SEGMENTS)
                if any(KEYPOINT_INDEX[c] == node for c, _ in pairs)
            )
            chain[group, k] += _BONE[group, node]
            node = _PARENT[node]
    return chain


_CHAIN = _chain_matrices()


def scale_segments(keypoints: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """Scale each segment group of a skeleton, keeping every bone's direction.

    Args:
        keypoints: (14, 3) [m].
        factors: (8,) length factors, one per group of :data:`SEGMENTS`.

    Returns:
        (14, 3) the skeleton with the mid-hip point fixed.
    """
    mid = 0.5 * (keypoints[KEYPOINT_INDEX["left_hip"]] + keypoints[KEYPOINT_INDEX["right_hip"]])
    ext = np.vstack([keypoints, mid])
    return mid + np.einsum("s,skj,jd->kd", factors, _CHAIN, ext)


def _lean_quat(roll: float, pitch: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a roll about x followed by a pitch about the fixed y."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    return np.array([cp * cr, cp * sr, sp * cr, -sp * sr])


def _rotvec_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula (scipy's Rotation costs more than the whole residual)."""
    theta = float(np.linalg.norm(rotvec))
    k = np.array(
        [[0.0, -rotvec[2], rotvec[1]], [rotvec[2], 0.0, -rotvec[0]], [-rotvec[1], rotvec[0], 0.0]]
    )
    if theta < 1e-8:
        return np.eye(3) + k
    return np.eye(3) + np.sin(theta) / theta * k + (1.0 - np.cos(theta)) / theta**2 * (k @ k)


class KinematicFit:
    """The least-squares problem of one 2D pose and one humanoid.

    Parameter vector: ``[q (J) | roll, pitch | log segment factors (8) |
    camera rotvec (3) | tx, ty, log tz]``, the camera translation in [m] (for
    weak perspective ``tz`` sets the scale ``focal_length / tz``).
    """

    def __init__(
        self,
        humanoid: Humanoid,
        pose_2d: np.ndarray,
        visible: np.ndarray,
        model: str,
        focal_length: float | None,
        principal_point: np.ndarray,
        extent: float,
        noise: float = 0.0,
    ) -> None:
        self.view_plane_weight = _VIEW_PLANE_PER_NOISE * noise
        # The reprojection term is in units of the 2D noise, so the priors count
        # for less the more exact the 2D is: at zero noise they only break ties.
        self.prior_gain = max(noise, _NOISE_FLOOR) / _PRIOR_NOISE

        self.h = humanoid
        self._data = mujoco.MjData(humanoid.model)
        self._root_body = humanoid.model.body(humanoid.root_body).id
        self.u = pose_2d
        self.vis = visible
        self.model = model
        self.pp = principal_point
        self.extent = extent
        # Weak perspective from unit-less input: fix a nominal focal length so the
        # depth parameter sets the scale.
        self.focal = float(focal_length) if focal_length is not None else extent * NOMINAL_DEPTH
        nj = len(humanoid.joint_names)
        self.nj = nj
        self.s_q = slice(0, nj)
        self.s_lean = slice(nj, nj + 2)
        self.s_scale = slice(nj + 2, nj + 2 + len(SEGMENTS))
        self.s_cam = slice(nj + 2 + len(SEGMENTS), nj + 8 + len(SEGMENTS))
        lo, hi = humanoid.joint_ranges[:, 0], humanoid.joint_ranges[:, 1]
        self.q_lo, self.q_hi = lo, hi
        neutral = humanoid.neutral_qpos()
        self.base = neutral.copy()
        self.base[humanoid.root_qpos_adr : humanoid.root_qpos_adr + 3] = 0.0
        self.q0 = np.clip(humanoid.joint_vector(neutral), lo, hi)
        # Left/right mirror of a joint vector: twins swap, midline roll and yaw
        # joints change sign (the axes of models/humanoid.xml's twins are mirrored).
        names = humanoid.joint_names
        index = {n: i for i, n in enumerate(names)}
        self._mirror_perm = np.array(
            [
                index.get(
                    "right_" + n[5:]
                    if n.startswith("left_")
                    else "left_" + n[6:]
                    if n.startswith("right_")
                    else n,
                    i,
                )
                for i, n in enumerate(names)
            ]
        )
        self._mirror_sign = np.array(
            [
                -1.0 if not n.startswith(("left_", "right_")) and n.endswith(("_x", "_z")) else 1.0
                for n in names
            ]
        )
        self.height = float(np.ptp(humanoid.keypoint_positions(neutral)[:, 2]))
        ns = len(SEGMENTS)
        self.lo = np.concatenate(
            [lo, [-_MAX_LEAN] * 2, [-_MAX_LOG_SCALE] * ns, [-np.inf] * 5, [np.log(0.3)]]
        )
        self.hi = np.concatenate(
            [hi, [_MAX_LEAN] * 2, [_MAX_LOG_SCALE] * ns, [np.inf] * 5, [np.log(100.0)]]
        )

    # ------------------------------------------------------------- pieces
    def qpos(self, params: np.ndarray) -> np.ndarray:
        q = self.base.copy()
        adr = self.h.root_qpos_adr
        q[adr + 3 : adr + 7] = _lean_quat(*params[self.s_lean])
        q[self.h.qpos_adr] = params[self.s_q]
        return q

    def camera(self, params: np.ndarray) -> ProjectionCamera:
        c = params[self.s_cam]
        return ProjectionCamera(
            Rotation.from_rotvec(c[:3]).as_matrix(),
            np.array([c[3], c[4], np.exp(c[5])]),
            self.focal,
            self.pp,
            self.model,
        )

    def _project(self, points: np.ndarray, params: np.ndarray) -> np.ndarray:
        c = params[self.s_cam]
        rot = _rotvec_matrix(c[:3])
        pc = points @ rot.T + np.array([c[3], c[4], np.exp(c[5])])
        depth = np.maximum(pc[:, 2:3], 1e-3) if self.model == "perspective" else np.exp(c[5])
        return self.focal * pc[:, :2] / depth + self.pp

    def _forward(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # One kinematics pass for both keypoints and CoM (the Humanoid helpers do two).
        self._data.qpos[:] = qpos
        mujoco.mj_kinematics(self.h.model, self._data)
        mujoco.mj_comPos(self.h.model, self._data)
        kp = self._data.site_xpos[self.h.keypoint_site_ids].copy()
        return kp, self._data.subtree_com[self._root_body].copy()

    def keypoints(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scaled keypoints (14, 3) [m] and the model's CoM (3,) of a parameter vector."""
        kp, com = self._forward(self.qpos(params))
        return scale_segments(kp, np.exp(params[self.s_scale])), com

    def residuals(self, params: np.ndarray) -> np.ndarray:
        kp, com = self.keypoints(params)
        reproj = (self._project(kp[self.vis], params) - self.u[self.vis]) / self.extent
        # Cauchy, not Gaussian: most joints of a posture rest near neutral while a
        # few go far (an arm raised, a knee bent), and a Gaussian would rather bend
        # every joint a little, which in depth-ambiguous views picks the wrong flip.
        # It also matches the corpus sampler (neutral perturbations, some joints
        # redrawn uniformly); measured in benchmarks/bench_lifting.py.
        z = (params[self.s_q] - self.q0) / _JOINT_SIGMA
        prior_q = _JOINT_PRIOR * np.sign(z) * np.sqrt(np.log1p(z**2))
        lean = _LEAN_PRIOR * params[self.s_lean] / np.radians(45.0)
        scale = _SCALE_PRIOR * params[self.s_scale] / np.log(1.15)
        ankles = kp[[KEYPOINT_INDEX["left_ankle"], KEYPOINT_INDEX["right_ankle"]]]
        # The lower foot carries the weight; both when they are level.
        weights = np.exp(-(ankles[:, 2] - ankles[:, 2].min()) / 0.05)
        support = weights @ ankles[:, :2] / weights.sum()
        balance = _BALANCE_PRIOR * (com[:2] - support) / self.height
        parts = [reproj.ravel(), prior_q, lean, scale, balance]
        if self.view_plane_weight > 0:
            # Noisy 2D: a limb's depth comes from its foreshortening, which is
            # ill-conditioned near the image plane, so noise would turn into depth.
            rot = _rotvec_matrix(params[self.s_cam][:3])
            dz = _LIMB_BONES @ (kp @ rot[2])
            length = np.linalg.norm(_LIMB_BONES @ kp, axis=1)
            parts.append(self.view_plane_weight * dz / np.maximum(length, 1e-6))
        return np.concatenate([parts[0], self.prior_gain * np.concatenate(parts[1:])])

    def split(self, params: np.ndarray) -> tuple[float, float]:
        """(reprojection RMS [input units], prior RMS) of a solution."""
        r = self.residuals(params)
        n = 2 * int(self.vis.sum())
        reproj = r[:n].reshape(-1, 2) * self.extent
        return float(np.sqrt(np.mean(np.sum(reproj**2, axis=1)))), float(
            np.sqrt(np.mean(r[n:] ** 2))
        )

    # ------------------------------------------------------------- solving
    def initial(self) -> np.ndarray:
        params = np.zeros(self.s_cam.stop)
        params[self.s_q] = self.q0
        kp = self.keypoints(params)[0]
        sel = TORSO_MASK & self.vis
        if sel.sum() < 4:
            sel = self.vis
        cam = fit_camera(
            kp[sel],
            self.u[sel],
            model="weak-perspective",
            focal_length=self.focal,
            principal_point=self.pp,
        )
        return self._with_camera(params, cam)

    def corpus_starts(self, params: np.ndarray, count: int) -> list[np.ndarray]:
        """Starts from the corpus configurations whose projections best match the 2D pose.

        Every corpus pose gets its best weak-perspective view; the ``count`` best
        matches give joint angles and lean, with the camera refit to them.
        """
        qpos, poses = sample_configurations(self.h)
        joints = np.clip(qpos[:, self.h.qpos_adr], self.q_lo, self.q_hi)
        quats = qpos[:, self.h.root_qpos_adr + 3 : self.h.root_qpos_adr + 7]
        leans = Rotation.from_quat(quats, scalar_first=True).as_euler("xyz")[:, :2]
        # The corpus and its mirror image, so mirrored inputs find mirrored starts.
        joints = np.concatenate([joints, joints[:, self._mirror_perm] * self._mirror_sign])
        leans = np.concatenate([leans, leans * [-1.0, 1.0]])
        poses = np.concatenate([poses, mirror_3d(poses)])
        resid = batched_weak_cost(poses[:, self.vis], self.u[self.vis])
        order = np.argsort(resid, kind="stable")[:count]
        starts = []
        for m in order:
            p = params.copy()
            p[self.s_q] = np.clip(joints[m], self.q_lo, self.q_hi)
            p[self.s_lean] = np.clip(leans[m], -_MAX_LEAN, _MAX_LEAN)
            kp = self.keypoints(p)[0]
            cam = fit_camera(
                kp[self.vis],
                self.u[self.vis],
                model="weak-perspective",
                focal_length=self.focal,
                principal_point=self.pp,
            )
            starts.append(self._with_camera(p, cam))
        return starts

    def _with_camera(self, params: np.ndarray, cam: ProjectionCamera) -> np.ndarray:
        out = params.copy()
        t = cam.translation
        out[self.s_cam] = np.concatenate(
            [Rotation.from_matrix(cam.rotation).as_rotvec(), t[:2], [np.log(max(t[2], 0.31))]]
        )
        return np.clip(out, self.lo + 1e-9, self.hi - 1e-9)

    def solve(self, start: np.ndarray) -> np.ndarray:
        sol = optimize.least_squares(
            self.residuals,
            np.clip(start, self.lo + 1e-9, self.hi - 1e-9),
            bounds=(self.lo, self.hi),
            method="trf",
            x_scale="jac",
            max_nfev=_MAX_NFEV,
            ftol=1e-6,
            xtol=1e-6,
        )
        return sol.x

    def flipped_start(
        self, params: np.ndarray, pivot: str, joints: tuple[str, ...], prefixes: tuple[str, ...]
    ) -> np.ndarray:
        """A start with some keypoints reflected in depth and their limb's angles refit."""
        cam = self.camera(params)
        kp = self.keypoints(params)[0]
        pc = cam.to_camera(kp)
        z0 = pc[KEYPOINT_INDEX[pivot], 2]
        idx = [KEYPOINT_INDEX[j] for j in joints]
        pc[idx, 2] = 2.0 * z0 - pc[idx, 2]
        target = (pc - cam.translation) @ cam.rotation
        free = np.array([n.startswith(prefixes) for n in self.h.joint_names])
        q_idx = np.flatnonzero(free)

        def resid(qf: np.ndarray) -> np.ndarray:
            p = params.copy()
            p[q_idx] = qf
            return (self.keypoints(p)[0][idx] - target[idx]).ravel()

        sol = optimize.least_squares(
            resid,
            params[q_idx],
            bounds=(self.q_lo[free], self.q_hi[free]),
            method="trf",
            max_nfev=30,
        )
        out = params.copy()
        out[q_idx] = sol.x
        return out


def lift_kinematic(
    pose_2d: np.ndarray,
    visible: np.ndarray,
    humanoid: Humanoid | None,
    model: str,
    focal_length: float | None,
    principal_point: np.ndarray,
    extent: float,
    flips: bool = True,
    noise: float = 0.0,
) -> list[LiftCandidate]:
    """Kinematic fit with depth-flip restarts; returns unranked candidates.

    Args:
        pose_2d: (14, 2) [input units] (NaN rows are ignored through ``visible``).
        visible: (14,) bool.
        humanoid: The model (default ``load_humanoid()``).
        model: ProjectionCamera model name.
        focal_length: [input units] or None.
        principal_point: (2,) [input units].
        extent: Longest side of the 2D pose's bounding box [input units].
        flips: Restart from every limb's depth flip.
        noise: Expected 2D noise (std per coordinate) over the body's 2D height.
            The priors weigh in proportion to it (0 counts as 0.06 %, about half
            a pixel), and above 0 a prior keeps limbs near the image plane.

    Returns:
        The local minima as :class:`~humanoid_pose.lifting.LiftCandidate` (score:
        normalized reprojection RMS plus the prior RMS).
    """
    h = load_humanoid() if humanoid is None else humanoid
    pp = np.asarray(principal_point, dtype=float)
    u = np.asarray(pose_2d, dtype=float)
    # Weak perspective: scaling or shifting the 2D changes only the camera. The
    # search is path dependent (finite-difference steps follow the parameters'
    # magnitudes), so it runs on the 2D centred on its box and of unit extent, and
    # the cameras are mapped back; that makes the invariance exact.
    centre, unit = np.zeros(2), 1.0
    if model == "weak-perspective":
        box = u[visible]
        centre, unit = 0.5 * (box.min(axis=0) + box.max(axis=0)), float(extent)
    # Weak perspective: the principal point is a shift that the camera's
    # translation absorbs, so the fit puts it at the box centre too.
    u_n, pp_n = (u - centre) / unit, (pp - centre) / unit
    if model == "weak-perspective":
        pp_n = np.zeros(2)
    focal_n = None if focal_length is None else float(focal_length) / unit
    # The input and its mirror image may reach different minima (which flip is
    # tried first, finite-difference steps): both are searched and pooled, so a
    # mirrored input gives exactly the mirrored pose.
    mirrored_2d = mirror(u_n, axis_x=float(pp_n[0]))
    mirrored_vis = visible[MIRROR_PERMUTATION]
    extent_n = extent / unit
    # The solver's many tiny SVDs run 2-5x slower when BLAS spreads them over threads.
    with threadpool_limits(limits=1, user_api="blas"):
        direct = _lift_kinematic(
            KinematicFit(h, u_n, visible, model, focal_n, pp_n, extent_n, noise), flips
        )
        other = _lift_kinematic(
            KinematicFit(h, mirrored_2d, mirrored_vis, model, focal_n, pp_n, extent_n, noise),
            flips,
        )
    pooled = direct + [_mirrored_candidate(c) for c in other]
    if model != "weak-perspective":
        return pooled
    return [_rescaled_candidate(c, centre, unit, pp) for c in pooled]


def _rescaled_candidate(
    cand: LiftCandidate, centre: np.ndarray, unit: float, principal_point: np.ndarray
) -> LiftCandidate:
    """A weak-perspective candidate of ``(u - centre) / unit`` (principal point 0), for ``u``.

    ``u = f Xc[:2] / tz + centre`` is rewritten with the given principal point by
    shifting the camera's translation by ``(centre - principal_point) tz / f``.
    """
    focal = cand.camera.focal_length * unit
    t = cand.camera.translation.copy()
    t[:2] += (centre - principal_point) * t[2] / focal
    cam = cand.camera.replace(focal_length=focal, principal_point=principal_point, translation=t)
    return LiftCandidate(
        cand.keypoints, cam, cand.score, cand.reprojection_error * unit, cand.flip_signature
    )


def _mirrored_candidate(cand: LiftCandidate) -> LiftCandidate:
    """The candidate of a mirrored 2D pose, as a solution of the original pose.

    With ``Xc = R X + t`` projecting the body-frame pose ``X`` onto the image
    mirrored about the principal point, the mirrored pose ``D3 X`` (y negated,
    sides swapped) projects onto the original image through ``D2 R D3`` and
    ``D2 t``, D2 negating the camera's x and D3 the body's y.
    """
    d2, d3 = np.diag([-1.0, 1.0, 1.0]), np.diag([1.0, -1.0, 1.0])
    cam = cand.camera.replace(
        rotation=d2 @ cand.camera.rotation @ d3, translation=d2 @ cand.camera.translation
    )
    pose = mirror_3d(cand.keypoints)
    return LiftCandidate(pose, cam, cand.score, cand.reprojection_error, flip_signature(pose, cam))


def _lift_kinematic(fit: KinematicFit, flips: bool) -> list[LiftCandidate]:
    visible, extent = fit.vis, fit.extent
    init = fit.initial()
    solutions = [fit.solve(p) for p in [init, *fit.corpus_starts(init, _CORPUS_STARTS)]]
    found = [fit.keypoints(p)[0] for p in solutions]
    costs = [float(np.sum(fit.residuals(p) ** 2)) for p in solutions]
    if flips:
        # Iterated local search over the depth flips: flip each limb of the best
        # minimum, keep the best, and go on while that improves.
        for _ in range(_FLIP_ROUNDS):
            best = int(np.argmin(costs))
            for pivot, joints, prefixes in _FLIPS:
                if not all(visible[KEYPOINT_INDEX[j]] for j in (pivot, *joints)):
                    continue
                start = fit.flipped_start(solutions[best], pivot, joints, prefixes)
                kp = fit.keypoints(start)[0]
                # A limb in the image plane flips onto itself; a flip tried in an
                # earlier round leads back to a known minimum.
                if any(np.linalg.norm(kp - f, axis=1).mean() < _DUPLICATE for f in found):
                    continue
                solutions.append(fit.solve(start))
                found.append(fit.keypoints(solutions[-1])[0])
                costs.append(float(np.sum(fit.residuals(solutions[-1]) ** 2)))
            if int(np.argmin(costs)) == best:
                break
    out = []
    for params, kp in zip(solutions, found):
        pose, cam = recanonicalize(kp, fit.camera(params))
        reproj, prior = fit.split(params)
        # Normalized reprojection RMS plus prior RMS: measured to rank depth flips
        # better than the raw objective (benchmarks/bench_lifting.py).
        score = reproj / extent + prior
        out.append(LiftCandidate(pose, cam, score, reproj, flip_signature(pose, cam)))
    return out
