"""The humanoid's skeleton fitted to a cluster's member photos (bundle adjustment).

Unknowns: the joint angles (within their limits), the root's orientation,
segment lengths free within human ranges, and one scaled orthographic camera
per member. Levenberg-Marquardt with the camera blocks eliminated by the Schur
complement; residuals whitened by each member's covariance (white noise plus
joint jitter, since members are different people); priors on the joints, the
proportions, upright cameras and a bounded pull towards the single-view lift.

Over CONTRIBUTING.md's 300 lines because it is one problem: the 3D fit that starts
the bundle adjustment, the bundle adjustment with its Schur complement, whitening
and lens model, and their priors share one parameter vector.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
import functools
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy import optimize
from scipy.spatial.transform import Rotation

from humanoid_pose.lifting.affine import member_weights
from humanoid_pose.lifting.corpus import sample_configurations
from humanoid_pose.lifting.frames import TORSO_MASK
from humanoid_pose.lifting.kinematic import (
    SEGMENTS,
    cross3,
    left_jacobian,
    segment_scale_jacobian,
    segment_scale_map,
    skew,
)
from humanoid_pose.lifting.metrics import pa_mpjpe, similarity_transform
from humanoid_pose.robot.humanoid import Humanoid
from humanoid_pose.skeleton import NUM_KEYPOINTS

__all__ = [
    "NOISE_FLOOR",
    "HumanoidViewsFit",
    "MemberLenses",
    "nearest_corpus_joints",
    "upright_prior",
]

NOISE_FLOOR = 0.004  # Smallest 2D noise assumed [member extents]: sub-pixel rounding.
_JOINT_SIGMA = 0.5  # Scale of the Cauchy joint prior [rad].
_JOINT_PRIOR = 1.0  # Its weight, in units of one keypoint's 2D noise.
_ANCHOR_SIGMA = np.radians(12.0)  # Scale [rad] of the pull towards the single-view lift...
_ANCHOR_PRIOR = 2.0  # ...whose cost is bounded by this squared per joint.
_SCALE_SIGMA = np.log(1.2)  # Segment factors: a prior of about +-20 %...
_MAX_LOG_SCALE = np.log(1.35)  # ...bounded at +-35 %.
_SCALE_PRIOR = 2.5  # Weight of that prior.
_BA_TOLERANCE = 1e-4  # It stops when an iteration lowers the cost by less than this share.
_BA_ITERATIONS = 80  # Levenberg-Marquardt iterations of the skeleton's bundle adjustment.
_ROLL_SIGMA = np.sin(np.radians(5.0))  # Photos are level to about 5 deg...
_ELEVATION_SIGMA = np.sin(np.radians(15.0))  # ...from about the body's height, +-15 deg...
_AZIMUTH_SIGMA = np.sin(np.radians(45.0))  # ...and more often from the front than the side...
_JITTER_PER_NOISE = np.radians(6.0) / 0.02  # Members' joints differ by 6 deg at 2 % noise.
_FD_STEP = 1e-6  # Forward-difference step of the keypoint Jacobian (relative).
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
# A keypoint nearer the camera than this share of the body's distance is held
# there: a step that would put it behind the lens is not a pose.
_MIN_DEPTH_RATIO = 0.2
_FOCAL_SIGMA = np.log(1.5)  # A photo's focal length is the typical one within a factor ~1.5.


@dataclass(frozen=True)
class MemberLenses:
    """Each member photo's lens, in its own units (member extents).

    A pinhole camera of focal length ``f`` seen through the scaled orthographic
    parametrization ``s, t``: the body's origin is ``f / s`` away [m].
    """

    focal: np.ndarray
    """(N,) focal lengths [member extents]; infinite: a scaled orthographic view."""
    principal: np.ndarray
    """(N, 2) principal points [member extents], in the members' coordinates."""

    def subset(self, index: np.ndarray) -> MemberLenses:
        """The lenses of the members ``index`` (indices or a boolean mask)."""
        return MemberLenses(self.focal[index], self.principal[index])


