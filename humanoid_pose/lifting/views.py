"""One 3D pose from many photographs of a posture (multi-view lifting).

The final cluster of the consensus step holds many photographs of one posture,
taken from different sides. Averaging them into one 2D pose (the paper's
approximate pose) and lifting that single view leaves depth to priors; the
views that the average throws away are what resolves it, the way two cameras
triangulate a point. :func:`lift_views` fits one 3D skeleton and one camera per
member so that every member is explained:

1. **Affine structure from motion.** Every member is a scaled orthographic view
   of the same 3D pose. The centred member matrix is factorized (Tomasi &
   Kanade 1992) and upgraded to metric by asking each member's two camera rows
   to be orthogonal and of equal length; a flat start (the members' median, at
   depth 0) is tried beside it, for views too alike for the factorization.
2. **Robust alternation** (affine bundle adjustment): the cameras of all members
   in closed form for the current shape (:func:`~humanoid_pose.lifting.camera.
   fit_weak_cameras`), then the shape by weighted least squares per keypoint for
   the current cameras, with Cauchy weights on the members' residuals so that
   another posture or a bad detection counts little. A member whose left/right
   labels are swapped (a detector error, not a mirrored image) explains its
   photo better with the labels swapped back, and is corrected.
3. **The humanoid's skeleton.** Affine views cannot tell the shape from its mirror
   image in depth (every view of a reflected shape is a view of the shape). The
   humanoid is fitted to both, joint angles within their limits and segment
   lengths free within human ranges, first to the 3D points and then to every
   inlier member's 2D keypoints through its camera; anatomy (knees and elbows do
   not bend backwards) makes one of them fit better, and it is the answer.

Inputs are the members' 2D keypoints (N, 14, 2), image y down, in normalized box
units (as the clustering gives them) or pixels, NaN where missing, already
brought to one handedness (:func:`~humanoid_pose.clustering.align_mirror_images`).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt
from scipy import optimize
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from humanoid_pose.errors import InvalidKeypointsError, UnknownNameError
from humanoid_pose.lifting.camera import (
    CAMERA_MODELS,
    NOMINAL_DEPTH,
    ProjectionCamera,
    fit_camera,
    fit_weak_cameras,
)
from humanoid_pose.lifting.corpus import sample_configurations
from humanoid_pose.lifting.frames import TORSO_MASK, canonicalize, flip_signature
from humanoid_pose.lifting.kinematic import SEGMENTS, scale_segments
from humanoid_pose.lifting.lifter import lift
from humanoid_pose.lifting.metrics import procrustes_align
from humanoid_pose.lifting.results import LiftCandidate, MemberViews, Pose3D
from humanoid_pose.model import Humanoid, load_humanoid
from humanoid_pose.skeleton import MIRROR_PERMUTATION, NUM_KEYPOINTS

__all__ = ["lift_views"]

logger = logging.getLogger(__name__)

_EFFECTIVE_MEMBERS = 30.0  # The most members' worth of evidence a cluster carries.
_MIN_KEYPOINTS = 8  # Fewest visible keypoints a member needs to take part.
_ALTERNATIONS = 40  # Camera/shape alternations of the affine bundle adjustment.
_WEIGHT_SCALE = 1.5  # Scale of the member weights, in typical member residuals.
_OUTLIER_RATIO = 2.0  # Members beyond this many typical residuals are outliers.
_NOISE_FLOOR = 0.004  # Smallest 2D noise assumed [member extents]: sub-pixel rounding.
_SWAP_GAIN = 0.7  # Swapped labels are adopted when they cut a member's residual below this share.
_DAMPING = 1e-6  # Ridge that keeps a keypoint seen from one direction only where it was.
_CORPUS_STARTS = 3  # Starts of the 3D fit from the nearest corpus configurations.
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
_PRIOR_NOISE = 0.02  # The 2D noise at which the pull towards the single-view lift is full.
_SCREEN = 40  # Members the starts are screened on, beyond which they are a subset.
_START_TILT = 6.0  # Elevation [deg] added to the cameras the skeleton's fit starts from.
_FD_STEP = 1e-6  # Forward-difference step of the keypoint Jacobian (relative).
_PLANAR = 1.5  # Third singular value below this many noise edges: a planar shape.
_MIN_GRAM = 1e-3  # Smallest eigenvalue ratio of the metric upgrade's Gram matrix.
_TIE = 5.0  # Fits whose costs differ by less than this (in noise units squared)...
_TIE_SHARE = 0.002  # ...or this share of the best cost are a tie.
_RIVAL_DISTANCE = 0.03  # A fit this far [m, mean keypoint] from the chosen is a rival.
_SAME_SHAPE = 0.01  # Free shapes closer than this share of their size are one.
_FLAT_DEPTH = 0.05  # A shape shallower than this share of its height has no reflection.
_SAMPLE_SIZE = 5  # Members per random sample of the consensus start (RANSAC).
_SAMPLES = 40  # Random samples drawn.
_TRUNCATION = 2.0  # A member's residual counts up to this many noise levels in a score.


def _validate(
    poses_2d: npt.ArrayLike, weights: npt.ArrayLike | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(u, mask, usable, weights, extent, centre) of the members, or a clear error."""
    u = np.array(poses_2d, dtype=float)
    if u.ndim != 3 or u.shape[1:] != (NUM_KEYPOINTS, 2):
        raise InvalidKeypointsError(f"poses_2d must have shape (N, 14, 2). Got {u.shape}.")
    if np.isinf(u).any():
        raise InvalidKeypointsError("poses_2d contains infinite values.")
    if weights is None:
        w = np.ones(len(u))
    else:
        w = np.array(weights, dtype=float)
        if w.shape != (len(u),) or not (np.isfinite(w).all() and (w >= 0).all()):
            raise ValueError(
                f"weights must be {len(u)} finite non-negative values. Got shape {w.shape}."
            )
    visible = np.isfinite(u).all(axis=2)
    usable = (visible.sum(axis=1) >= _MIN_KEYPOINTS) & (w > 0)
    extent = np.zeros(len(u))
    centre = np.zeros((len(u), 2))
    for i in np.flatnonzero(usable):
        pts = u[i, visible[i]]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        extent[i] = float((hi - lo).max())
        centre[i] = 0.5 * (lo + hi)
        sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
        if not (extent[i] > 0) or sv[1] <= 1e-3 * sv[0]:
            usable[i] = False  # Collapsed to a point or a line.
    if usable.sum() < 2:
        raise InvalidKeypointsError(
            f"lift_views needs at least 2 usable members (>= {_MIN_KEYPOINTS} visible "
            f"keypoints, not collapsed, weight > 0). Got {int(usable.sum())} of {len(u)}."
        )
    return u, visible & usable[:, None], usable, w * usable, extent, centre


