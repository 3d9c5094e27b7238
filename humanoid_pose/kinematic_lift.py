"""Kinematic lifting: fit the humanoid's joint angles and a camera to a 2D pose.

The unknowns are the actuated joint angles (bounded by the joint ranges), the
whole-body lean (root roll and pitch; yaw is the camera's) and the camera
extrinsics. Bounded least squares (``scipy.optimize.least_squares``, trust
region reflective) minimises the reprojection residual of the keypoint sites
plus a prior: joint angles near the neutral stance, a small lean, and the
centre of mass above the feet (a balanced pose). Because a limb seen in 2D may
point towards or away from the camera, the fit is restarted with each limb of
the first solution reflected in depth about its root joint, and the minima are
ranked by their objective.

Use it through :func:`humanoid_pose.lifting.lift` with ``method="kinematic"``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np
from scipy import optimize
from scipy.spatial.transform import Rotation

from humanoid_pose.skeleton import KEYPOINT_INDEX

if TYPE_CHECKING:
    from humanoid_pose.lifting import Camera, LiftCandidate
    from humanoid_pose.model import Humanoid

__all__ = ["KinematicFit", "lift_kinematic"]

_JOINT_PRIOR = 0.01  # Weight of (q - neutral) / joint range against normalized reprojection.
_LEAN_PRIOR = 0.01  # Weight of the root lean / 45 deg.
_BALANCE_PRIOR = 0.015  # Weight of the CoM's horizontal offset from the feet / height.
_MAX_LEAN = np.radians(60.0)  # Bound of root roll and pitch [rad].
_MAX_NFEV = 60  # Cap of residual evaluations per least-squares iteration budget (x n params).
_CORPUS_STARTS = 3  # Restarts from the best-matching corpus configurations.
_TORSO = ("head", "neck", "left_shoulder", "right_shoulder", "left_hip", "right_hip")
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


class KinematicFit:
    """The least-squares problem of one 2D pose and one humanoid.

    Parameter vector: ``[q (J) | roll, pitch | camera rotvec (3) | tx, ty, log tz]``
    with the camera translation in [m] (for weak perspective ``tz`` sets the
    scale ``focal_length / tz``).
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
    ) -> None:
        from humanoid_pose.lifting import _NOMINAL_DEPTH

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
        self.focal = float(focal_length) if focal_length is not None else extent * _NOMINAL_DEPTH
        self.nj = len(humanoid.joint_names)
        lo, hi = humanoid.joint_ranges[:, 0], humanoid.joint_ranges[:, 1]
        self.q_lo, self.q_hi = lo, hi
        neutral = humanoid.neutral_qpos()
        self.base = neutral.copy()
        self.base[humanoid.root_qpos_adr : humanoid.root_qpos_adr + 3] = 0.0
        self.q0 = np.clip(humanoid.joint_vector(neutral), lo, hi)
        self.q_width = np.maximum(hi - lo, 1e-3)
        self.height = float(np.ptp(humanoid.keypoint_positions(neutral)[:, 2]))
        self.lo = np.concatenate([lo, [-_MAX_LEAN] * 2, [-np.inf] * 5, [np.log(0.3)]])
        self.hi = np.concatenate([hi, [_MAX_LEAN] * 2, [np.inf] * 5, [np.log(100.0)]])

    # ------------------------------------------------------------- pieces
    def qpos(self, params: np.ndarray) -> np.ndarray:
        q = self.base.copy()
        adr = self.h.root_qpos_adr
        roll, pitch = params[self.nj : self.nj + 2]
        q[adr + 3 : adr + 7] = Rotation.from_euler("xy", [roll, pitch]).as_quat(scalar_first=True)
        q[self.h.qpos_adr] = params[: self.nj]
        return q

    def camera(self, params: np.ndarray) -> Camera:
        from humanoid_pose.lifting import Camera

        c = params[self.nj + 2 :]
        return Camera(
            Rotation.from_rotvec(c[:3]).as_matrix(),
            np.array([c[3], c[4], np.exp(c[5])]),
            self.focal,
            self.pp,
            self.model,
        )

    def _project(self, points: np.ndarray, params: np.ndarray) -> np.ndarray:
        c = params[self.nj + 2 :]
        rot = Rotation.from_rotvec(c[:3]).as_matrix()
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

    def residuals(self, params: np.ndarray) -> np.ndarray:
        qpos = self.qpos(params)
        kp, com = self._forward(qpos)
        reproj = (self._project(kp[self.vis], params) - self.u[self.vis]) / self.extent
        prior_q = _JOINT_PRIOR * (params[: self.nj] - self.q0) / self.q_width
        lean = _LEAN_PRIOR * params[self.nj : self.nj + 2] / np.radians(45.0)
        ankles = kp[[KEYPOINT_INDEX["left_ankle"], KEYPOINT_INDEX["right_ankle"]]]
        # The lower foot carries the weight; both when they are level.
        weights = np.exp(-(ankles[:, 2] - ankles[:, 2].min()) / 0.05)
        support = weights @ ankles[:, :2] / weights.sum()
        balance = _BALANCE_PRIOR * (com[:2] - support) / self.height
        return np.concatenate([reproj.ravel(), prior_q, lean, balance])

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
        from humanoid_pose.lifting import fit_camera

        params = np.concatenate([self.q0, [0.0, 0.0], np.zeros(6)])
        kp = self.h.keypoint_positions(self.qpos(params))
        torso = np.zeros(len(kp), dtype=bool)
        torso[[KEYPOINT_INDEX[k] for k in _TORSO]] = True
        sel = torso & self.vis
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
        from humanoid_pose.corpus import sample_configurations
        from humanoid_pose.lifting import _batched_weak_cost, fit_camera

        qpos, poses = sample_configurations(self.h)
        resid = _batched_weak_cost(poses[:, self.vis], self.u[self.vis])
        order = np.argsort(resid)[:count]
        starts = []
        for m in order:
            lean = Rotation.from_quat(
                qpos[m, self.h.root_qpos_adr + 3 : self.h.root_qpos_adr + 7], scalar_first=True
            ).as_euler("xyz")
            p = params.copy()
            p[: self.nj] = np.clip(qpos[m, self.h.qpos_adr], self.q_lo, self.q_hi)
            p[self.nj : self.nj + 2] = np.clip(lean[:2], -_MAX_LEAN, _MAX_LEAN)
            kp = self._forward(self.qpos(p))[0]
            cam = fit_camera(
                kp[self.vis],
                self.u[self.vis],
                model="weak-perspective",
                focal_length=self.focal,
                principal_point=self.pp,
            )
            starts.append(self._with_camera(p, cam))
        return starts

    def _with_camera(self, params: np.ndarray, cam: Camera) -> np.ndarray:
        out = params.copy()
        t = cam.translation
        out[self.nj + 2 :] = np.concatenate(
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
        kp = self.h.keypoint_positions(self.qpos(params))
        pc = cam.to_camera(kp)
        z0 = pc[KEYPOINT_INDEX[pivot], 2]
        idx = [KEYPOINT_INDEX[j] for j in joints]
        pc[idx, 2] = 2.0 * z0 - pc[idx, 2]
        target = (pc - cam.translation) @ cam.rotation
        free = np.array([n.startswith(prefixes) for n in self.h.joint_names])

        def resid(qf: np.ndarray) -> np.ndarray:
            p = params.copy()
            p[: self.nj][free] = qf
            return (self.h.keypoint_positions(self.qpos(p))[idx] - target[idx]).ravel()

        sol = optimize.least_squares(
            resid,
            params[: self.nj][free],
            bounds=(self.q_lo[free], self.q_hi[free]),
            method="trf",
            max_nfev=30,
        )
        out = params.copy()
        out[: self.nj][free] = sol.x
        # A reflected limb is far from its old angles; a mid-range start helps.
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
) -> list[LiftCandidate]:
    """Kinematic fit with depth-flip restarts; returns unranked candidates.

    Args:
        pose_2d: (14, 2) [input units] (NaN rows are ignored through ``visible``).
        visible: (14,) bool.
        humanoid: The model (default ``load_humanoid()``).
        model: Camera model name.
        focal_length: [input units] or None.
        principal_point: (2,) [input units].
        extent: Longest side of the 2D pose's bounding box [input units].
        flips: Restart from every limb's depth flip.

    Returns:
        The local minima as :class:`~humanoid_pose.lifting.LiftCandidate` (score:
        normalized reprojection RMS plus the prior RMS).
    """
    from humanoid_pose.lifting import LiftCandidate, _recanonicalize, flip_signature
    from humanoid_pose.model import load_humanoid

    h = load_humanoid() if humanoid is None else humanoid
    fit = KinematicFit(h, pose_2d, visible, model, focal_length, principal_point, extent)
    init = fit.initial()
    solutions = [fit.solve(p) for p in [init, *fit.corpus_starts(init, _CORPUS_STARTS)]]
    first = min(solutions, key=lambda p: float(np.sum(fit.residuals(p) ** 2)))
    if flips:
        for pivot, joints, prefixes in _FLIPS:
            if not all(visible[KEYPOINT_INDEX[j]] for j in (pivot, *joints)):
                continue
            solutions.append(fit.solve(fit.flipped_start(first, pivot, joints, prefixes)))
    out = []
    for params in solutions:
        kp = h.keypoint_positions(fit.qpos(params))
        pose, cam = _recanonicalize(kp, fit.camera(params))
        reproj, prior = fit.split(params)
        score = reproj / extent + prior
        out.append(LiftCandidate(pose, cam, score, reproj, flip_signature(pose, cam)))
    return out