def upright_prior(rot: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (N, 3) and their Jacobians (N, 3, 6) of photos taken upright.

    People hold cameras level: the image x axis is horizontal (no roll), the
    camera is near the body's height (elevation about 0 +- 15 deg), and more
    photos show a person from the front than from the side (a weak prior on the
    sine of the azimuth, sigma sin 45 deg). Without
    this prior, the shapes an affine camera cannot tell apart (a nearly planar
    body seen from views that turn about one axis stretches and tilts freely)
    all explain the members; with it the body's up is the photos' up.

    Args:
        rot: (N, 3, 3) rotations body -> camera.
        active: (N,) weight of each member's prior (0 for unusable members).
    """
    roll = rot[:, 0, 2] / _ROLL_SIGMA
    d_roll = np.stack([-rot[:, 0, 1], rot[:, 0, 0], np.zeros(len(rot))], axis=1) / _ROLL_SIGMA
    sin_el = -rot[:, 2, 2]  # Height of the camera seen from the body, as a sine.
    elev = sin_el / _ELEVATION_SIGMA
    d_elev = -np.stack([-rot[:, 2, 1], rot[:, 2, 0], np.zeros(len(rot))], axis=1) / _ELEVATION_SIGMA
    side = -rot[:, 2, 1] / _AZIMUTH_SIGMA  # sin(azimuth) cos(elevation)
    d_side = np.stack([-rot[:, 2, 2], np.zeros(len(rot)), rot[:, 2, 0]], axis=1) / _AZIMUTH_SIGMA
    res = np.stack([roll, elev, side], axis=1) * active[:, None]
    jac = np.zeros((len(rot), 3, 6))
    jac[:, 0, :3], jac[:, 1, :3], jac[:, 2, :3] = d_roll, d_elev, d_side
    return res, jac * active[:, None, None]


def _rotvec_quat(rotvec: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation vector; scipy's is 10x slower for one."""
    theta = float(np.sqrt(rotvec @ rotvec))
    if theta < 1e-9:
        return np.array([1.0, *(0.5 * rotvec)])
    return np.array([np.cos(0.5 * theta), *(np.sin(0.5 * theta) / theta * rotvec)])


class HumanoidViewsFit:
    """The humanoid's joint angles, root pose and proportions fitted to 3D or to views.

    Parameter vector: ``[q (J) | root rotation vector (3) | root position (3) [m]
    | log segment factors (S)]``.
    """

    def __init__(self, humanoid: Humanoid, noise: float) -> None:
        self.h = humanoid
        self.data = mujoco.MjData(humanoid.model)
        nj = len(humanoid.joint_names)
        ns = len(SEGMENTS)
        self.s_q = slice(0, nj)
        self.s_rot = slice(nj, nj + 3)
        self.s_pos = slice(nj + 3, nj + 6)
        self.s_scale = slice(nj + 6, nj + 6 + ns)
        self.size = nj + 6 + ns
        lo, hi = humanoid.joint_ranges[:, 0], humanoid.joint_ranges[:, 1]
        neutral = humanoid.neutral_qpos()
        self.base = neutral.copy()
        self.q0 = np.clip(humanoid.joint_vector(neutral), lo, hi)
        self.lo = np.concatenate([lo, [-np.inf] * 6, [-_MAX_LOG_SCALE] * ns])
        self.hi = np.concatenate([hi, [np.inf] * 6, [_MAX_LOG_SCALE] * ns])
        self.noise = noise
        # The single-view lift's joints, once known (see lift_views): a bounded pull.
        self.anchor = self.q0.copy()
        self.anchored = 0.0
        self.height = float(np.ptp(humanoid.keypoint_positions(neutral)[:, 2]))
        # Which joints move which keypoint sites (a joint moves its body's subtree),
        # for the analytic Jacobian; hinges only (a model with other joints is
        # differenced).
        m = humanoid.model
        self._joint_body = m.jnt_bodyid[humanoid.joint_ids]
        self._analytic = bool(np.all(m.jnt_type[humanoid.joint_ids] == _HINGE))
        moves = np.zeros((NUM_KEYPOINTS, nj), dtype=bool)
        for k, body in enumerate(m.site_bodyid[humanoid.keypoint_site_ids]):
            while body > 0:
                moves[k] |= self._joint_body == body
                body = m.body_parentid[body]
        self._moves = moves[:, :, None]

    def qpos(self, params: np.ndarray) -> np.ndarray:
        q = self.base.copy()
        adr = self.h.root_qpos_adr
        q[adr : adr + 3] = params[self.s_pos]
        q[adr + 3 : adr + 7] = _rotvec_quat(params[self.s_rot])
        q[self.h.qpos_adr] = params[self.s_q]
        return q

    def keypoints(self, params: np.ndarray) -> np.ndarray:
        """Keypoints (14, 3) [m] of a parameter vector, segments scaled."""
        self.data.qpos[:] = self.qpos(params)
        mujoco.mj_kinematics(self.h.model, self.data)
        kp = self.data.site_xpos[self.h.keypoint_site_ids]
        return segment_scale_map(np.exp(params[self.s_scale])) @ kp

    def priors(self, params: np.ndarray) -> np.ndarray:
        # Cauchy on the joints: most rest near neutral while a few go far.
        z = (params[self.s_q] - self.q0) / _JOINT_SIGMA
        joint = _JOINT_PRIOR * np.sign(z) * np.sqrt(np.log1p(z**2))
        scale = _SCALE_PRIOR * params[self.s_scale] / _SCALE_SIGMA
        anchor = _ANCHOR_PRIOR * np.tanh((params[self.s_q] - self.anchor) / _ANCHOR_SIGMA)
        return np.concatenate([joint, scale, anchor * self.anchored])

    def start(self, joints: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Parameters with these joint angles, the root placed so the torso meets ``points``."""
        params = np.zeros(self.size)
        params[self.s_q] = np.clip(joints, self.lo[self.s_q], self.hi[self.s_q])
        kp = self.keypoints(params)
        sel = TORSO_MASK & np.isfinite(points).all(axis=1)
        rot, _, shift = similarity_transform(kp[sel], points[sel], scale=False)
        # The keypoints were computed with the root at the origin, unrotated.
        params[self.s_rot] = Rotation.from_matrix(rot).as_rotvec()
        params[self.s_pos] = shift
        return params

    def _residual_3d(self, params: np.ndarray, points: np.ndarray) -> np.ndarray:
        sigma = max(self.noise, NOISE_FLOOR) * self.height
        return np.concatenate(
            [((self.keypoints(params) - points) / sigma).ravel(), self.priors(params)]
        )

    def cost_3d(self, points: np.ndarray):
        """A key function: the 3D cost of a parameter vector."""
        return lambda params: float(np.sum(self._residual_3d(params, points) ** 2))

    def fit_3d(self, points: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, float]:
        """Least squares to 3D points (14, 3) [m] in units of 3D noise."""

        def residual(p: np.ndarray) -> np.ndarray:
            return self._residual_3d(p, points)

        sigma = max(self.noise, NOISE_FLOOR) * self.height

        def jacobian(p: np.ndarray) -> np.ndarray:
            # The keypoints' own forward differences (scipy's would also difference
            # the priors, whose derivative is known); the root position moves them all.
            _, dk = self.keypoint_jacobian(p)
            dk[:, :, self.s_pos] = np.eye(3)
            return np.vstack([dk.reshape(3 * NUM_KEYPOINTS, -1) / sigma, self.prior_jacobian(p)])

        sol = optimize.least_squares(
            residual,
            np.clip(start, self.lo + 1e-9, self.hi - 1e-9),
            jac=jacobian,
            bounds=(self.lo, self.hi),
            method="trf",
            x_scale="jac",
            max_nfev=60 * self.size,
            ftol=1e-6,
            xtol=1e-7,
        )
        return sol.x, float(np.sum(sol.fun**2))

    def prior_jacobian(self, params: np.ndarray) -> np.ndarray:
        """d priors / d params, (J + S, P)."""
        z = (params[self.s_q] - self.q0) / _JOINT_SIGMA
        az = np.abs(z)
        root = np.sqrt(np.log1p(z**2))
        slope = np.where(az > 1e-6, az / ((1.0 + z**2) * np.maximum(root, 1e-12)), 1.0)
        nj, ns = len(z), len(SEGMENTS)
        jac = np.zeros((2 * nj + ns, self.size))
        joints = np.arange(self.s_q.start, self.s_q.stop)
        jac[np.arange(nj), joints] = _JOINT_PRIOR * slope / _JOINT_SIGMA
        jac[nj + np.arange(ns), np.arange(self.s_scale.start, self.s_scale.stop)] = (
            _SCALE_PRIOR / _SCALE_SIGMA
        )
        th = np.tanh((params[self.s_q] - self.anchor) / _ANCHOR_SIGMA)
        jac[nj + ns + np.arange(nj), joints] = (
            self.anchored * _ANCHOR_PRIOR * (1.0 - th**2) / _ANCHOR_SIGMA
        )
        return jac

    def keypoint_jacobian(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints (14, 3) [m] and their Jacobian (14, 3, P), the root position's
        columns 0 (it is the cameras' offset: a gauge).

        Analytic for hinge joints: a hinge turns the sites below it about its axis
        through its anchor, the root's rotation vector turns all of them (SO(3)
        left Jacobian), and the segment factors scale the bone chains linearly.
        """
        if not self._analytic:
            return self._differenced_jacobian(params)
        d = self.data
        d.qpos[:] = self.qpos(params)
        mujoco.mj_kinematics(self.h.model, d)
        raw = d.site_xpos[self.h.keypoint_site_ids].copy()
        factors = np.exp(params[self.s_scale])
        scale_map = segment_scale_map(factors)
        jac = np.zeros((NUM_KEYPOINTS, 3, self.size))
        ids = self.h.joint_ids
        arms = raw[:, None] - d.xanchor[ids][None]  # (14, J, 3)
        d_q = cross3(d.xaxis[ids][None], arms) * self._moves
        nj = self.s_q.stop
        jac[:, :, self.s_q] = (
            (scale_map @ d_q.reshape(NUM_KEYPOINTS, -1))
            .reshape(NUM_KEYPOINTS, nj, 3)
            .transpose(0, 2, 1)
        )
        d_rot = -skew(raw - params[self.s_pos]) @ left_jacobian(params[self.s_rot])
        jac[:, :, self.s_rot] = (scale_map @ d_rot.reshape(NUM_KEYPOINTS, -1)).reshape(
            NUM_KEYPOINTS, 3, 3
        )
        jac[:, :, self.s_scale] = segment_scale_jacobian(raw, factors)
        return scale_map @ raw, jac

    def _differenced_jacobian(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`keypoint_jacobian` by forward differences, for any joint type."""
        kp = self.keypoints(params)
        jac = np.empty((NUM_KEYPOINTS, 3, self.size))
        jac[:, :, self.s_pos] = 0.0  # The root position is the cameras' offset: a gauge.
        for j in range(self.size):
            if self.s_pos.start <= j < self.s_pos.stop:
                continue
            step = _FD_STEP * (1.0 + abs(params[j]))
            p = params.copy()
            # Step inwards at a bound, so the joint limits are never crossed.
            p[j] = p[j] + step if p[j] + step <= self.hi[j] else p[j] - step
            jac[:, :, j] = (self.keypoints(p) - kp) / (p[j] - params[j])
        return kp, jac

    def bundle_adjust(
        self,
        params: np.ndarray,
        cams: tuple[np.ndarray, np.ndarray, np.ndarray],
        un: np.ndarray,
        mask: np.ndarray,
        prior: np.ndarray,
        floor: float,
        iterations: int = _BA_ITERATIONS,
        lens: MemberLenses | None = None,
    ) -> tuple[
        np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray, np.ndarray, np.ndarray
    ]:
        """Joint angles, proportions and every member's camera, by Levenberg-Marquardt.

        Bundle adjustment of the skeleton: the residual of member ``i`` is
        ``s_i R_i[:2] K(params) + t_i - u_i`` over its visible keypoints (scaled
        orthographic), or with ``lens`` its pinhole version ``(s_i R_i[:2] K + t_i
        - p_i) / (1 + s_i R_i[2] K / f_i) + p_i`` (focal length ``f_i`` and principal
        point ``p_i`` known, the distance ``f_i / s_i`` free). Members are
        different people holding the posture a little differently, so the residual
        is not white: it is whitened by its covariance ``sigma^2 I + s^2 J J^T
        jitter^2``, J the projected keypoints' Jacobian in the joint angles, so that
        a limb held a few degrees otherwise costs little, and cannot be explained
        instead by depth and each member picking the side it is seen from (a
        nearly planar body looks the same from +a and -a). Robust member weights
        are re-estimated every iteration. The camera blocks (rotation increment,
        scale, offset: 6 per member) are eliminated by the Schur complement, so a
        step costs about as much for 150 members as for 5.

        Args:
            lens: Each member's focal length and principal point [member extents];
                None (or an infinite focal length) for scaled orthographic views.

        Returns:
            ``(params, cameras, rms, weights, logdet)``, ``rms`` the members' whitened
            residuals expressed as 2D RMS distances [member extents], ``logdet`` (N,)
            the log determinant of each member's residual covariance over the
            white noise's.
        """
        rot, scale, trans = (np.array(c, dtype=float) for c in cams)
        n = len(un)
        u = np.where(mask[..., None], un, 0.0).reshape(n, -1)
        m = np.repeat(mask, 2, axis=1).astype(float)  # (N, 28)
        counts = np.maximum(m.sum(axis=1), 1.0)
        sigma = floor
        jitter = _JITTER_PER_NOISE * self.noise
        active = np.sqrt(prior)
        lam = 1e-3

        inv_f0 = np.zeros(n) if lens is None else 1.0 / np.asarray(lens.focal, dtype=float)
        pp = np.zeros((n, 2)) if lens is None else np.asarray(lens.principal, dtype=float)
        # With lenses, each member's log focal length is a 7th camera parameter under
        # a prior: the lens is a typical one, not a known one (zoom, crops).
        nc = 6 if lens is None else 7
        log_focal = np.zeros(n)
        inv_f = inv_f0

        def focal_prior(log_focal):
            return active * log_focal / _FOCAL_SIGMA if nc == 7 else np.zeros(n)

        def project(kp, rot, scale, trans):
            # v: the image point relative to the principal point; g: depth over the
            # distance of the body's origin (1 there; scaled orthographic: always 1).
            proj = kp @ rot[:, :2].transpose(0, 2, 1)
            depth = rot[:, 2] @ kp.T
            g = np.maximum(1.0 + (scale * inv_f)[:, None] * depth, _MIN_DEPTH_RATIO)
            v = (scale[:, None, None] * proj + (trans - pp)[:, None]) / g[..., None]
            return v, proj, depth, g

        def residuals(kp, rot, scale, trans):
            v, proj, _, _ = project(kp, rot, scale, trans)
            r = (v + pp[:, None]).reshape(n, -1) - u
            return r * m, proj

        def point_jacobian(kp, rot, scale, trans):
            # d r / d X (N, 14, 2, 3) = s / g (R[:2] - v R[2] / f).
            v, proj, depth, g = project(kp, rot, scale, trans)
            d = rot[:, None, :2, :] - inv_f[:, None, None, None] * (
                v[..., None] * rot[:, None, None, 2, :]
            )
            d_scale = (proj - inv_f[:, None, None] * v * depth[..., None]) / g[..., None]
            # d r / d log f = v s depth / (f g).
            d_focal = v * ((scale * inv_f)[:, None] * depth / g)[..., None]
            return (scale[:, None] / g)[..., None, None] * d, d_scale, 1.0 / g, d_focal

        def whitening(dk, rot, scale, trans, kp):
            d_x = point_jacobian(kp, rot, scale, trans)[0]
            jq = d_x @ dk[:, :, self.s_q]
            jq = jq.reshape(n, 2 * NUM_KEYPOINTS, -1) * m[..., None]
            cov = jitter**2 * (jq @ jq.transpose(0, 2, 1)) + sigma**2 * np.eye(len(m[0]))
            return np.linalg.inv(np.linalg.cholesky(cov))  # (N, 28, 28): W r is white

        def chi2(white, r):
            return (white @ r[..., None])[..., 0] ** 2

        def total(r, params, w, rot, white, log_focal):
            data = float(np.sum(w * chi2(white, r).sum(axis=1)))
            upright = upright_prior(rot, active)[0]
            lens_cost = np.sum(focal_prior(log_focal) ** 2)
            return data + float(np.sum(self.priors(params) ** 2) + np.sum(upright**2) + lens_cost)

        def as_rms(r, white):
            return sigma * np.sqrt(chi2(white, r).sum(axis=1) / counts)

        kp, dk = self.keypoint_jacobian(params)
        white = whitening(dk, rot, scale, trans, kp)
        r, proj = residuals(kp, rot, scale, trans)
        weights = member_weights(as_rms(r, white), prior, floor)
        for _ in range(iterations):
            kp, dk = self.keypoint_jacobian(params)
            white = whitening(dk, rot, scale, trans, kp)
            r, proj = residuals(kp, rot, scale, trans)
            cost = total(r, params, weights, rot, white, log_focal)
            sw = np.sqrt(weights)[:, None, None] * white  # (N, 28, 28)
            rw = (sw @ r[..., None])[..., 0]
            d_x, d_scale, inv_g, d_focal = point_jacobian(kp, rot, scale, trans)
            # d r / d params: (d r / d X) dK.
            j_p = d_x @ dk
            j_p = sw @ (j_p.reshape(n, -1, self.size) * m[..., None])
            # d r / d (rotation increment w, scale, offset): R exp([w]x) X ~ R (X + w x X).
            skew = np.zeros((NUM_KEYPOINTS, 3, 3))
            skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -kp[:, 2], kp[:, 1], -kp[:, 0]
            skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = kp[:, 2], -kp[:, 1], kp[:, 0]
            j_w = -(d_x @ skew)
            j_t = inv_g[..., None, None] * np.eye(2)
            blocks = [j_w, d_scale[..., None], j_t] + ([d_focal[..., None]] if nc == 7 else [])
            j_c = np.concatenate(blocks, axis=3)
            j_c = sw @ (j_c.reshape(n, -1, nc) * m[..., None])
            e_up, j_up6 = upright_prior(rot, active)
            j_up = np.zeros((n, 3, nc))
            j_up[:, :, :6] = j_up6
            j_ct = j_c.transpose(0, 2, 1)
            cc = j_ct @ j_c + j_up.transpose(0, 2, 1) @ j_up
            cp = j_ct @ j_p
            j_upt = j_up.transpose(0, 2, 1)
            gc = (j_ct @ rw[..., None])[..., 0] + (j_upt @ e_up[..., None])[..., 0]
            if nc == 7:
                cc[:, 6, 6] += (active / _FOCAL_SIGMA) ** 2
                gc[:, 6] += focal_prior(log_focal) * active / _FOCAL_SIGMA
            jpr = self.prior_jacobian(params)
            pr = self.priors(params)
            jp2 = j_p.reshape(-1, self.size)
            hpp = jp2.T @ jp2 + jpr.T @ jpr
            hpp[self.s_pos, self.s_pos] += np.eye(3)  # Gauge: zero gradient, so no step.
            # The body's heading is another (the cameras turn with it): keep it put.
            hpp[self.s_rot, self.s_rot] += 1e-6 * np.trace(hpp) / self.size * np.eye(3)
            gp = jp2.T @ rw.ravel() + jpr.T @ pr
            improved = False
            for _ in range(8):
                diag = np.einsum("nii->ni", cc)[:, :, None] * np.eye(nc)
                cc_d = cc + lam * (diag + 1e-9 * np.eye(nc))
                inv = np.linalg.inv(cc_d)
                ic_cp = inv @ cp  # (N, 6, P)
                ic_gc = (inv @ gc[..., None])[..., 0]
                schur = hpp + lam * np.diag(np.diag(hpp) + 1e-9)
                cp2 = cp.reshape(-1, self.size)
                schur -= cp2.T @ ic_cp.reshape(-1, self.size)
                rhs = -gp + cp2.T @ ic_gc.ravel()
                d_p = np.linalg.solve(schur, rhs)
                # Joints held at a limit the step would cross stay there (an active
                # bound), and the step is solved again without them.
                blocked = ((params <= self.lo + 1e-9) & (d_p < 0)) | (
                    (params >= self.hi - 1e-9) & (d_p > 0)
                )
                if blocked.any():
                    keep = ~blocked
                    d_p = np.zeros_like(d_p)
                    d_p[keep] = np.linalg.solve(schur[np.ix_(keep, keep)], rhs[keep])
                d_c = -(ic_gc + ic_cp @ d_p)
                new_params = np.clip(params + d_p, self.lo, self.hi)
                new_rot = rot @ Rotation.from_rotvec(d_c[:, :3]).as_matrix()
                new_scale = np.maximum(scale + d_c[:, 3], 1e-6)
                new_trans = trans + d_c[:, 4:6]
                new_log_focal = log_focal + d_c[:, 6] if nc == 7 else log_focal
                inv_f = inv_f0 * np.exp(-new_log_focal)
                new_r, _ = residuals(self.keypoints(new_params), new_rot, new_scale, new_trans)
                new_cost = total(new_r, new_params, weights, new_rot, white, new_log_focal)
                if new_cost < cost:
                    params, rot, scale, trans = new_params, new_rot, new_scale, new_trans
                    log_focal = new_log_focal
                    lam = max(lam / 3.0, 1e-7)
                    improved = cost - new_cost > _BA_TOLERANCE * cost
                    break
                lam *= 8.0
                inv_f = inv_f0 * np.exp(-log_focal)
            r, _ = residuals(self.keypoints(params), rot, scale, trans)
            weights = member_weights(as_rms(r, white), prior, floor)
            if not improved:
                break
        # The covariance's size (log det over the white noise's), for comparing fits:
        # without it a pose could look better by making its own residuals cheap.
        kp, dk = self.keypoint_jacobian(params)
        white = whitening(dk, rot, scale, trans, kp)
        logdet = -2.0 * np.log(np.abs(np.einsum("nii->ni", white))).sum(axis=1)
        logdet -= 2.0 * len(m[0]) * np.log(sigma)
        fitted = None
        if lens is not None:
            fitted = MemberLenses(np.asarray(lens.focal, dtype=float) * np.exp(log_focal), pp)
        prior_cost = float(np.sum(focal_prior(log_focal) ** 2))
        return params, (rot, scale, trans), as_rms(r, white), weights, logdet, fitted, prior_cost


@functools.lru_cache(maxsize=4)
def _corpus(humanoid: Humanoid) -> tuple[np.ndarray, np.ndarray]:
    # Read from its disk cache once per process, not once per start.
    return sample_configurations(humanoid)


def nearest_corpus_joints(humanoid: Humanoid, points: np.ndarray, count: int) -> list[np.ndarray]:
    """Joint vectors of the corpus configurations nearest ``points`` after alignment."""
    qpos, poses = _corpus(humanoid)
    err = pa_mpjpe(poses, np.broadcast_to(points, poses.shape))
    order = np.argsort(err, kind="stable")[:count]
    return [qpos[i, humanoid.qpos_adr] for i in order]