def _factorization(un: np.ndarray, mask: np.ndarray, floor: float) -> np.ndarray | None:
    """Tomasi-Kanade shape (14, 3) of the members seen whole, or None when degenerate."""
    full = mask.all(axis=1)
    if full.sum() < 3:
        return None
    v = un[full]
    v = v - v.mean(axis=1, keepdims=True)
    w = v.transpose(0, 2, 1).reshape(-1, NUM_KEYPOINTS)  # (2M, 14): x row, y row per member
    left, sv, vt = np.linalg.svd(w, full_matrices=False)
    # A planar shape (a t-pose seen from the front) leaves the third direction to
    # noise, and its metric upgrade would blow that noise up into depth.
    noise_edge = floor * (np.sqrt(w.shape[0]) + np.sqrt(w.shape[1]))
    if sv[2] <= max(1e-9 * sv[0], _PLANAR * noise_edge):
        return None
    m_hat = left[:, :3] * np.sqrt(sv[:3])
    s_hat = np.sqrt(sv[:3])[:, None] * vt[:3]
    a, b = m_hat[0::2], m_hat[1::2]

    def quad(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        # Coefficients of p^T L q in the 6 entries of a symmetric L.
        return np.stack(
            [
                p[:, 0] * q[:, 0],
                p[:, 1] * q[:, 1],
                p[:, 2] * q[:, 2],
                p[:, 0] * q[:, 1] + p[:, 1] * q[:, 0],
                p[:, 0] * q[:, 2] + p[:, 2] * q[:, 0],
                p[:, 1] * q[:, 2] + p[:, 2] * q[:, 1],
            ],
            axis=1,
        )

    rows = np.concatenate([quad(a, a) - quad(b, b), quad(a, b)])
    norm = (quad(a, a) + quad(b, b)).sum(axis=0, keepdims=True)
    lhs = np.concatenate([rows, norm])
    rhs = np.zeros(len(lhs))
    rhs[-1] = 2.0 * len(a)
    l6 = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    gram = np.array(
        [[l6[0], l6[3], l6[4]], [l6[3], l6[1], l6[5]], [l6[4], l6[5], l6[2]]], dtype=float
    )
    evals, evecs = np.linalg.eigh(gram)
    if evals[0] <= _MIN_GRAM * evals[-1]:
        return None  # Views too alike (or too noisy) to fix the depth scale.
    q = evecs * np.sqrt(evals)
    shape = np.linalg.solve(q, s_hat).T  # (14, 3)
    return shape if np.isfinite(shape).all() else None


def _consensus_start(
    un: np.ndarray, mask: np.ndarray, prior: np.ndarray, floor: float
) -> np.ndarray | None:
    """The factorization of the random sample of members that most others agree with.

    Another posture among the members would bend a factorization of all of them;
    as in RANSAC, small samples are factorized and scored by every member's
    truncated residual. Samples are drawn in an order fixed by the members' own
    coordinates, so the result does not depend on the order they come in.
    """
    full = np.flatnonzero(mask.all(axis=1) & (prior > 0))
    if len(full) < 3:
        return None
    key = np.round(un[full].reshape(len(full), -1) @ np.linspace(1.0, 2.0, 2 * NUM_KEYPOINTS), 9)
    full = full[np.argsort(key, kind="stable")]
    rng = np.random.default_rng(0)
    k = min(_SAMPLE_SIZE, len(full))
    samples = [np.arange(len(full))] if len(full) <= k else []
    samples += [rng.choice(len(full), k, replace=False) for _ in range(_SAMPLES)]
    cap = _TRUNCATION * floor * np.sqrt(2.0)
    best, best_cost = None, np.inf
    for sample in samples:
        sel = np.zeros(len(un), dtype=bool)
        sel[full[sample]] = True
        shape = _factorization(np.where(sel[:, None, None], un, np.nan), mask & sel[:, None], floor)
        if shape is None:
            continue
        _, _, _, rms = fit_weak_cameras(shape, un, mask, iterations=15)
        ok = np.isfinite(rms) & (prior > 0)
        cost = float(np.sum(prior[ok] * np.minimum(rms[ok], cap) ** 2))
        if cost < best_cost:
            best, best_cost = shape, cost
    return best


def _solve_shape(
    cams: tuple[np.ndarray, np.ndarray, np.ndarray],
    un: np.ndarray,
    mask: np.ndarray,
    weights: np.ndarray,
    previous: np.ndarray,
) -> np.ndarray:
    """Per keypoint, the weighted least-squares point that the cameras see at ``un``."""
    rot, scale, trans = cams
    a = scale[:, None, None] * rot[:, :2]  # (N, 2, 3)
    w = mask * weights[:, None]  # (N, 14)
    b = np.where(mask[..., None], un, 0.0) - trans[:, None]  # (N, 14, 2)
    h = np.einsum("nk,nij,nil->kjl", w, a, a)  # (14, 3, 3)
    g = np.einsum("nk,nij,nki->kj", w, a, b)  # (14, 3)
    damp = _DAMPING * np.maximum(np.trace(h, axis1=1, axis2=2), 1e-12)[:, None, None]
    h = h + damp * np.eye(3)
    g = g + damp[:, :, 0] * previous
    return np.linalg.solve(h, g[..., None])[..., 0]


def _robust_scale(residual: np.ndarray, prior: np.ndarray, floor: float) -> float:
    """The typical member residual (their median), floored by the expected noise."""
    ok = np.isfinite(residual) & (prior > 0)
    return max(float(np.median(residual[ok])), floor)


def _robust_weights(residual: np.ndarray, prior: np.ndarray, floor: float) -> np.ndarray:
    """Geman-McClure weights of the members from their residuals.

    Redescending: a member three times as far off as the typical one counts
    about 4 % as much, so a third of the cluster being another posture does not
    bend the shape (a Cauchy weight would still give it a fifth of the say).
    """
    ok = np.isfinite(residual) & (prior > 0)
    scale = _WEIGHT_SCALE * _robust_scale(residual, prior, floor)
    out = np.zeros_like(residual)
    out[ok] = prior[ok] / (1.0 + (residual[ok] / scale) ** 2) ** 2
    return out


def _alternate(
    shape: np.ndarray,
    un: np.ndarray,
    mask: np.ndarray,
    prior: np.ndarray,
    floor: float,
    iterations: int = _ALTERNATIONS,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray, np.ndarray]:
    """Robust affine bundle adjustment from a starting shape."""
    rot = None
    weights = prior.copy()
    for _ in range(iterations):
        rot, scale, trans, rms = fit_weak_cameras(
            shape, un, mask, iterations=10 if rot is not None else 30, initial_rotation=rot
        )
        weights = _robust_weights(rms, prior, floor)
        new = _solve_shape((rot, scale, trans), un, mask, weights, shape)
        step = float(np.abs(new - shape).max())
        shape = new
        if step < 1e-6:
            break
    rot, scale, trans, rms = fit_weak_cameras(shape, un, mask, iterations=10, initial_rotation=rot)
    return shape, (rot, scale, trans), rms, _robust_weights(rms, prior, floor)


def _fix_swaps(shape: np.ndarray, un: np.ndarray, mask: np.ndarray, rms: np.ndarray) -> np.ndarray:
    """Members whose left/right labels, swapped back, explain them much better."""
    swapped_u = un[:, MIRROR_PERMUTATION]
    swapped_m = mask[:, MIRROR_PERMUTATION]
    _, _, _, rms_s = fit_weak_cameras(shape, swapped_u, swapped_m)
    ok = np.isfinite(rms) & np.isfinite(rms_s)
    return ok & (rms_s < _SWAP_GAIN * rms)


def _up_vector(rot: np.ndarray, weights: np.ndarray) -> np.ndarray:
    # Photos are taken upright: each camera's image "up" (-y) is the world's up.
    up = -(weights[:, None] * rot[:, 1]).sum(axis=0)
    return up / max(np.linalg.norm(up), 1e-12)


def _rotations(rotvec: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 3) rotation vectors (Rodrigues)."""
    theta = np.linalg.norm(rotvec, axis=1)
    safe = np.where(theta > 1e-12, theta, 1.0)
    k = rotvec / safe[:, None]
    kx = np.zeros((len(rotvec), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    sin, cos = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3) + sin * kx + (1.0 - cos) * (kx @ kx)


def _upright_prior(rot: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (N, 2) and their Jacobians (N, 2, 6) of photos taken upright.

    People hold cameras level: the image x axis is horizontal (no roll), and the
    camera is near the body's height (elevation about 0 +- 15 deg). Without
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


class _HumanoidFit:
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
        return scale_segments(kp, np.exp(params[self.s_scale]))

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
        src, dst = kp[sel], points[sel]
        ms, md = src.mean(axis=0), dst.mean(axis=0)
        u, _, vt = np.linalg.svd((src - ms).T @ (dst - md))
        d = np.sign(np.linalg.det(vt.T @ u.T))
        rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
        # The keypoints were computed with the root at the origin, unrotated.
        params[self.s_rot] = Rotation.from_matrix(rot).as_rotvec()
        params[self.s_pos] = md - rot @ ms
        return params

    def _residual_3d(self, params: np.ndarray, points: np.ndarray) -> np.ndarray:
        sigma = max(self.noise, _NOISE_FLOOR) * self.height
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

        sol = optimize.least_squares(
            residual,
            np.clip(start, self.lo + 1e-9, self.hi - 1e-9),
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
        """Keypoints (14, 3) and their forward-difference Jacobian (14, 3, P)."""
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
    ) -> tuple[
        np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray, np.ndarray, np.ndarray
    ]:
        """Joint angles, proportions and every member's camera, by Levenberg-Marquardt.

        Bundle adjustment of the skeleton: the residual of member ``i`` is
        ``s_i R_i[:2] K(params) + t_i - u_i`` over its visible keypoints. Members are
        different people holding the posture a little differently, so the residual
        is not white: it is whitened by its covariance ``sigma^2 I + s^2 J J^T
        jitter^2``, J the projected keypoints' Jacobian in the joint angles, so that
        a limb held a few degrees otherwise costs little, and cannot be explained
        instead by depth and each member picking the side it is seen from (a
        nearly planar body looks the same from +a and -a). Robust member weights
        are re-estimated every iteration. The camera blocks (rotation increment,
        scale, offset: 6 per member) are eliminated by the Schur complement, so a
        step costs about as much for 150 members as for 5.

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

        def residuals(kp, rot, scale, trans):
            proj = np.einsum("nij,kj->nki", rot[:, :2], kp)
            r = (scale[:, None, None] * proj + trans[:, None]).reshape(n, -1) - u
            return r * m, proj

        def whitening(dk, rot, scale):
            jq = scale[:, None, None, None] * np.einsum(
                "nij,kjq->nkiq", rot[:, :2], dk[:, :, self.s_q]
            )
            jq = jq.reshape(n, 2 * NUM_KEYPOINTS, -1) * m[..., None]
            cov = jitter**2 * np.einsum("naq,nbq->nab", jq, jq) + sigma**2 * np.eye(len(m[0]))
            return np.linalg.inv(np.linalg.cholesky(cov))  # (N, 28, 28): W r is white

        def chi2(white, r):
            return np.einsum("nab,nb->na", white, r) ** 2

        def total(r, params, w, rot, white):
            data = float(np.sum(w * chi2(white, r).sum(axis=1)))
            upright = _upright_prior(rot, active)[0]
            return data + float(np.sum(self.priors(params) ** 2) + np.sum(upright**2))

        def as_rms(r, white):
            return sigma * np.sqrt(chi2(white, r).sum(axis=1) / counts)

        kp, dk = self.keypoint_jacobian(params)
        white = whitening(dk, rot, scale)
        r, proj = residuals(kp, rot, scale, trans)
        weights = _robust_weights(as_rms(r, white), prior, floor)
        for _ in range(iterations):
            kp, dk = self.keypoint_jacobian(params)
            white = whitening(dk, rot, scale)
            r, proj = residuals(kp, rot, scale, trans)
            cost = total(r, params, weights, rot, white)
            sw = np.sqrt(weights)[:, None, None] * white  # (N, 28, 28)
            rw = np.einsum("nab,nb->na", sw, r)
            # d r / d params: s R2 dK.
            j_p = scale[:, None, None, None] * np.einsum("nij,kjp->nkip", rot[:, :2], dk)
            j_p = np.einsum("nab,nbp->nap", sw, j_p.reshape(n, -1, self.size) * m[..., None])
            # d r / d (rotation increment w, scale, offset): R exp([w]x) X ~ R (X + w x X).
            skew = np.zeros((NUM_KEYPOINTS, 3, 3))
            skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -kp[:, 2], kp[:, 1], -kp[:, 0]
            skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = kp[:, 2], -kp[:, 1], kp[:, 0]
            j_w = -scale[:, None, None, None] * np.einsum("nij,kjl->nkil", rot[:, :2], skew)
            j_c = np.concatenate(
                [j_w, proj[..., None], np.broadcast_to(np.eye(2), proj.shape + (2,))], axis=3
            )
            j_c = np.einsum("nab,nbc->nac", sw, j_c.reshape(n, -1, 6) * m[..., None])
            e_up, j_up = _upright_prior(rot, active)
            cc = np.einsum("nka,nkb->nab", j_c, j_c) + np.einsum("nea,neb->nab", j_up, j_up)
            cp = np.einsum("nka,nkp->nap", j_c, j_p)
            gc = np.einsum("nka,nk->na", j_c, rw) + np.einsum("nea,ne->na", j_up, e_up)
            jpr = self.prior_jacobian(params)
            pr = self.priors(params)
            hpp = np.einsum("nkp,nkq->pq", j_p, j_p) + jpr.T @ jpr
            hpp[self.s_pos, self.s_pos] += np.eye(3)  # Gauge: zero gradient, so no step.
            # The body's heading is another (the cameras turn with it): keep it put.
            hpp[self.s_rot, self.s_rot] += 1e-6 * np.trace(hpp) / self.size * np.eye(3)
            gp = np.einsum("nkp,nk->p", j_p, rw) + jpr.T @ pr
            improved = False
            for _ in range(8):
                diag = np.einsum("nii->ni", cc)[:, :, None] * np.eye(6)
                cc_d = cc + lam * (diag + 1e-9 * np.eye(6))
                inv = np.linalg.inv(cc_d)
                ic_cp = inv @ cp  # (N, 6, P)
                ic_gc = np.einsum("nab,nb->na", inv, gc)
                schur = hpp + lam * np.diag(np.diag(hpp) + 1e-9)
                schur -= np.einsum("nap,naq->pq", cp, ic_cp)
                rhs = -gp + np.einsum("nap,na->p", cp, ic_gc)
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
                d_c = -(ic_gc + np.einsum("nap,p->na", ic_cp, d_p))
                new_params = np.clip(params + d_p, self.lo, self.hi)
                new_rot = np.einsum("nij,njk->nik", rot, _rotations(d_c[:, :3]))
                new_scale = np.maximum(scale + d_c[:, 3], 1e-6)
                new_trans = trans + d_c[:, 4:]
                new_r, _ = residuals(self.keypoints(new_params), new_rot, new_scale, new_trans)
                new_cost = total(new_r, new_params, weights, new_rot, white)
                if new_cost < cost:
                    params, rot, scale, trans = new_params, new_rot, new_scale, new_trans
                    lam = max(lam / 3.0, 1e-7)
                    improved = cost - new_cost > _BA_TOLERANCE * cost
                    break
                lam *= 8.0
            r, _ = residuals(self.keypoints(params), rot, scale, trans)
            weights = _robust_weights(as_rms(r, white), prior, floor)
            if not improved:
                break
        # The covariance's size (log det over the white noise's), for comparing fits:
        # without it a pose could look better by making its own residuals cheap.
        _, dk = self.keypoint_jacobian(params)
        logdet = -2.0 * np.log(np.abs(np.einsum("nii->ni", whitening(dk, rot, scale)))).sum(axis=1)
        logdet -= 2.0 * len(m[0]) * np.log(sigma)
        return params, (rot, scale, trans), as_rms(r, whitening(dk, rot, scale)), weights, logdet


@functools.lru_cache(maxsize=4)
def _corpus(humanoid: Humanoid) -> tuple[np.ndarray, np.ndarray]:
    # Read from its disk cache once per process, not once per start.
    return sample_configurations(humanoid)


def _corpus_joints(humanoid: Humanoid, points: np.ndarray, count: int) -> list[np.ndarray]:
    """Joint vectors of the corpus configurations nearest ``points`` after alignment."""
    qpos, poses = _corpus(humanoid)
    aligned = procrustes_align(poses, np.broadcast_to(points, poses.shape))
    err = np.linalg.norm(aligned - points, axis=2).mean(axis=1)
    order = np.argsort(err, kind="stable")[:count]
    return [qpos[i, humanoid.qpos_adr] for i in order]


@dataclass(frozen=True)
class _FreeShape:
    """A shape of the affine bundle adjustment, with the member data it explains."""

    shape: np.ndarray  # (14, 3) [member extents], the frame of the factorization
    cameras: tuple[np.ndarray, np.ndarray, np.ndarray]  # (N, 3, 3), (N,), (N, 2)
    rms: np.ndarray  # (N,) [member extents]
    weights: np.ndarray  # (N,) robust member weights
    swapped: np.ndarray  # (N,) bool, labels swapped back
    un: np.ndarray  # (N, 14, 2) the members, swaps applied
    mask: np.ndarray  # (N, 14)


@dataclass(frozen=True)
class _SkeletonFit:
    """The humanoid fitted to one free shape (or its depth reflection) and to the views."""

    cost: float  # robust data cost + priors, comparable across fits
    params: np.ndarray
    cameras: tuple[np.ndarray, np.ndarray, np.ndarray]
    weights: np.ndarray
    source: _FreeShape
    reflected: bool
    rms: np.ndarray  # (N,) member residuals under the fitted skeleton [member extents]
    prior_cost: float  # the priors' share of the cost

    def scored(self, prior: np.ndarray, sigma: float) -> _SkeletonFit:
        """This fit with its cost: member residuals in units of ``sigma``, truncated.

        The truncation is what makes the fits comparable: a fit that bends the
        skeleton to explain another posture's photo gains at most the cap of that
        one member, while it pays for the bending on every other.
        """
        ok = np.isfinite(self.rms) & (prior > 0)
        counts = 2.0 * self.source.mask.sum(axis=1)
        data = np.sum(
            prior[ok] * counts[ok] * np.minimum((self.rms[ok] / sigma) ** 2, _TRUNCATION**2)
        )
        return dataclasses.replace(self, cost=float(data + self.prior_cost))


def _free_shapes(
    un: np.ndarray, mask: np.ndarray, prior: np.ndarray, floor: float
) -> list[_FreeShape]:
    """Shapes that explain the members, from a robust, a plain and a flat start."""
    starts = [_consensus_start(un, mask, prior, floor), _factorization(un, mask, floor)]
    flat = np.nanmedian(np.where(mask[..., None], un, np.nan)[prior > 0], axis=0)
    starts.append(np.column_stack([np.nan_to_num(flat), np.zeros(NUM_KEYPOINTS)]))
    out: list[_FreeShape] = []
    for start in starts:
        if start is None:
            continue
        shape, cams, rms, w = _alternate(start, un, mask, prior, floor)
        fix = _fix_swaps(shape, un, mask, rms)
        un_s, mask_s = un.copy(), mask.copy()
        if fix.any():
            un_s[fix] = un[fix][:, MIRROR_PERMUTATION]
            mask_s[fix] = mask[fix][:, MIRROR_PERMUTATION]
            shape, cams, rms, w = _alternate(shape, un_s, mask_s, prior, floor)
        scale = float(np.ptp(shape[:, :2], axis=0).max()) or 1.0
        if any(
            procrustes_distance(shape, o.shape) < _SAME_SHAPE * scale and (fix == o.swapped).all()
            for o in out
        ):
            continue
        out.append(_FreeShape(shape, cams, rms, w, fix, un_s, mask_s))
    return out


def _screening_subset(un: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """Indices of at most _SCREEN usable members, spread over an order-free sort of them."""
    idx = np.flatnonzero(prior > 0)
    if len(idx) <= _SCREEN:
        return np.flatnonzero(prior >= 0)
    key = np.nan_to_num(un[idx].reshape(len(idx), -1)) @ np.linspace(1.0, 2.0, 2 * NUM_KEYPOINTS)
    order = idx[np.argsort(np.round(key, 9), kind="stable")]
    return np.sort(order[np.linspace(0, len(order) - 1, _SCREEN).round().astype(int)])


def _given_shape(
    shape: np.ndarray, un: np.ndarray, mask: np.ndarray, prior: np.ndarray, floor: float
) -> _FreeShape:
    """A 3D pose given as a start (a single-view lift), with the members' cameras for it."""
    rot, scale, trans, rms = fit_weak_cameras(shape, un, mask)
    fix = _fix_swaps(shape, un, mask, rms)
    un_s, mask_s = un.copy(), mask.copy()
    if fix.any():
        un_s[fix] = un[fix][:, MIRROR_PERMUTATION]
        mask_s[fix] = mask[fix][:, MIRROR_PERMUTATION]
        rot, scale, trans, rms = fit_weak_cameras(shape, un_s, mask_s)
    return _FreeShape(
        shape, (rot, scale, trans), rms, _robust_weights(rms, prior, floor), fix, un_s, mask_s
    )


def procrustes_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance between two (14, 3) shapes after aligning ``a`` onto ``b``."""
    return float(np.linalg.norm(procrustes_align(a, b) - b, axis=1).mean())


def _skeleton_fit(
    fitter: _HumanoidFit,
    free: _FreeShape,
    prior: np.ndarray,
    floor: float,
    reflect: bool,
) -> _SkeletonFit | None:
    """Fit the humanoid to a free shape in 3D, then to every member's 2D keypoints."""
    h = fitter.h
    up = _up_vector(free.cameras[0], free.weights)
    body, rot_body, origin = canonicalize(free.shape, up=up)
    span = float(np.ptp(body[:, 2])) or 1.0
    if reflect and np.ptp(body[:, 0]) < _FLAT_DEPTH * span:
        return None  # A flat shape is its own reflection.
    # Member extents -> metres: the humanoid's standing height sets the scale.
    metres = fitter.height / span
    refl = np.diag([-1.0 if reflect else 1.0, 1.0, 1.0])
    target = body @ refl * metres
    starts = [fitter.q0, *_corpus_joints(h, target, _CORPUS_STARTS)]
    starts = sorted((fitter.start(q, target) for q in starts), key=fitter.cost_3d(target))
    params = min((fitter.fit_3d(target, s) for s in starts[:2]), key=lambda f: f[1])[0]
    # The member cameras of the target: u = s R2 (rot_body^T refl target / metres + origin) + t.
    rot = np.einsum("nij,jk->nik", free.cameras[0], rot_body.T @ refl)
    rot[:, 2] = np.cross(rot[:, 0], rot[:, 1])
    scale = free.cameras[1] / metres
    trans = free.cameras[2] + free.cameras[1][:, None] * np.einsum(
        "nij,j->ni", free.cameras[0][:, :2], origin
    )
    # The data's gradient in a camera's elevation vanishes at 0 (the foreshortening
    # is even in it), where a flat shape's cameras start: tilt them off that point.
    tilt = np.radians(_START_TILT)
    cos, sin = np.cos(tilt), np.sin(tilt)
    tilt_x = np.array([[1.0, 0.0, 0.0], [0.0, cos, -sin], [0.0, sin, cos]])
    rot = np.einsum("ij,njk->nik", tilt_x, rot)
    params, cams, rms, weights, logdet = fitter.bundle_adjust(
        params, (rot, scale, trans), free.un, free.mask, prior, floor
    )
    fixed = float(np.sum(fitter.priors(params) ** 2))
    fixed += float(np.sum(_upright_prior(cams[0], np.sqrt(prior))[0] ** 2))
    fixed += float(np.sum(prior * logdet))
    return _SkeletonFit(np.inf, params, cams, weights, free, reflect, rms, fixed)


def _view_angles(rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and elevation [deg] of each camera seen from the body."""
    # The camera looks along its +z, R[2] in the body frame; it sits on the other side.
    where = -rot[:, 2]
    azimuth = np.degrees(np.arctan2(where[:, 1], where[:, 0]))
    elevation = np.degrees(np.arcsin(np.clip(where[:, 2], -1.0, 1.0)))
    return azimuth, elevation


def lift_views(
    poses_2d: npt.ArrayLike,
    *,
    weights: npt.ArrayLike | None = None,
    noise: float = 0.02,
    humanoid: Humanoid | None = None,
    camera: str | None = None,
    focal_length: float | None = None,
    image_size: tuple[int, int] | None = None,
    initial: npt.ArrayLike | None = None,
) -> Pose3D:
    """One 3D skeleton that explains every member photograph, each with its own camera.

    Args:
        poses_2d: (N, 14, 2) member poses, image y down, in normalized box units or
            [px]; NaN for missing keypoints; one handedness
            (:func:`~humanoid_pose.clustering.align_mirror_images`). Members with
            fewer than 8 visible keypoints are skipped.
        weights: (N,) prior weights of the members (default 1); 0 leaves one out.
        noise: Expected 2D noise of a member (std per coordinate) as a fraction of
            its 2D extent (about the body height); it scales the robust residual
            floor and how much the priors weigh.
        humanoid: The skeleton to fit (default our humanoid).
        camera: ``"weak-perspective"`` (default) or ``"perspective"``. The shape is
            always fitted with scaled orthographic views (a body seen from 2 m or
            more is close to one); with ``"perspective"`` the member cameras are
            then refined as pinhole cameras with ``focal_length`` [px] for the
            returned :class:`MemberViews`.
        focal_length: [px], for ``"perspective"``.
        image_size: (width, height) [px]: principal point at the centre and, without
            ``focal_length``, a typical phone lens; implies ``"perspective"``.
        initial: (14, 3) a 3D pose [m] to start from besides the views' own shapes,
            e.g. the single-view lift of the approximate pose; default: the
            single-view lift (:func:`~humanoid_pose.lifting.lift`) of the members'
            per-keypoint median.

    Returns:
        The :class:`Pose3D` in the body frame [m] (method ``"views"``), its camera the
        inlier member seen most frontally, ``candidates`` the pose and its depth
        reflection (which the skeleton fitted worse), ``members`` the per-member
        cameras, view angles, residuals, inlier and swapped-label flags.

    Raises:
        InvalidKeypointsError: Wrong shape, infinite values, fewer than 2 usable members.
        UnknownNameError: An unknown camera model.
    """
    if not (np.isfinite(noise) and 0.0 <= noise < 1.0):
        raise ValueError(f"noise must be a fraction of the body height in [0, 1). Got {noise!r}.")
    if image_size is not None:
        size = np.asarray(image_size, dtype=float)
        if size.shape != (2,) or not (size > 0).all():
            raise ValueError(f"image_size must be (width, height) > 0. Got {image_size!r}.")
        focal_length = focal_length or 0.8 * float(size.max())
        camera = camera or "perspective"
    camera = camera or ("perspective" if focal_length is not None else "weak-perspective")
    if camera not in CAMERA_MODELS:
        raise UnknownNameError("camera model", camera, CAMERA_MODELS)
    if camera == "perspective" and focal_length is None:
        raise ValueError("A perspective camera needs focal_length or image_size.")
    u, mask, usable, prior, extent, centre = _validate(poses_2d, weights)
    # The members are photos of different people, not measurements of one rigid
    # body: beyond a few dozen they add no evidence against the priors, only
    # averaging. Their weights are scaled so that they count as at most that many.
    prior = prior * min(1.0, _EFFECTIVE_MEMBERS / float(prior[usable].sum()))
    h = load_humanoid() if humanoid is None else humanoid
    # Each member in units of its own extent, centred: the shape is then in "body
    # heights" and every member counts alike, whatever its resolution.
    safe_extent = np.where(usable, extent, 1.0)
    un = (u - centre[:, None]) / safe_extent[:, None, None]
    un = np.where(mask[..., None], un, np.nan)
    floor = max(noise, _NOISE_FLOOR)

    with threadpool_limits(limits=1, user_api="blas"):
        fitter = _HumanoidFit(h, noise)
        if initial is None:
            # The single-view lift of the members' median: where the views cannot
            # tell depth (a nearly planar body), its priors start nearer the truth.
            median = np.nanmedian(np.where(mask[..., None], un, np.nan)[usable], axis=0)
            initial = lift(median, noise=noise, humanoid=h).keypoints
        initial = canonicalize(np.asarray(initial, dtype=float))[0]
        # Depth the views cannot tell (a nearly planar body, whose members each
        # pick the side they are seen from to explain their own small differences)
        # stays where the single-view lift's priors put it; depth the views do show
        # outweighs the bounded pull.
        anchor = fitter.start(fitter.q0, initial)
        anchor = fitter.fit_3d(initial * (fitter.height / np.ptp(initial[:, 2])), anchor)[0]
        fitter.anchor = anchor[fitter.s_q].copy()
        # Weighed by the noise: exact views need no pull, and would be bent by it.
        fitter.anchored = min(1.0, noise / _PRIOR_NOISE)
        # The starts are screened on a subset of the members (the priors weigh
        # them as much as all), then the winner is refined on every member.
        sub = _screening_subset(un, prior)
        prior_s = prior[sub] * (prior.sum() / prior[sub].sum())
        free = _free_shapes(un[sub], mask[sub], prior_s, floor)
        free.append(_given_shape(initial, un[sub], mask[sub], prior_s, floor))
        fits = [
            _skeleton_fit(fitter, cand, prior_s, floor, reflect)
            for cand in free
            for reflect in (False, True)
        ]
        results = [f for f in fits if f is not None]
        # One noise level for all: the typical residual of the best-fitting skeleton.
        sigma = max(min(float(np.nanmedian(r.rms[prior_s > 0])) for r in results), floor)
        results = sorted((r.scored(prior_s, sigma) for r in results), key=lambda r: r.cost)
        # Fits the views cannot tell apart (a shape and its depth reflection often
        # explain every member as well): the one nearer the single-view lift, whose
        # priors and flip search see the whole body, is taken.
        tie = results[0].cost + max(_TIE, _TIE_SHARE * abs(results[0].cost))
        near = [r for r in results if r.cost <= tie]
        chosen = min(near, key=lambda r: procrustes_distance(fitter.keypoints(r.params), initial))
        results = [chosen] + [r for r in results if r is not chosen]
        # The best fit that is another pose (most often the depth reflection).
        kp_chosen = fitter.keypoints(chosen.params)
        rival = next(
            (
                r
                for r in results[1:]
                if procrustes_distance(fitter.keypoints(r.params), kp_chosen) > _RIVAL_DISTANCE
            ),
            None,
        )
        n_terms = max(float(np.sum(prior_s * 2.0 * chosen.source.mask.sum(axis=1))), 1.0)
        scores = [float(np.sqrt(max(r.cost, 0.0) / n_terms)) for r in (chosen, rival) if r]
        params = chosen.params
        if len(sub) < len(un):
            everyone = _given_shape(fitter.keypoints(params), un, mask, prior, floor)
            cams = everyone.cameras
            params, cams, _, weights, _ = fitter.bundle_adjust(
                params, cams, everyone.un, everyone.mask, prior, floor
            )
            un, mask, swapped = everyone.un, everyone.mask, everyone.swapped
        else:
            un, mask, swapped = chosen.source.un, chosen.source.mask, chosen.source.swapped
            cams, weights = chosen.cameras, chosen.weights
        kp = fitter.keypoints(params)
        rot0 = cams[0]  # The bundle adjustment's: converged, where a fresh fit may not be.

    # Report the members against the skeleton that was chosen.
    r_fit, scale, trans, rms = fit_weak_cameras(kp, un, mask, iterations=10, initial_rotation=rot0)
    sigma = _robust_scale(rms, prior, floor)
    inlier = usable & np.isfinite(rms) & (rms <= _OUTLIER_RATIO * sigma)
    fit_w = np.where(inlier, weights, 0.0)
    canon, rot_c, origin_c = canonicalize(kp)
    rot = np.einsum("nij,kj->nik", r_fit, rot_c)  # body frame -> camera: R rot_c^T
    trans = trans + scale[:, None] * np.einsum("nij,j->ni", r_fit[:, :2], origin_c)
    azimuth, elevation = _view_angles(rot)
    cams_out: list[ProjectionCamera | None] = []
    for i in range(len(u)):
        if not usable[i]:
            cams_out.append(None)
            azimuth[i] = elevation[i] = rms[i] = np.nan
            continue
        # Back to the member's input units: u = extent * un + centre.
        s_in = scale[i] * extent[i]
        t_in = trans[i] * extent[i] + centre[i]
        focal = s_in * NOMINAL_DEPTH
        weak = ProjectionCamera(
            rot[i], np.array([*(t_in / s_in), NOMINAL_DEPTH]), focal, np.zeros(2)
        )
        if camera == "perspective":
            pp = np.zeros(2) if image_size is None else np.asarray(image_size, float) / 2.0
            cams_out.append(
                fit_camera(
                    canon,
                    u[i][MIRROR_PERMUTATION] if swapped[i] else u[i],
                    model="perspective",
                    focal_length=focal_length,
                    principal_point=pp,
                )
            )
        else:
            cams_out.append(weak)
    rms_in = rms * extent
    inlier = inlier & np.isfinite(rms)
    members = MemberViews(
        cameras=tuple(cams_out),
        azimuth=azimuth,
        elevation=elevation,
        residual=np.where(usable, rms_in, np.nan),
        residual_normalized=np.where(usable, rms, np.nan),
        inlier=inlier,
        swapped=swapped,
        weight=fit_w,
    )
    front = np.flatnonzero(inlier)
    main = int(front[np.argmin(np.abs(azimuth[front]))]) if len(front) else int(np.argmin(rms))
    reproj = float(np.sqrt(np.average(rms_in[inlier] ** 2))) if inlier.any() else float("nan")
    reproj_n = float(np.sqrt(np.average(rms[inlier] ** 2))) if inlier.any() else float("nan")
    candidates = []
    for r, score in zip((chosen, rival), scores):
        c_kp = canonicalize(fitter.keypoints(params if r is chosen else r.params))[0]
        cam = cams_out[main]
        if r is not chosen:  # The rival's own view of the same member photo.
            u_main = u[main][MIRROR_PERMUTATION] if swapped[main] else u[main]
            cam = fit_camera(
                c_kp,
                u_main,
                model=cam.model,
                focal_length=cam.focal_length,
                principal_point=cam.principal_point,
            )
        candidates.append(LiftCandidate(c_kp, cam, score, reproj, flip_signature(c_kp, cam)))
    logger.info(
        "lift_views: %d members, %d inliers, %d swapped labels fixed, reprojection %.4f",
        int(usable.sum()),
        int(inlier.sum()),
        int(swapped.sum()),
        reproj_n,
    )
    return Pose3D(
        keypoints=canon,
        camera=cams_out[main],
        reprojection_error=reproj,
        reprojection_error_normalized=reproj_n,
        method="views",
        candidates=tuple(candidates),
        flip_signature=flip_signature(canon, cams_out[main]),
        visible=mask[inlier].any(axis=0) if inlier.any() else mask.any(axis=0),
        score=candidates[0].score,
        members=members,
    )
