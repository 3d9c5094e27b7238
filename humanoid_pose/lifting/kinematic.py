"""Kinematic lifting: fit the humanoid's joint angles and a camera to a 2D pose.

The unknowns are the actuated joint angles, the whole-body lean (root roll and
pitch; yaw is the camera's), eight segment-length factors (:data:`SEGMENTS`,
left and right alike: the person is not the humanoid) and the camera
extrinsics. Bounded least squares (Levenberg-Marquardt with an analytic
Jacobian) minimises the reprojection residual of the keypoint sites plus a
prior: joint angles near the neutral stance (a heavy-tailed Cauchy density, so
a few joints may go far) and within their ranges (past them at a cost, up to a
margin: other bodies reach further), a small lean, proportions within the human
range, and the centre of mass above the feet (a balanced pose). The priors are
weighed against the expected 2D noise (``noise``): for exact 2D they only break
ties between poses that reproject equally well.

The segment factors are free within wide bounds under a weak prior, the head
keypoint's (whose place varies between conventions) weakest. A prior that holds
the proportions near the humanoid's makes the fit explain another person's
longer torso or nearer head keypoint by bending limbs and the head in depth
instead (a segment seen foreshortened may point at the camera), which costs
the joint prior less: that was the fit's failure on other bodies.

The fit starts from the neutral stance and from the nearest neighbours of the
2D pose among projected corpus views (:mod:`~humanoid_pose.lifting.initializer`),
a few steps each, the best few to the end; because a limb seen in 2D may point
towards or away from the camera, it is restarted with each limb of the best
solution reflected in depth about its root joint, while that finds a better
minimum. The distinct minima are the candidates, led by their posterior mean.

Use it through :func:`humanoid_pose.lifting.lift` with ``method="kinematic"``.

Over CONTRIBUTING.md's 300 lines because it is one least-squares problem: the
residuals, their analytic Jacobian, the bounded Levenberg-Marquardt solver and the
depth-flip search share one parameter layout, and split apart they would share
private state.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
from collections.abc import Callable

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from humanoid_pose.lifting.camera import NOMINAL_DEPTH, ProjectionCamera, fit_camera
from humanoid_pose.lifting.frames import TORSO_MASK, flip_signature, mirror_3d, recanonicalize
from humanoid_pose.lifting.initializer import nearest_starts, start_table
from humanoid_pose.lifting.results import LiftCandidate
from humanoid_pose.robot.humanoid import Humanoid
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.skeleton import KEYPOINT_INDEX, MIRROR_PERMUTATION, mirror

__all__ = [
    "SEGMENTS",
    "KinematicFit",
    "cross3",
    "left_jacobian",
    "lift_kinematic",
    "scale_segments",
    "scale_segments_batch",
    "segment_scale_jacobian",
    "segment_scale_map",
    "skew",
]

_JOINT_PRIOR = 0.01  # Weight of the joint prior (below) against normalized reprojection.
_JOINT_SIGMA = 0.3  # Scale of the Cauchy joint prior [rad].
_LEAN_PRIOR = 0.01  # Weight of the root lean / 45 deg.
_BALANCE_PRIOR = 0.015  # Weight of the CoM's horizontal offset from the feet / height.
_SCALE_PRIOR = 0.01  # Weight of a log segment factor / _SCALE_SIGMA.
_SCALE_SIGMA = np.log(1.2)  # Spread of a segment group's length factor (one sigma, log).
_HEAD_SIGMA = np.log(1.5)  # The same for the head keypoint: where it sits varies by convention.
_LOG_SCALE_BOUNDS = (np.log(0.55), np.log(1.6))  # Hard bounds of the segment factors (log).
_MAX_LEAN = np.radians(60.0)  # Bound of root roll and pitch [rad].
_MAX_NFEV = 40  # Steps of a local solve.
_LM_DAMPING = 1e-3  # Initial Levenberg-Marquardt damping (relative to the curvature).
_VIEW_PLANE_PER_NOISE = 2.0  # View-plane prior weight per unit of relative 2D noise.
_PLANE_GROUPS = ("upper_arms", "forearms", "thighs", "shins")  # The bones it holds.
_LIMIT_MARGIN = np.radians(45.0)  # Joints may pass their range by this, at a cost [rad].
_LIMIT_PRIOR = 0.003  # Weight of a joint's excursion past its range / 10 deg.
_ONE_SIDED = np.radians(10.0)  # A range starting within this of 0 is a hinge's stop (knee,
# elbow), which is kept hard.
_PRIOR_NOISE = 0.02  # The 2D noise (fraction of body height) the prior weights are set for.
_NOISE_FLOOR = 0.0006  # Noise assumed for "exact" 2D: rounding to pixels, 0.5 px on 800 px.
_NEIGHBOUR_STARTS = 12  # Starts from the nearest projected corpus configurations.
_SCREEN_STEPS = 10  # Steps every start gets before the best few are solved to the end.
_KEEP = 4  # Starts solved to the end.
_RETRY_REPROJECTION = 0.005  # Worse reprojection RMS (x extent) tries _RETRY_STARTS more.
_RETRY_STARTS = 12
_FLIP_POLISH = 3.0  # A flip is solved to the end when a few steps bring it this near the best.
_FLIP_ROUNDS = 3  # Rounds of depth-flip restarts from the best minimum so far.
_FLIP_REFIT_STEPS = 10  # Steps of the refit of a flipped limb's joint angles.
_MEAN_SHARPNESS = 3.0  # Inverse temperature of the posterior weights of the minima' mean.
_DUPLICATE = 0.01  # Starts closer than this to a found minimum [m, mean keypoint] are skipped.
_SOFTMIN_HEIGHT = 0.05  # Ankle-height scale of the support foot's weight [m].
_SYMMETRY_TOL = 1e-9  # Mirror statistics below this (x extent) count as zero.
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

_N = len(KEYPOINT_INDEX)
_LHIP, _RHIP = KEYPOINT_INDEX["left_hip"], KEYPOINT_INDEX["right_hip"]
_ANKLES = [KEYPOINT_INDEX["left_ankle"], KEYPOINT_INDEX["right_ankle"]]


def _scale_matrices() -> np.ndarray:
    """(S, 14, 15): row k of ``_BONE[s]`` picks keypoint k's bone vector if in group s.

    Column 14 is the mid-hip point.
    """
    bones = np.zeros((len(SEGMENTS), _N, _N + 1))
    for s, (_, pairs) in enumerate(SEGMENTS):
        for child, parent in pairs:
            c = KEYPOINT_INDEX[child]
            bones[s, c, c] = 1.0
            bones[s, c, _N if parent == "mid_hip" else KEYPOINT_INDEX[parent]] -= 1.0
    return bones


_BONE = _scale_matrices()
_EXTEND = np.vstack([np.eye(_N), np.zeros((1, _N))])  # keypoints -> [keypoints; mid_hip]
_EXTEND[_N, [_LHIP, _RHIP]] = 0.5


def _plane_bones(groups: tuple[str, ...]) -> np.ndarray:
    """(B, 14): the bone vectors of some segment groups as maps of the keypoints."""
    rows = [
        _BONE[s, KEYPOINT_INDEX[child]] @ _EXTEND
        for s, (name, pairs) in enumerate(SEGMENTS)
        if name in groups
        for child, _ in pairs
    ]
    return np.array(rows)


_PARENT = np.full(_N, -1)
for _, _pairs in SEGMENTS:
    for _child, _parent in _pairs:
        _PARENT[KEYPOINT_INDEX[_child]] = -1 if _parent == "mid_hip" else KEYPOINT_INDEX[_parent]


def _chain_matrices() -> np.ndarray:
    """(S, 14, 15): scaled keypoints = sum_s f_s * C[s] @ [keypoints; mid_hip] + mid_hip.

    C[s] sums, for each keypoint, the bone vectors of group s on its path from
    the mid-hip point (column 14).
    """
    chain = np.zeros_like(_BONE)
    for k in range(_N):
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
# The same as maps of the 14 keypoints alone: scaled = (_MID_ROWS + sum_s f_s _CHAIN14[s]) @ kp.
_CHAIN14 = np.einsum("skj,jl->skl", _CHAIN, _EXTEND)
_MID_ROWS = np.tile(_EXTEND[_N], (_N, 1))
_CHAIN14_FLAT = _CHAIN14.reshape(len(SEGMENTS), -1)


def scale_segments(keypoints: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """Scale each segment group of a skeleton, keeping every bone's direction.

    Args:
        keypoints: (14, 3) [m].
        factors: (8,) length factors, one per group of :data:`SEGMENTS`.

    Returns:
        (14, 3) the skeleton with the mid-hip point fixed.
    """
    # One (14, 14) map: a three-operand einsum costs 10x more on arrays this small,
    # and the views' fit scales skeletons tens of thousands of times a lift.
    return segment_scale_map(factors) @ keypoints


def segment_scale_map(factors: np.ndarray) -> np.ndarray:
    """(14, 14) linear map of the keypoints that :func:`scale_segments` applies.

    Args:
        factors: (8,) length factors of :data:`SEGMENTS`.
    """
    return _MID_ROWS + (np.asarray(factors, dtype=float) @ _CHAIN14_FLAT).reshape(_N, _N)


def segment_scale_jacobian(keypoints: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """(14, 3, 8) derivatives of ``scale_segments(keypoints, exp(log_factors))``
    in the log factors, at ``factors = exp(log_factors)``.

    Args:
        keypoints: (14, 3) unscaled keypoints [m].
        factors: (8,) length factors.
    """
    return (np.asarray(factors, dtype=float)[:, None, None] * (_CHAIN14 @ keypoints)).transpose(
        1, 2, 0
    )


def scale_segments_batch(keypoints: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """:func:`scale_segments` of many skeletons: (M, 14, 3) [m] and (M, 8) -> (M, 14, 3)."""
    # Two BLAS products, not einsum's loops: 3x faster on the start table's 96,000.
    maps = (factors @ _CHAIN14.reshape(len(_CHAIN14), -1)).reshape(len(factors), 14, 14)
    maps += _MID_ROWS
    return np.matmul(maps, keypoints)


def _lean_quat(roll: float, pitch: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a roll about x followed by a pitch about the fixed y."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    return np.array([cp * cr, cp * sr, sp * cr, -sp * sr])


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices of (..., 3) vectors."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis, broadcast (numpy's costs more on tiny arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _rotvec_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula (scipy's Rotation costs more than the whole residual)."""
    theta = float(np.linalg.norm(rotvec))
    k = skew(rotvec)
    if theta < 1e-8:
        return np.eye(3) + k
    return np.eye(3) + np.sin(theta) / theta * k + (1.0 - np.cos(theta)) / theta**2 * (k @ k)


def left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian: d(R(v) p)/dv = -[R(v) p]x J_l(v).

    By hand, like :func:`_rotvec_matrix`: it is on the hot path of the analytic
    Jacobian, called per member and per iteration, where ``mink.SO3(...).ljac()``
    builds objects that cost more than this closed form.
    """
    theta = float(np.linalg.norm(rotvec))
    k = skew(rotvec)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * k
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * k
        + (theta - np.sin(theta)) / theta**3 * (k @ k)
    )


def _bounded_lm(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    max_iter: int,
) -> np.ndarray:
    """Levenberg-Marquardt within bounds: damped Gauss-Newton steps, projected.

    Parameters at a bound whose gradient pushes them out are held there; the
    others take the step of ``(J^T J + lambda D) dx = -J^T r``, clipped to the
    bounds, with ``D`` the geometric mean of ``diag(J^T J)`` and its largest
    entry, and ``lambda`` updated from the ratio of actual to predicted gain
    (Nielsen's rule). scipy's trust region reflective solver reaches about the
    same cost in as many iterations but takes an SVD of the Jacobian in each,
    which costs more than this problem's residuals and Jacobian together.

    Args:
        fun: Residuals (m,) of parameters (n,).
        jac: Their Jacobian (m, n).
        x0: Start (n,).
        lo: Lower bounds (n,); -inf for none.
        hi: Upper bounds (n,); +inf for none.
        max_iter: Number of steps tried.

    Returns:
        The parameters (n,), within the bounds.
    """
    x = np.clip(x0, lo, hi)
    r = fun(x)
    cost = float(r @ r)
    j = jac(x)
    damping, growth = _LM_DAMPING, 2.0
    for _ in range(max_iter):
        g = j.T @ r
        held = ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0))
        if held.all():  # Every parameter pinned at a bound: a minimum.
            break
        # Most steps hold nothing: no gather of the free columns then.
        any_held = bool(held.any())
        free = np.flatnonzero(~held) if any_held else slice(None)
        jf = j[:, free] if any_held else j
        h = jf.T @ jf
        d = np.maximum(np.diagonal(h), 1e-300)
        d = np.sqrt(d * d.max())
        damped = h.copy()
        damped.flat[:: len(d) + 1] += damping * d
        try:
            step = -np.linalg.solve(damped, g[free])
        except np.linalg.LinAlgError:
            damping *= growth
            growth *= 2.0
            continue
        x_new = x.copy()
        x_new[free] += step
        np.clip(x_new, lo, hi, out=x_new)
        dx = x_new[free] - x[free]
        predicted = -(2.0 * g[free] @ dx + dx @ h @ dx)
        r_new = fun(x_new)
        cost_new = float(r_new @ r_new)
        if cost_new < cost and predicted > 0:
            rho = (cost - cost_new) / predicted
            x, r, cost = x_new, r_new, cost_new
            j = jac(x)
            damping *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            growth = 2.0
        else:
            damping *= growth
            growth *= 2.0
        if damping > 1e12:
            break
    return x


class _State:
    """Everything one parameter vector's residuals and Jacobian share."""

    __slots__ = (
        "kp",
        "com",
        "axis",
        "anchor",
        "sub_com",
        "factors",
        "scale_map",
        "kps",
        "rot",
        "trans",
        "pc",
        "support_w",
        "support",
    )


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
        self.noise = noise
        self.view_plane_weight = _VIEW_PLANE_PER_NOISE * noise
        # The reprojection term is in units of the 2D noise, so the priors count
        # for less the more exact the 2D is: at zero noise they only break ties.
        self.prior_gain = max(noise, _NOISE_FLOOR) / _PRIOR_NOISE

        self.h = humanoid
        m = humanoid.model
        self._data = mujoco.MjData(m)
        self._root_body = m.body(humanoid.root_body).id
        self.u = pose_2d
        self.vis = visible
        self.model = model
        self.pp = principal_point
        self.extent = extent
        # Weak perspective from unit-less input: fix a nominal focal length so the
        # depth parameter sets the scale.
        self.focal = float(focal_length) if focal_length is not None else extent * NOMINAL_DEPTH
        nj = len(humanoid.joint_names)
        ns = len(SEGMENTS)
        self.nj = nj
        self.s_q = slice(0, nj)
        self.s_lean = slice(nj, nj + 2)
        self.s_scale = slice(nj + 2, nj + 2 + ns)
        self.s_cam = slice(nj + 2 + ns, nj + 8 + ns)
        self.size = nj + 8 + ns
        lo, hi = humanoid.joint_ranges[:, 0], humanoid.joint_ranges[:, 1]
        self.q_lo, self.q_hi = lo, hi
        neutral = humanoid.neutral_qpos()
        self.base = neutral.copy()
        self.base[humanoid.root_qpos_adr : humanoid.root_qpos_adr + 3] = 0.0
        self.q0 = np.clip(humanoid.joint_vector(neutral), lo, hi)
        self.height = float(np.ptp(humanoid.keypoint_positions(neutral)[:, 2]))
        # Another body's joints reach further than the humanoid's: the bounds are
        # widened, a prior charges the excursion (not a hinge's stop, a strong cue).
        self.lim_lo, self.lim_hi = lo, hi
        hinge_stop = np.abs(lo) < _ONE_SIDED
        lo = np.where(hinge_stop, lo, lo - _LIMIT_MARGIN)
        hi = hi + _LIMIT_MARGIN
        self.q_lo, self.q_hi = lo, hi
        self.lo = np.concatenate(
            [lo, [-_MAX_LEAN] * 2, [_LOG_SCALE_BOUNDS[0]] * ns, [-np.inf] * 5, [np.log(0.3)]]
        )
        self.hi = np.concatenate(
            [hi, [_MAX_LEAN] * 2, [_LOG_SCALE_BOUNDS[1]] * ns, [np.inf] * 5, [np.log(100.0)]]
        )
        # Which joints move which keypoint sites (a joint moves its body's subtree).
        site_body = m.site_bodyid[humanoid.keypoint_site_ids]
        self._joint_body = m.jnt_bodyid[humanoid.joint_ids]
        moves = np.zeros((_N, nj), dtype=bool)
        for k, body in enumerate(site_body):
            while body > 0:
                moves[k] |= self._joint_body == body
                body = m.body_parentid[body]
        # (14, 1, nj + 2): the lean moves every site.
        self._moves = np.hstack([moves, np.ones((_N, 2), dtype=bool)])[:, None, :]
        self._mass_share = (
            m.body_subtreemass[self._joint_body] / m.body_subtreemass[self._root_body]
        )[:, None]
        rows = 2 * int(visible.sum())
        sigma = [_HEAD_SIGMA if name == "head" else _SCALE_SIGMA for name, _ in SEGMENTS]
        self._scale_weight = _SCALE_PRIOR / np.array(sigma)
        self._plane = _plane_bones(_PLANE_GROUPS)
        n_plane = len(self._plane) if self.view_plane_weight > 0 else 0
        self._n_prior = nj + 2 + ns + 2 + nj + n_plane
        self.n_residuals = rows + self._n_prior
        # The prior's constant derivatives: lean and segment factors.
        self._prior_template = np.zeros((self._n_prior, self.size))
        lean_scale = np.arange(nj, nj + 2 + ns)
        self._prior_template[lean_scale, lean_scale] = np.concatenate(
            [np.full(2, _LEAN_PRIOR / np.radians(45.0)), self._scale_weight]
        )
        # The whole Jacobian's template: reprojection rows first, then the priors
        # weighed by their gain (constant per fit).
        self._jacobian_template = np.vstack(
            [np.zeros((rows, self.size)), self.prior_gain * self._prior_template]
        )
        self._cache_key: bytes | None = None
        self._cache = _State()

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

    def _state(self, params: np.ndarray) -> _State:
        key = params.tobytes()
        st = self._cache
        if key == self._cache_key:
            return st
        d, h = self._data, self.h
        d.qpos[:] = self.qpos(params)
        # One kinematics pass for keypoints, joint axes and CoMs.
        mujoco.mj_kinematics(h.model, d)
        mujoco.mj_comPos(h.model, d)
        st.kp = d.site_xpos[h.keypoint_site_ids].copy()
        st.com = d.subtree_com[self._root_body].copy()
        st.axis = d.xaxis[h.joint_ids].copy()
        st.anchor = d.xanchor[h.joint_ids].copy()
        st.sub_com = d.subtree_com[self._joint_body].copy()
        st.factors = np.exp(params[self.s_scale])
        st.scale_map = _MID_ROWS + (st.factors @ _CHAIN14_FLAT).reshape(_N, _N)
        st.kps = st.scale_map @ st.kp
        c = params[self.s_cam]
        st.rot = _rotvec_matrix(c[:3])
        st.trans = np.array([c[3], c[4], np.exp(c[5])])
        st.pc = st.kps @ st.rot.T + st.trans
        st.support_w, st.support = self._support(st.kps)
        self._cache_key = key
        return st

    def keypoints(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scaled keypoints (14, 3) [m] and the model's CoM (3,) of a parameter vector."""
        st = self._state(params)
        return st.kps.copy(), st.com.copy()

    def _support(self, kps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # The lower foot carries the weight; both when they are level (softmin).
        ankles = kps[_ANKLES]
        w = np.exp(-(ankles[:, 2] - ankles[:, 2].min()) / _SOFTMIN_HEIGHT)
        w /= w.sum()
        return w, w @ ankles[:, :2]

    def residuals(self, params: np.ndarray) -> np.ndarray:
        st = self._state(params)
        pc = st.pc[self.vis]
        depth = np.maximum(pc[:, 2:3], 1e-3) if self.model == "perspective" else st.trans[2]
        reproj = (self.focal * pc[:, :2] / depth + self.pp - self.u[self.vis]) / self.extent
        # Cauchy, not Gaussian: most joints of a posture rest near neutral while a
        # few go far (an arm raised, a knee bent), and a Gaussian would rather bend
        # every joint a little, which in depth-ambiguous views picks the wrong flip.
        z = (params[self.s_q] - self.q0) / _JOINT_SIGMA
        prior_q = _JOINT_PRIOR * np.sign(z) * np.sqrt(np.log1p(z**2))
        lean = _LEAN_PRIOR * params[self.s_lean] / np.radians(45.0)
        scale = self._scale_weight * params[self.s_scale]
        balance = _BALANCE_PRIOR * (st.com[:2] - st.support) / self.height
        q = params[self.s_q]
        excess = np.maximum(q - self.lim_hi, 0.0) + np.minimum(q - self.lim_lo, 0.0)
        limits = _LIMIT_PRIOR * excess / np.radians(10.0)
        parts = [prior_q, lean, scale, balance, limits]
        if self.view_plane_weight > 0:
            # Noisy 2D: a limb's depth comes from its foreshortening, which is
            # ill-conditioned near the image plane, so noise would turn into depth.
            bones = self._plane @ st.pc
            length = np.maximum(np.linalg.norm(bones, axis=1), 1e-6)
            parts.append(self.view_plane_weight * bones[:, 2] / length)
        return np.concatenate([reproj.ravel(), self.prior_gain * np.concatenate(parts)])

    def _point_jacobians(
        self, params: np.ndarray, camera_frame: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Derivatives of the scaled sites, (14, 3, n_body) body frame, and with
        ``camera_frame`` of the camera-frame points, (14, 3, size)."""
        st = self._state(params)
        nj, ns, size = self.nj, len(SEGMENTS), self.size
        n_body = nj + 2 + ns  # Columns that move the body (not the camera).
        # Derivatives of the unscaled sites, (14, 3, nj + 2): a hinge moves the
        # sites below it about its axis; the lean turns the whole body about the
        # root at the origin (pitch about y, roll about the pitched x).
        pitch = params[nj + 1]
        axes = np.vstack([st.axis, [[np.cos(pitch), 0.0, -np.sin(pitch)], [0.0, 1.0, 0.0]]])
        arms = st.kp[:, None] - np.vstack([st.anchor, np.zeros((2, 3))])[None]  # (14, nj+2, 3)
        d_kp = cross3(axes[None], arms).transpose(0, 2, 1) * self._moves
        # Scaled sites, (14, 3, n_body): the scaling is linear in the sites and in
        # each factor.
        d_kps = np.empty((_N, 3, n_body))
        d_kps[:, :, : nj + 2] = (st.scale_map @ d_kp.reshape(_N, -1)).reshape(_N, 3, nj + 2)
        d_kps[:, :, nj + 2 :] = (st.factors[:, None, None] * (_CHAIN14 @ st.kp)).transpose(1, 2, 0)
        if not camera_frame:
            return d_kps, None
        # Camera-frame points, (14, 3, size).
        d_pc = np.zeros((_N, 3, size))
        d_pc[:, :, :n_body] = st.rot @ d_kps
        c = params[self.s_cam]
        d_pc[:, :, n_body : n_body + 3] = -skew(st.pc - st.trans) @ left_jacobian(c[:3])
        d_pc[:, 0, n_body + 3] = 1.0
        d_pc[:, 1, n_body + 4] = 1.0
        d_pc[:, 2, n_body + 5] = st.trans[2]
        return d_kps, d_pc

    def jacobian(self, params: np.ndarray) -> np.ndarray:
        """Analytic Jacobian of :meth:`residuals`, (n_residuals, size)."""
        st = self._state(params)
        nj, ns, size = self.nj, len(SEGMENTS), self.size
        n_body = nj + 2 + ns
        plane = self.view_plane_weight > 0
        d_kps, d_pc = self._point_jacobians(params, camera_frame=plane)
        pc = st.pc[self.vis]
        # Per visible point, the 2x3 derivative of its image position [input
        # units / extent] by its camera-frame position; the chain rule then runs
        # through (2, 3) products instead of the (3, size) camera-frame derivatives.
        n_vis = len(pc)
        proj = np.zeros((n_vis, 2, 3))
        if self.model == "perspective":
            z = np.maximum(pc[:, 2], 1e-3)
            per_metre = self.focal / (z * self.extent)  # Image units per lateral metre.
            proj[:, 0, 0] = proj[:, 1, 1] = per_metre
            proj[:, :, 2] = -(per_metre / z)[:, None] * pc[:, :2]
        else:
            proj[:, 0, 0] = proj[:, 1, 1] = self.focal / (st.trans[2] * self.extent)
        out = self._jacobian_template.copy()
        reproj = out[: 2 * n_vis].reshape(n_vis, 2, size)  # A view: filled in place.
        reproj[:, :, :n_body] = (proj @ st.rot) @ d_kps[self.vis]
        c = params[self.s_cam]
        d_rot = -skew(pc - st.trans) @ left_jacobian(c[:3])  # (n_vis, 3, 3)
        reproj[:, :, n_body : n_body + 3] = proj @ d_rot
        reproj[:, :, n_body + 3] = proj[:, :, 0]
        reproj[:, :, n_body + 4] = proj[:, :, 1]
        if self.model == "perspective":
            reproj[:, :, n_body + 5] = proj[:, :, 2] * st.trans[2]
        else:  # The depth only scales the image.
            reproj[:, :, n_body + 5] = -self.focal * pc[:, :2] / (st.trans[2] * self.extent)

        gain = self.prior_gain
        prior = out[2 * n_vis :]  # Its constant entries are in the template already.
        z = (params[self.s_q] - self.q0) / _JOINT_SIGMA
        az = np.abs(z)
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.where(az < 1e-6, 1.0, az / ((1.0 + z**2) * np.sqrt(np.log1p(z**2))))
        diag = np.arange(nj)
        prior[diag, diag] = (gain * _JOINT_PRIOR / _JOINT_SIGMA) * slope
        w, support = st.support_w, st.support
        d_ankles = d_kps[_ANKLES]  # (2, 3, n_body)
        d_support = np.tensordot(w, d_ankles[:, :2], axes=1) - (
            ((w / _SOFTMIN_HEIGHT)[:, None] * (st.kps[_ANKLES, :2] - support)).T @ d_ankles[:, 2]
        )
        d_com = np.empty((n_body, 3))
        d_com[:nj] = self._mass_share * cross3(st.axis, st.sub_com - st.anchor)
        pitch = params[nj + 1]
        lean_axes = np.array([[np.cos(pitch), 0.0, -np.sin(pitch)], [0.0, 1.0, 0.0]])
        d_com[nj : nj + 2] = cross3(lean_axes, st.com[None])
        d_com[nj + 2 :] = 0.0
        row = nj + 2 + ns
        prior[row : row + 2, :n_body] = (gain * _BALANCE_PRIOR / self.height) * (
            d_com[:, :2].T - d_support
        )
        row += 2
        q = params[self.s_q]
        outside = (q > self.lim_hi) | (q < self.lim_lo)
        prior[row + diag, diag] = outside * (gain * _LIMIT_PRIOR / np.radians(10.0))
        row += nj
        if self.view_plane_weight > 0:
            bones = self._plane @ st.pc
            length = np.maximum(np.linalg.norm(bones, axis=1), 1e-6)[:, None]
            d_bones = (self._plane @ d_pc.reshape(_N, -1)).reshape(len(bones), 3, size)
            d_length = np.einsum("lc,lcp->lp", bones, d_bones) / length
            prior[row:] = (gain * self.view_plane_weight) * (
                d_bones[:, 2] / length - bones[:, 2:3] * d_length / length**2
            )
        return out

    def split(self, params: np.ndarray) -> tuple[float, float]:
        """(reprojection RMS [input units], prior RMS) of a solution."""
        r = self.residuals(params)
        n = 2 * int(self.vis.sum())
        reproj = r[:n].reshape(-1, 2) * self.extent
        return float(np.sqrt(np.mean(np.sum(reproj**2, axis=1)))), float(
            np.sqrt(np.mean(r[n:] ** 2))
        )

    def cost(self, params: np.ndarray) -> float:
        """The objective, half the sum of squared residuals."""
        return 0.5 * float(np.sum(self.residuals(params) ** 2))

    # ------------------------------------------------------------- solving
    def initial(self) -> np.ndarray:
        """The neutral stance with the camera fitted to its torso."""
        params = np.zeros(self.size)
        params[self.s_q] = self.q0
        return self.with_camera(params, TORSO_MASK)

    def with_camera(
        self,
        params: np.ndarray,
        mask: np.ndarray | None = None,
        rotation: np.ndarray | None = None,
    ) -> np.ndarray:
        """``params`` with the weak-perspective camera that best fits its keypoints.

        Args:
            params: Parameters whose camera part is replaced.
            mask: (14,) keypoints to fit (default: the visible ones).
            rotation: A rotation body -> camera to start from (a few refining steps
                instead of a full fit).
        """
        kp = self.keypoints(params)[0]
        sel = self.vis if mask is None else mask & self.vis
        if sel.sum() < 4:
            sel = self.vis
        initial = None
        if rotation is not None:
            initial = ProjectionCamera(rotation, np.array([0.0, 0.0, 1.0]), self.focal, self.pp)
        cam = fit_camera(
            kp[sel],
            self.u[sel],
            model="weak-perspective",
            focal_length=self.focal,
            principal_point=self.pp,
            initial=initial,
        )
        out = params.copy()
        t = cam.translation
        out[self.s_cam] = np.concatenate(
            [Rotation.from_matrix(cam.rotation).as_rotvec(), t[:2], [np.log(max(t[2], 0.31))]]
        )
        return np.clip(out, self.lo + 1e-9, self.hi - 1e-9)

    def start_from(
        self,
        joints: np.ndarray,
        lean: np.ndarray,
        log_factors: np.ndarray,
        rotation: np.ndarray | None = None,
    ) -> np.ndarray:
        """Parameters of a configuration, with the camera fitted to it.

        Args:
            joints: (J,) joint angles [rad].
            lean: (2,) root roll and pitch [rad].
            log_factors: (8,) log segment factors.
            rotation: (3, 3) the view's rotation body -> camera, if known.
        """
        params = np.zeros(self.size)
        params[self.s_q] = np.clip(joints, self.q_lo, self.q_hi)
        params[self.s_lean] = np.clip(lean, -_MAX_LEAN, _MAX_LEAN)
        params[self.s_scale] = np.clip(log_factors, *_LOG_SCALE_BOUNDS)
        return self.with_camera(params, rotation=rotation)

    def solve(self, start: np.ndarray, max_nfev: int = _MAX_NFEV) -> np.ndarray:
        """A local minimum of the objective from ``start`` (``max_nfev`` steps at most)."""
        return _bounded_lm(self.residuals, self.jacobian, start, self.lo, self.hi, max_nfev)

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

        def full(qf: np.ndarray) -> np.ndarray:
            p = params.copy()
            p[q_idx] = qf
            return p

        def resid(qf: np.ndarray) -> np.ndarray:
            return (self.keypoints(full(qf))[0][idx] - target[idx]).ravel()

        def jac(qf: np.ndarray) -> np.ndarray:
            st = self._state(full(qf))
            arms = st.kp[:, None] - st.anchor[None, q_idx]
            d_kp = cross3(st.axis[None, q_idx], arms) * self._moves[:, 0, q_idx][:, :, None]
            d_kps = np.einsum("kl,ljc->kjc", st.scale_map[idx], d_kp)
            return d_kps.transpose(0, 2, 1).reshape(-1, len(q_idx))

        x = _bounded_lm(
            resid, jac, params[q_idx], self.q_lo[free], self.q_hi[free], _FLIP_REFIT_STEPS
        )
        return full(x)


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
    # search is path dependent, so it runs on the 2D centred on its box and of
    # unit extent, and the cameras are mapped back; that makes the invariance exact.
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
    extent_n = extent / unit
    # A mirrored input must give exactly the mirrored pose, and the search is path
    # dependent: it runs on whichever of the input and its mirror image a
    # mirror-antisymmetric statistic calls positive, so both inputs run the same
    # search. A pose that no statistic tells from its mirror image runs both.
    side = _mirror_side(u_n, visible, float(pp_n[0]))
    mirrored_2d = mirror(u_n, axis_x=float(pp_n[0]))
    mirrored_vis = visible[MIRROR_PERMUTATION]
    # The solver's many tiny SVDs run 2-5x slower when BLAS spreads them over threads.
    with threadpool_limits(limits=1, user_api="blas"):
        pooled: list[LiftCandidate] = []
        if side >= 0:
            fit = KinematicFit(h, u_n, visible, model, focal_n, pp_n, extent_n, noise)
            pooled += _lift_kinematic(fit, flips)
        if side <= 0:
            fit = KinematicFit(h, mirrored_2d, mirrored_vis, model, focal_n, pp_n, extent_n, noise)
            pooled += [_mirrored_candidate(c) for c in _lift_kinematic(fit, flips)]
    if model != "weak-perspective":
        return pooled
    return [_rescaled_candidate(c, centre, unit, pp) for c in pooled]


def _mirror_side(u: np.ndarray, visible: np.ndarray, axis_x: float) -> int:
    """+1 or -1, negated by mirroring the 2D pose about ``axis_x``; 0 when undecided.

    Sums over the visible keypoints of functions odd in ``x - axis_x`` (sums do
    not depend on which keypoint is which, so the left/right swap of a mirror
    does not change them, while the reflection negates them).
    """
    x = u[visible, 0] - axis_x
    y = u[visible, 1] - u[visible, 1].mean()
    scale = max(float(np.abs(x).max()), 1e-12)
    x, y = x / scale, y / scale
    for stat in (x, x * y, x**3, x * y**2, x**3 * y):
        value = float(np.sum(stat))
        if abs(value) > _SYMMETRY_TOL * len(x):
            return 1 if value > 0 else -1
    return 0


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
    visible = fit.vis
    table = start_table(fit.h, scale_segments_batch, len(SEGMENTS))
    neighbours = nearest_starts(table, fit.u, visible, _NEIGHBOUR_STARTS + _RETRY_STARTS)
    solutions: list[np.ndarray] = []
    found: list[np.ndarray] = []
    costs: list[float] = []

    def keep(params: np.ndarray) -> None:
        solutions.append(params)
        found.append(fit.keypoints(params)[0])
        costs.append(fit.cost(params))

    def search(starts: list[np.ndarray]) -> None:
        # A few steps from every start, then the most promising to convergence.
        screened = [fit.solve(p, _SCREEN_STEPS) for p in starts]
        order = np.argsort([fit.cost(p) for p in screened], kind="stable")
        for i in order[:_KEEP]:
            keep(fit.solve(screened[i], _MAX_NFEV - _SCREEN_STEPS))

    first = [fit.initial()] + [fit.start_from(*n) for n in neighbours[:_NEIGHBOUR_STARTS]]
    search(first)
    reproj = fit.split(solutions[int(np.argmin(costs))])[0] / fit.extent
    if reproj > _RETRY_REPROJECTION and len(neighbours) > _NEIGHBOUR_STARTS:
        # The nearest views did not explain the 2D: the next ones, more of them kept.
        search([fit.start_from(*n) for n in neighbours[_NEIGHBOUR_STARTS:]])
    if flips:
        # Iterated local search over the depth flips: flip each limb of the best
        # minimum, keep the best, and go on while that improves. A flip is
        # polished only when a few steps bring it near the best cost.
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
                trial = fit.solve(start, _SCREEN_STEPS)
                if fit.cost(trial) < _FLIP_POLISH * costs[best]:
                    trial = fit.solve(trial, _MAX_NFEV - _SCREEN_STEPS)
                keep(trial)
            if int(np.argmin(costs)) == best:
                break
    return _candidates(fit, solutions, found, costs)


def _candidates(
    fit: KinematicFit, solutions: list[np.ndarray], found: list[np.ndarray], costs: list[float]
) -> list[LiftCandidate]:
    """The distinct minima as candidates, their posterior mean first.

    With free proportions a 2D pose has many exact 3D explanations (a limb
    towards or away from the camera, longer or shorter), and the objective only
    ranks them by the priors. Their mean weighted by posterior probability,
    ``exp(-k objective / sigma^2)`` with ``sigma`` the 2D noise the priors were
    weighed for (``k`` sharpens the weights: the priors are rough), is the
    estimate of least expected squared error over them: it follows a clear
    winner, and keeps an undecided limb near the image plane rather than betting
    on one of its depths. It has the best minimum's camera and score.
    """
    order = np.argsort(costs, kind="stable")
    distinct: list[int] = []
    for i in order:
        if all(np.linalg.norm(found[i] - found[k], axis=1).mean() >= _DUPLICATE for k in distinct):
            distinct.append(int(i))
    out = []
    normalized = []
    for i in distinct:
        params, kp = solutions[i], found[i]
        pose, cam = recanonicalize(kp, fit.camera(params))
        reproj, prior = fit.split(params)
        # Normalized reprojection RMS plus prior RMS, the scale of the candidate
        # margin of rank_candidates.
        score = reproj / fit.extent + prior
        out.append(LiftCandidate(pose, cam, score, reproj, flip_signature(pose, cam)))
        # Camera-frame points over the depth: the same 2D, whatever each one's scale.
        points = cam.to_camera(pose) / cam.translation[2]
        normalized.append(points - 0.5 * (points[_LHIP] + points[_RHIP]))
    sigma2 = max(fit.noise, _NOISE_FLOOR) ** 2
    log_weight = -_MEAN_SHARPNESS * (np.asarray(costs)[distinct] - costs[distinct[0]]) / sigma2
    weight = np.exp(log_weight)
    weight /= weight.sum()
    best = out[0]
    cam = best.camera
    points = cam.to_camera(best.keypoints) / cam.translation[2]
    mid = 0.5 * (points[_LHIP] + points[_RHIP])
    mean = (np.einsum("i,ikd->kd", weight, np.asarray(normalized)) + mid) * cam.translation[2]
    pose, cam = recanonicalize((mean - cam.translation) @ cam.rotation, cam)
    offset = cam.project(pose[fit.vis]) - fit.u[fit.vis]
    error = float(np.sqrt(np.mean(np.sum(offset**2, axis=1))))
    mean_cand = LiftCandidate(pose, cam, best.score, error, flip_signature(pose, cam))
    return [mean_cand, *out]
