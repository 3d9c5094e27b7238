"""Lifting a 2D pose to a 3D skeleton (section 4.4 of Al-Hami & Lakaemper).

A monocular 2D pose is ambiguous in depth: every limb may point towards or away
from the camera. This module resolves the ambiguity with a prior learnt from 3D
poses and says how sure it is by returning the competing solutions.

Methods (``lift(..., method=...)``):
    * ``"pmp"``: projected matching pursuit (Ramakrishna, Kanade & Sheikh, ECCV
      2012), written from the paper's description. The 3D pose is the corpus mean
      plus a sparse combination of atoms of an overcomplete dictionary (the PCA
      bases of clusters of the corpus, their cluster offsets and a global PCA
      basis). Greedily, the atom whose *projection* best explains the 2D residual
      is added, the coefficients are re-estimated by least squares under the
      anthropometric constraint (the sum of squared limb lengths equals the
      corpus value, solved exactly by a one-dimensional secular equation), and
      the camera is re-estimated; this repeats until the residual stops falling.
      Intrinsics are fixed; the extrinsics (rotation, translation) are estimated.
    * ``"kinematic"``: fit the humanoid's joint angles (within their limits) and
      a camera by bounded least squares so that the projected keypoint sites
      match the 2D pose, with a prior towards the neutral stance and the centre
      of mass over the feet; multi-start over limb depth flips, minima ranked
      (:mod:`humanoid_pose.kinematic_lift`).
    * ``"blazepose"``: baseline. A robust per-keypoint median of the cluster
      members' BlazePose world keypoints after aligning every member to a
      reference (Umeyama rotation + translation).

Cameras: the camera frame is OpenCV's: x right, y down (image axes), z along
the optical axis away from the camera. ``"weak-perspective"`` (scaled
orthographic: every point is projected at the depth of the body origin) is used
for unit-less inputs such as the clustering's normalized box; ``"perspective"``
(pinhole with a fixed focal length) when the 2D pose is in pixels of an image of
known size or focal length. PMP is solved with weak perspective and, for
perspective inputs, refined with the exact pinhole model by rescaling each 2D
point by its current depth (the coefficient step stays linear).

Measured (``benchmarks/bench_lifting.py``, seed 0: 24 ground-truth poses with
other people's proportions, perspective phone camera, PA-MPJPE [mm] for azimuth
bands 0-30 / 30-60 / 60-90 deg; "told" = kinematic with ``noise=`` set to the
true noise level):

    ======  ===============  ===============  ===================
    noise   flat baseline    pmp              kinematic, told
    ======  ===============  ===============  ===================
    0 %     103 / 117 / 147  132 / 102 / 90   38 / 30 / 26
    2 %     115 / 128 / 153  (not re-run)     91 / 78 / 66
    5 %     152 / 151 / 179  (not re-run)     117 / 111 / 115 (*)
    ======  ===============  ===============  ===================

(*) with 6 instead of 12 corpus starts per search. Seeds 1 and 2, frontal,
exact 2D: 39.0 and 39.5 mm (flat 85 and 93 mm).

Frontal views are where depth is least observable: there the joint prior
decides between depth flips that reproject equally well. The chosen flip of a
limb is wrong 4-6 % of the time on exact 2D, 12-16 % at 2 % noise; the best
listed candidate is at 23 / 21 / 14 mm on exact 2D. Noisy 2D turns into depth
unless the lifter is told the noise level (``noise=``): the priors then weigh
more and a prior keeps limbs near the image plane.

Body frame of every returned 3D pose: origin at the mid-hip point (midpoint of
the hips), z up, the hip axis (right hip -> left hip) along +y (the body's
left), x = y cross z forward of the body, in [m]. The metric scale comes from
the corpus (PMP) or the humanoid's segment lengths (kinematic).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
from scipy import linalg, optimize
from scipy.spatial.transform import Rotation

from humanoid_pose.errors import InvalidKeypointsError, UnknownNameError
from humanoid_pose.skeleton import (
    KEYPOINT_INDEX,
    KEYPOINTS,
    MIRROR_PERMUTATION,
    NUM_KEYPOINTS,
    PARTS,
    as_keypoints,
)

if TYPE_CHECKING:
    from humanoid_pose.model import Humanoid

__all__ = [
    "CAMERA_MODELS",
    "METHODS",
    "DEFAULT_METHOD",
    "BONES",
    "Camera",
    "LiftCandidate",
    "Pose3D",
    "PoseDictionary",
    "build_dictionary",
    "lift",
    "pa_mpjpe",
    "scale_translation_mpjpe",
    "procrustes_align",
    "canonicalize",
    "mirror_3d",
    "flip_signature",
    "describe_flips",
    "fit_camera",
    "flat_lift",
    "TYPICAL_FOCAL_RATIO",
]

logger = logging.getLogger(__name__)

CAMERA_MODELS: tuple[str, ...] = ("weak-perspective", "perspective")
METHODS: tuple[str, ...] = ("pmp", "kinematic", "blazepose")
DEFAULT_METHOD = "kinematic"
"""The method ``lift(method="default")`` runs; see :func:`lift` for why."""

TYPICAL_FOCAL_RATIO = 0.8
"""Focal length of a typical phone main camera (about 26 mm equivalent) as a
fraction of the image's longer side, used when only ``image_size`` is given."""

_NOMINAL_DEPTH = 3.0  # Body-origin depth [m] assumed when weak perspective leaves it free.
_MIN_VISIBLE = 8  # Fewest visible keypoints PMP and the kinematic fit accept.
_COLLAPSE_RATIO = 1e-3  # Below this ratio of the 2D singular values the pose is a line.
_FLIP_LEVEL = 0.25  # |depth change| below this fraction of a part's length is "level".
_CAMERA_ITERATIONS = 200  # Cap of the weak-perspective camera's majorize-minimize loop.
_WARM_ITERATIONS = 8  # The same loop's cap when it starts from the previous camera.
_EXEMPLAR_STARTS = 4  # PMP restarts from the best-matching corpus exemplars.
_MAX_ATOMS = 12  # Largest number of dictionary atoms PMP combines.
_PMP_REL_TOL = 1e-3  # PMP stops when an atom lowers the residual by less than this fraction.
_PMP_ALTERNATIONS = 3  # Coefficient/camera alternations after each added atom.
_PRIOR_WEIGHT = 2e-3  # Ridge on coefficients, times their corpus variance [m^2 per unit].
_PRIOR_SCORE_WEIGHT = 0.5  # Weight of implausibility against reprojection in the score.
_CANDIDATE_MARGIN = 0.05  # Candidates within this score of the best are "nearly as good".
_MAX_CANDIDATES = 8
_DEDUP_DISTANCE = 0.03  # Candidates closer than this mean joint distance [m] are one.

_TORSO = ("head", "neck", "left_shoulder", "right_shoulder", "left_hip", "right_hip")
_TORSO_MASK = np.isin(np.arange(NUM_KEYPOINTS), [KEYPOINT_INDEX[k] for k in _TORSO])
_LHIP = KEYPOINT_INDEX["left_hip"]
_RHIP = KEYPOINT_INDEX["right_hip"]

BONES: tuple[tuple[str, str], ...] = (
    ("neck", "head"),
    ("neck", "left_shoulder"),
    ("neck", "right_shoulder"),
    ("left_shoulder", "left_elbow"),
    ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_wrist"),
    ("left_shoulder", "left_hip"),
    ("right_shoulder", "right_hip"),
    ("left_hip", "right_hip"),
    ("left_hip", "left_knee"),
    ("left_knee", "left_ankle"),
    ("right_hip", "right_knee"),
    ("right_knee", "right_ankle"),
)
"""Segments whose lengths the anthropometric constraint of PMP fixes."""

# Bone vectors as one matrix product: (L, 14) @ (14, 3) -> (L, 3).
_BONE_MATRIX = np.zeros((len(BONES), NUM_KEYPOINTS))
for _i, (_a, _b) in enumerate(BONES):
    _BONE_MATRIX[_i, KEYPOINT_INDEX[_a]] = -1.0
    _BONE_MATRIX[_i, KEYPOINT_INDEX[_b]] = 1.0
_BONE_MATRIX.setflags(write=False)
_BONE_GRAM = _BONE_MATRIX.T @ _BONE_MATRIX  # (14, 14): sum of squared bone lengths = tr(X^T G X)

# Part endpoints (proximal, distal) as weights over keypoints, for the flip signature.
_PART_WEIGHTS = np.zeros((len(PARTS), 2, NUM_KEYPOINTS))
for _i, _part in enumerate(PARTS):
    for _j, _end in enumerate((_part.proximal, _part.distal)):
        if _end in KEYPOINT_INDEX:
            _PART_WEIGHTS[_i, _j, KEYPOINT_INDEX[_end]] = 1.0
        else:  # mid_hip
            _PART_WEIGHTS[_i, _j, [_LHIP, _RHIP]] = 0.5


# --------------------------------------------------------------------------- cameras


def _check_shape(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if arr.shape != shape:
        raise InvalidKeypointsError(f"{name} must have shape {shape}. Got {arr.shape}.")
    return arr


@dataclass(frozen=True)
class Camera:
    """A camera with fixed intrinsics and estimated extrinsics.

    Projection of a body-frame point ``X`` [m]: ``Xc = rotation @ X + translation``
    (camera frame: x right, y down, z along the optical axis), then

    * ``"perspective"``: ``u = focal_length * Xc[:2] / Xc[2] + principal_point``;
    * ``"weak-perspective"``: ``u = focal_length * Xc[:2] / translation[2] +
      principal_point`` (scaled orthographic at the depth of the body origin).
      Only the ratio ``scale = focal_length / translation[2]`` is observable; for
      unit-less inputs ``translation[2]`` is a nominal 3 m.

    Attributes:
        rotation: (3, 3) rotation body -> camera.
        translation: (3,) body origin in the camera frame [m].
        focal_length: Focal length in [input units] (px, or box units).
        principal_point: (2,) in [input units].
        model: ``"weak-perspective"`` or ``"perspective"``.
    """

    rotation: np.ndarray
    translation: np.ndarray
    focal_length: float
    principal_point: np.ndarray = field(default_factory=lambda: np.zeros(2))
    model: str = "weak-perspective"

    def __post_init__(self) -> None:
        rot = _check_shape("rotation", np.array(self.rotation, dtype=float), (3, 3))
        if not (np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) and np.linalg.det(rot) > 0):
            raise ValueError("rotation must be a proper rotation matrix (R R^T = I, det R = 1).")
        trans = _check_shape("translation", np.array(self.translation, dtype=float), (3,))
        pp = _check_shape("principal_point", np.array(self.principal_point, dtype=float), (2,))
        if self.model not in CAMERA_MODELS:
            raise UnknownNameError("camera model", self.model, CAMERA_MODELS)
        if not (np.isfinite(self.focal_length) and self.focal_length > 0):
            raise ValueError(f"focal_length must be positive and finite. Got {self.focal_length}.")
        if not (np.isfinite(trans).all() and trans[2] > 0):
            raise ValueError(f"translation[2] (depth) must be positive. Got {trans.tolist()}.")
        for name, arr in (("rotation", rot), ("translation", trans), ("principal_point", pp)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "focal_length", float(self.focal_length))

    @property
    def scale(self) -> float:
        """Image units per metre at the body origin's depth."""
        return self.focal_length / self.translation[2]

    def to_camera(self, points: npt.ArrayLike) -> np.ndarray:
        """Body-frame points (..., 3) [m] -> camera-frame points (..., 3) [m]."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    def project(self, points: npt.ArrayLike) -> np.ndarray:
        """Project body-frame points (..., 3) [m] to the image (..., 2) [input units]."""
        pc = self.to_camera(points)
        depth = pc[..., 2:3] if self.model == "perspective" else self.translation[2]
        return self.focal_length * pc[..., :2] / depth + self.principal_point

    def replace(self, **changes: Any) -> Camera:
        """A copy with some fields changed."""
        fields = dict(
            rotation=self.rotation,
            translation=self.translation,
            focal_length=self.focal_length,
            principal_point=self.principal_point,
            model=self.model,
        )
        fields.update(changes)
        return Camera(**fields)


def _proper(rot: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(rot)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _weak_camera_params(
    points_3d: np.ndarray,
    targets: np.ndarray,
    initial_rotation: np.ndarray | None = None,
    iterations: int = _CAMERA_ITERATIONS,
) -> tuple[np.ndarray, float, np.ndarray]:
    """Scaled orthographic fit: targets ~ s * R[:2] @ X + t, over (R, s, t).

    With a 2x3 projection the residual's quadratic term depends on R, so there
    is no closed form. The start maximises the cross term (SVD); then a
    majorize-minimize loop completes each 2D target with the depth the current
    camera gives it and solves the 3D similarity in closed form (Umeyama), which
    never increases the 2D residual.

    Returns:
        ``(R, s, t)``: the (3, 3) proper rotation, the scale and the (2,) offset.
    """
    mx = points_3d.mean(axis=0)
    mu = targets.mean(axis=0)
    xc = points_3d - mx
    uc = targets - mu
    var = float(np.sum(xc**2))
    if var <= 0:
        return np.eye(3), 1.0, mu
    if initial_rotation is None:
        u, _, vt = np.linalg.svd(uc.T @ xc)
        r2 = u @ vt[:2]
        rot = np.vstack([r2, np.cross(r2[0], r2[1])])
    else:
        rot = initial_rotation
    proj = xc @ rot[:2].T
    scale = max(float(np.sum(proj * uc) / max(np.sum(proj**2), 1e-300)), 1e-12)
    prev = np.inf
    for _ in range(iterations):
        depth = scale * (xc @ rot[2])
        full = np.column_stack([uc, depth])
        u, s_vals, vt = np.linalg.svd(full.T @ xc)
        d = np.sign(np.linalg.det(u @ vt))
        rot = u @ np.diag([1.0, 1.0, d]) @ vt
        scale = max(float((s_vals[0] + s_vals[1] + d * s_vals[2]) / var), 1e-12)
        cost = float(np.sum((uc - scale * xc @ rot[:2].T) ** 2))
        if prev - cost <= 1e-10 * (prev if np.isfinite(prev) else 1.0):
            break
        prev = cost
    return rot, scale, mu - scale * rot[:2] @ mx


def fit_camera(
    points_3d: npt.ArrayLike,
    pose_2d: npt.ArrayLike,
    *,
    model: str = "weak-perspective",
    focal_length: float | None = None,
    principal_point: npt.ArrayLike | None = None,
    initial: Camera | None = None,
) -> Camera:
    """Estimate the extrinsics that best project a 3D pose onto a 2D pose.

    Weak perspective is solved in closed form (scaled orthographic Procrustes);
    perspective starts from it and is refined by Gauss-Newton least squares on
    the rotation vector and translation, with the intrinsics fixed.

    Args:
        points_3d: (N, 3) body-frame points [m]; rows with NaN are ignored.
        pose_2d: (N, 2) image points [input units]; rows with NaN are ignored.
        model: ``"weak-perspective"`` or ``"perspective"``.
        focal_length: [input units]; required for ``"perspective"``.
        principal_point: (2,) [input units]; default (0, 0).
        initial: Optional starting camera for the perspective refinement.

    Returns:
        The fitted :class:`Camera`.

    Raises:
        InvalidKeypointsError: With fewer than 4 points visible in both.
    """
    x = np.asarray(points_3d, dtype=float)
    u = np.asarray(pose_2d, dtype=float)
    if model not in CAMERA_MODELS:
        raise UnknownNameError("camera model", model, CAMERA_MODELS)
    if model == "perspective" and focal_length is None:
        raise ValueError("A perspective camera needs focal_length.")
    pp = np.zeros(2) if principal_point is None else np.asarray(principal_point, dtype=float)
    vis = np.isfinite(x).all(axis=1) & np.isfinite(u).all(axis=1)
    if vis.sum() < 4:
        raise InvalidKeypointsError(f"fit_camera needs at least 4 common points. Got {vis.sum()}.")
    x, u = x[vis], u[vis]
    if initial is None:
        rot, scale, t2 = _weak_camera_params(x, u - pp)
    else:  # Warm start: a few majorize-minimize steps suffice inside an alternation.
        rot, scale, t2 = _weak_camera_params(x, u - pp, initial.rotation, _WARM_ITERATIONS)
    if focal_length is None:
        depth = _NOMINAL_DEPTH
        focal = scale * depth
    else:
        focal = float(focal_length)
        depth = focal / scale
    cam = Camera(rot, np.array([*(t2 / scale), depth]), focal, pp, "weak-perspective")
    if model == "weak-perspective":
        return cam
    start = initial if initial is not None and initial.model == "perspective" else None
    if start is None:
        # A body must sit in front of the camera: push the depth past its extent.
        extent = np.ptp(x @ rot.T, axis=0)[2] if len(x) > 1 else 0.0
        trans = np.array([*(t2 / scale), max(depth, 1.5 * extent + 0.1)])
        start = Camera(rot, trans, focal, pp, "perspective")
    return _refine_perspective(x, u, start)


def _refine_perspective(x: np.ndarray, u: np.ndarray, start: Camera) -> Camera:
    f, pp = start.focal_length, start.principal_point

    def residual(p: np.ndarray) -> np.ndarray:
        rot = Rotation.from_rotvec(p[:3]).as_matrix()
        pc = x @ rot.T + p[3:]
        z = np.maximum(pc[:, 2:3], 1e-3)
        return (f * pc[:, :2] / z + pp - u).ravel()

    p0 = np.concatenate([Rotation.from_matrix(start.rotation).as_rotvec(), start.translation])
    sol = optimize.least_squares(residual, p0, method="lm", max_nfev=200, x_scale="jac")
    trans = sol.x[3:].copy()
    if trans[2] <= 0:  # The minimiser went behind the camera: keep the start.
        return start
    return Camera(Rotation.from_rotvec(sol.x[:3]).as_matrix(), trans, f, pp, "perspective")


# --------------------------------------------------------------------------- geometry


def canonicalize(
    keypoints_3d: npt.ArrayLike, up: npt.ArrayLike = (0.0, 0.0, 1.0)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Express 3D poses in the body frame (mid-hip origin, hips along +y, z up).

    Only a rotation about ``up`` is removed, so a leaning pose keeps its lean.

    Args:
        keypoints_3d: (14, 3) or (N, 14, 3) [m], with ``up`` as the vertical.
        up: (3,) the vertical of the input frame.

    Returns:
        ``(canonical, rotation, origin)``: the poses in the body frame, the (3, 3)
        or (N, 3, 3) rotations input -> body frame and the (3,) or (N, 3) origins,
        so ``canonical = (X - origin) @ rotation.T``.
    """
    arr, batched = as_keypoints(keypoints_3d, dim=3, name="keypoints_3d")
    z = np.asarray(up, dtype=float)
    z = z / np.linalg.norm(z)
    origin = 0.5 * (arr[:, _LHIP] + arr[:, _RHIP])
    hip = arr[:, _LHIP] - arr[:, _RHIP]
    hip = hip - (hip @ z)[:, None] * z
    norm = np.linalg.norm(hip, axis=1, keepdims=True)
    if not (norm > 1e-9).all():
        raise InvalidKeypointsError("keypoints_3d: the hips coincide in the horizontal plane.")
    y = hip / norm
    x = np.cross(y, z)
    rot = np.stack([x, y, np.broadcast_to(z, x.shape)], axis=1)  # rows: body axes in input
    out = np.einsum("nij,nkj->nki", rot, arr - origin[:, None])
    if batched:
        return out, rot, origin
    return out[0], rot[0], origin[0]


def mirror_3d(keypoints_3d: npt.ArrayLike) -> np.ndarray:
    """Mirror body-frame poses left-right: negate y and swap the sides.

    Args:
        keypoints_3d: (14, 3) or (N, 14, 3) in the body frame.

    Returns:
        Array of the input's shape.
    """
    arr, batched = as_keypoints(keypoints_3d, dim=3, name="keypoints_3d")
    out = arr[:, MIRROR_PERMUTATION].copy()
    out[..., 1] *= -1.0
    return out if batched else out[0]


def procrustes_align(
    pred: npt.ArrayLike, gt: npt.ArrayLike, *, scale: bool = True, rotation: bool = True
) -> np.ndarray:
    """Align ``pred`` to ``gt`` by a similarity (Umeyama; reflections excluded).

    Args:
        pred: (K, 3) or (N, K, 3).
        gt: Same shape as ``pred``.
        scale: Whether to fit a scale.
        rotation: Whether to fit a rotation (False: translation and scale only).

    Returns:
        ``pred`` aligned, same shape.
    """
    p = np.asarray(pred, dtype=float)
    g = np.asarray(gt, dtype=float)
    if p.shape != g.shape or p.ndim not in (2, 3) or p.shape[-1] != 3:
        raise InvalidKeypointsError(
            f"pred and gt must have the same shape (K, 3) or (N, K, 3). Got {p.shape}, {g.shape}."
        )
    single = p.ndim == 2
    if single:
        p, g = p[None], g[None]
    pm, gm = p.mean(axis=1, keepdims=True), g.mean(axis=1, keepdims=True)
    pc, gc = p - pm, g - gm
    if rotation:
        h = np.einsum("nki,nkj->nij", pc, gc)  # (N, 3, 3)
        u, s, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(np.einsum("nij,njk->nik", u, vt)))
        s = s.copy()
        s[:, 2] *= d
        vt = vt.copy()
        vt[:, 2] *= d[:, None]
        rot = np.einsum("nij,njk->nki", u, vt)  # R = V U^T (rows applied to pc)
        pr = np.einsum("nij,nkj->nki", rot, pc)
        trace = s.sum(axis=1)
    else:
        pr = pc
        trace = np.einsum("nki,nki->n", pc, gc)
    var = np.einsum("nki,nki->n", pc, pc)
    c = np.where(var > 0, trace / np.where(var > 0, var, 1.0), 1.0) if scale else np.ones(len(p))
    out = c[:, None, None] * pr + gm
    return out[0] if single else out


def _mpjpe(aligned: np.ndarray, gt: np.ndarray) -> np.ndarray | float:
    err = np.linalg.norm(aligned - gt, axis=-1).mean(axis=-1)
    return float(err) if np.ndim(err) == 0 else err


def pa_mpjpe(pred: npt.ArrayLike, gt: npt.ArrayLike) -> np.ndarray | float:
    """Mean per-joint position error after Procrustes (similarity) alignment.

    Args:
        pred: (K, 3) or (N, K, 3).
        gt: Same shape.

    Returns:
        The error in the input's unit, a float or (N,).
    """
    return _mpjpe(procrustes_align(pred, gt), np.asarray(gt, dtype=float))


def scale_translation_mpjpe(pred: npt.ArrayLike, gt: npt.ArrayLike) -> np.ndarray | float:
    """Mean per-joint position error after aligning centroid and scale only.

    Both poses must be in the same frame (e.g. the body frame); rotation errors
    count.

    Args:
        pred: (K, 3) or (N, K, 3).
        gt: Same shape.

    Returns:
        The error in the input's unit, a float or (N,).
    """
    aligned = procrustes_align(pred, gt, rotation=False)
    return _mpjpe(aligned, np.asarray(gt, dtype=float))


def flip_signature(keypoints_3d: npt.ArrayLike, camera: Camera) -> tuple[int, ...]:
    """Which way each part points in depth, as seen by ``camera``.

    Args:
        keypoints_3d: (14, 3) body-frame pose [m].
        camera: The camera that sees it.

    Returns:
        One value per part in :data:`~humanoid_pose.skeleton.PARTS` order: +1 when
        the distal end is nearer the camera than the proximal end by more than a
        quarter of the part's length ("toward"), -1 when farther ("away"), 0 else.
    """
    ends = np.einsum("pek,kd->ped", _PART_WEIGHTS, np.asarray(keypoints_3d, dtype=float))
    pc = camera.to_camera(ends)
    dz = pc[:, 1, 2] - pc[:, 0, 2]
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=-1)
    sig = np.where(dz < -_FLIP_LEVEL * length, 1, np.where(dz > _FLIP_LEVEL * length, -1, 0))
    return tuple(int(v) for v in sig)


def describe_flips(signature: Sequence[int]) -> dict[str, str]:
    """Name the entries of a :func:`flip_signature`: part -> toward/away/level."""
    words = {1: "toward", -1: "away", 0: "level"}
    return {part.name: words[int(v)] for part, v in zip(PARTS, signature)}


# --------------------------------------------------------------------------- results


def _frozen_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != shape:
        raise InvalidKeypointsError(f"{name} must have shape {shape}. Got {arr.shape}.")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class LiftCandidate:
    """One local solution of a lift (a depth-flip hypothesis).

    Attributes:
        keypoints: (14, 3) body-frame pose [m].
        camera: The camera found with it.
        score: Objective, lower is better: normalized reprojection RMS plus the
            weighted implausibility (distance to the nearest corpus pose relative
            to body height).
        reprojection_error: RMS over visible keypoints [input units].
        flip_signature: See :func:`flip_signature`.
    """

    keypoints: np.ndarray
    camera: Camera
    score: float
    reprojection_error: float
    flip_signature: tuple[int, ...]

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "keypoints", _frozen_array("keypoints", self.keypoints, (NUM_KEYPOINTS, 3))
        )


@dataclass(frozen=True)
class Pose3D:
    """A lifted 3D pose.

    Attributes:
        keypoints: (14, 3) in the body frame [m]: origin at the mid-hip point, z
            up, +y the body's left (right hip -> left hip), +x forward.
        camera: The estimated camera (body -> camera).
        reprojection_error: RMS distance between projected and given visible
            keypoints [input units].
        reprojection_error_normalized: The same divided by the longest side of the
            given pose's bounding box (normalized box units).
        method: The method that produced it.
        candidates: The competing solutions, best first; ``candidates[0]`` is
            this solution.
        flip_signature: See :func:`flip_signature`.
        visible: (14,) bool, keypoints the input had.
        score: The best candidate's score.
    """

    keypoints: np.ndarray
    camera: Camera
    reprojection_error: float
    reprojection_error_normalized: float
    method: str
    candidates: tuple[LiftCandidate, ...]
    flip_signature: tuple[int, ...]
    visible: np.ndarray
    score: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "keypoints", _frozen_array("keypoints", self.keypoints, (NUM_KEYPOINTS, 3))
        )
        vis = np.array(self.visible, dtype=bool)
        if vis.shape != (NUM_KEYPOINTS,):
            raise InvalidKeypointsError(f"visible must have shape (14,). Got {vis.shape}.")
        vis.setflags(write=False)
        object.__setattr__(self, "visible", vis)
        if self.method not in METHODS + ("flat",):
            raise UnknownNameError("lifting method", self.method, METHODS)

    @property
    def flips(self) -> dict[str, str]:
        """:attr:`flip_signature` by part name."""
        return describe_flips(self.flip_signature)


# --------------------------------------------------------------------------- dictionary


@dataclass(frozen=True, eq=False)
class PoseDictionary:
    """The overcomplete basis of PMP, learnt from a corpus of 3D poses.

    Closed under left-right mirroring (the corpus is symmetrised and every
    cluster atom has its mirror), so a mirrored 2D pose lifts to the mirrored 3D
    pose.

    Attributes:
        mean: (14, 3) mean body-frame pose [m].
        atoms: (K, 14, 3) unit-norm basis poses.
        atom_std: (K,) corpus standard deviation of each atom's coefficient [m].
        exemplars: (E,) indices of the atoms that are corpus poses (exemplars).
        exemplar_norms: (E,) their coefficient that reproduces the corpus pose [m].
        corpus: (M, 14, 3) the symmetrised canonical corpus [m], for the prior.
        limb_sq_sum: Corpus median of the sum of squared bone lengths [m^2].
        height: Corpus median standing height proxy (head to lowest ankle) [m].
    """

    mean: np.ndarray
    atoms: np.ndarray
    atom_std: np.ndarray
    exemplars: np.ndarray
    exemplar_norms: np.ndarray
    corpus: np.ndarray
    limb_sq_sum: float
    height: float

    def __post_init__(self) -> None:
        k = len(self.atoms)
        if self.mean.shape != (NUM_KEYPOINTS, 3) or self.atoms.shape[1:] != (NUM_KEYPOINTS, 3):
            raise InvalidKeypointsError(
                f"mean must be (14, 3) and atoms (K, 14, 3). Got {self.mean.shape}, "
                f"{self.atoms.shape}."
            )
        if self.atom_std.shape != (k,) or self.exemplars.shape != self.exemplar_norms.shape:
            raise InvalidKeypointsError("atom_std must be (K,), exemplar_norms as exemplars.")

    def compose(self, coefficients: np.ndarray, atoms: np.ndarray | None = None) -> np.ndarray:
        """Pose (14, 3) = mean + sum_i coefficients[i] * atoms[i] (all atoms or a subset)."""
        sel = np.arange(len(self.atoms)) if atoms is None else np.asarray(atoms)
        return self.mean + np.tensordot(coefficients, self.atoms[sel], axes=1)

    def implausibility(self, keypoints_3d: np.ndarray) -> float:
        """RMS joint distance to the nearest corpus pose, over the body height."""
        diff = self.corpus - keypoints_3d[None]
        d2 = np.einsum("mkd,mkd->m", diff, diff) / NUM_KEYPOINTS
        return float(np.sqrt(d2.min()) / self.height)


def _cluster_pca(data: np.ndarray, n_components: int) -> tuple[np.ndarray, np.ndarray]:
    centred = data - data.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    n = min(n_components, len(s))
    return vt[:n], s[:n] / np.sqrt(max(len(data) - 1, 1))


def build_dictionary(
    corpus: npt.ArrayLike,
    *,
    n_clusters: int = 6,
    n_components: int = 4,
    n_global: int = 12,
    n_exemplars: int = 1500,
    max_prior_poses: int = 4000,
    seed: int = 0,
) -> PoseDictionary:
    """Learn the PMP dictionary from a corpus of 3D poses.

    The corpus is canonicalized (:func:`canonicalize`) and symmetrised by adding
    every pose's mirror. Atoms: the global PCA basis (``n_global``), and for each
    of ``n_clusters`` k-means clusters of the *unsymmetrised* corpus its offset
    from the mean and its ``n_components`` PCA directions, each with its mirror.

    Args:
        corpus: (M, 14, 3) poses [m], z up; M >= 2 * n_clusters.
        n_clusters: k-means clusters.
        n_components: PCA directions per cluster.
        n_global: Global PCA directions.
        max_prior_poses: Poses kept for the nearest-pose prior.
        seed: Seed of k-means and the subsample.

    Returns:
        The :class:`PoseDictionary`.

    Raises:
        InvalidKeypointsError: On a wrong shape, NaNs or too few poses.
    """
    from sklearn.cluster import KMeans

    arr, _ = as_keypoints(corpus, dim=3, name="corpus")
    if not np.isfinite(arr).all():
        raise InvalidKeypointsError("corpus contains NaN or infinite values.")
    if len(arr) < 2 * n_clusters:
        raise InvalidKeypointsError(
            f"corpus needs at least {2 * n_clusters} poses for {n_clusters} clusters. "
            f"Got {len(arr)}."
        )
    canon, _, _ = canonicalize(arr)
    sym = np.concatenate([canon, mirror_3d(canon)])
    flat = sym.reshape(len(sym), -1)
    mean = flat.mean(axis=0)
    atoms = []
    g_dirs, _ = _cluster_pca(flat, n_global)
    atoms.extend(g_dirs)
    labels = KMeans(n_clusters, n_init=1, max_iter=100, random_state=seed).fit_predict(
        canon.reshape(len(canon), -1)
    )
    for k in range(n_clusters):
        members = canon[labels == k].reshape(-1, NUM_KEYPOINTS * 3)
        if len(members) < 2:
            continue
        offset = members.mean(axis=0) - mean
        dirs, _ = _cluster_pca(members, n_components)
        for vec in (offset, *dirs):
            norm = np.linalg.norm(vec)
            if norm < 1e-9:
                continue
            unit = vec / norm
            mirrored = mirror_3d(unit.reshape(NUM_KEYPOINTS, 3)).ravel()
            atoms.extend([unit, mirrored])
    # Exemplars: corpus poses themselves (offsets from the mean), as Ramakrishna et al.
    # also allow; a few of them reproduce a pose far from every cluster subspace.
    rng = np.random.default_rng(seed)
    exemplars, exemplar_norms = [], []
    if n_exemplars > 0:
        pick = rng.choice(len(canon), min(n_exemplars, len(canon)), replace=False)
        ex = canon[pick].reshape(len(pick), -1) - mean
        ex_m = mirror_3d(canon[pick]).reshape(len(pick), -1) - mean
        for vec in np.concatenate([ex, ex_m]):
            norm = np.linalg.norm(vec)
            if norm > 1e-9:
                exemplars.append(len(atoms))
                exemplar_norms.append(norm)
                atoms.append(vec / norm)
    atoms_arr = np.asarray(atoms)
    coeffs = (flat - mean) @ atoms_arr.T
    atom_std = np.maximum(coeffs.std(axis=0), 1e-6)
    keep = sym if len(sym) <= max_prior_poses else sym[rng.choice(len(sym), max_prior_poses, False)]
    bones = np.einsum("lk,mkd->mld", _BONE_MATRIX, sym)
    limb_sq_sum = float(np.median(np.einsum("mld,mld->m", bones, bones)))
    ankles = sym[:, [KEYPOINT_INDEX["left_ankle"], KEYPOINT_INDEX["right_ankle"]], 2].min(axis=1)
    height = float(np.median(sym[:, KEYPOINT_INDEX["head"], 2] - ankles))
    return PoseDictionary(
        mean=mean.reshape(NUM_KEYPOINTS, 3),
        atoms=atoms_arr.reshape(-1, NUM_KEYPOINTS, 3),
        atom_std=atom_std,
        exemplars=np.asarray(exemplars, dtype=int),
        exemplar_norms=np.asarray(exemplar_norms, dtype=float),
        corpus=np.ascontiguousarray(keep),
        limb_sq_sum=limb_sq_sum,
        height=max(height, 1e-3),
    )


# --------------------------------------------------------------------------- PMP


def _solve_limb_constrained(
    a: np.ndarray,
    b: np.ndarray,
    ridge: np.ndarray,
    quad: np.ndarray,
    lin: np.ndarray,
    const: float,
) -> np.ndarray:
    """min ||A w - b||^2 + w^T diag(ridge) w  s.t.  w^T Q w + 2 q^T w + q0 = 0.

    Lagrange: (A^T A + diag(ridge) + lam Q) w = A^T b - lam q. With the
    generalized eigenvectors V (V^T H0 V = I, V^T Q V = diag(e)) the constraint
    is a monotone function of lam on (-1/max(e), inf), solved by Brent's method.
    When the constraint cannot be met exactly the closest feasible end is taken.
    """
    h0 = a.T @ a + np.diag(ridge)
    e, v = linalg.eigh(quad, h0)
    e = np.maximum(e, 0.0)
    atb = v.T @ (a.T @ b)
    vq = v.T @ lin

    def weights(lam: float) -> np.ndarray:
        return v @ ((atb - lam * vq) / (1.0 + lam * e))

    def g(lam: float) -> float:
        w = weights(lam)
        return float(w @ quad @ w + 2.0 * lin @ w + const)

    g0 = g(0.0)
    if abs(g0) < 1e-12:
        return weights(0.0)
    emax = float(e.max()) if len(e) else 0.0
    if emax <= 1e-12:
        return weights(0.0)
    lo_end = -1.0 / emax
    if g0 > 0:  # Limbs too long: a positive multiplier shrinks them.
        hi = 1.0
        while g(hi) > 0 and hi < 1e12:
            hi *= 10.0
        if g(hi) > 0:
            return weights(hi)
        lam = optimize.brentq(g, 0.0, hi, xtol=1e-12, maxiter=200)
    else:  # Too short: move towards the pole, where the solution grows.
        span = -lo_end
        lo = lo_end + span * 1e-9
        if g(lo) < 0:
            return weights(lo)
        lam = optimize.brentq(g, lo, 0.0, xtol=1e-14, maxiter=200)
    return weights(lam)


@dataclass
class _PmpState:
    sel: list[int]
    coef: np.ndarray
    pose: np.ndarray
    camera: Camera
    error: float


class _PmpProblem:
    """One 2D pose to explain with one dictionary and one camera model."""

    def __init__(
        self,
        pose_2d: np.ndarray,
        visible: np.ndarray,
        dictionary: PoseDictionary,
        model: str,
        focal_length: float | None,
        principal_point: np.ndarray,
    ) -> None:
        self.u = pose_2d
        self.vis = visible
        self.d = dictionary
        self.model = model
        self.focal = focal_length
        self.pp = principal_point
        # Pieces of the limb constraint: bone vectors of the mean and of every atom.
        self.mean_bones = (_BONE_MATRIX @ dictionary.mean).ravel()
        self.atom_bones = np.einsum("lk,akd->ald", _BONE_MATRIX, dictionary.atoms).reshape(
            len(dictionary.atoms), -1
        )
        self.c0 = float(self.mean_bones @ self.mean_bones) - dictionary.limb_sq_sum
        self.ridge_all = _PRIOR_WEIGHT * dictionary.height**2 / dictionary.atom_std**2

    def camera(self, pose: np.ndarray, initial: Camera | None = None) -> Camera:
        return fit_camera(
            pose[self.vis],
            self.u[self.vis],
            model=self.model,
            focal_length=self.focal,
            principal_point=self.pp,
            initial=initial,
        )

    def torso_camera(self, pose: np.ndarray) -> Camera:
        """Initial camera from the nearly rigid torso, so bent limbs cannot tilt it."""
        torso = self.vis & _TORSO_MASK
        if torso.sum() < 4:
            return self.camera(pose)
        cam = fit_camera(
            pose[torso],
            self.u[torso],
            model="weak-perspective",
            focal_length=self.focal,
            principal_point=self.pp,
        )
        if self.model == "perspective":
            return self.camera(pose, cam.replace(model="perspective"))
        return self.camera(pose, cam)

    def error(self, pose: np.ndarray, camera: Camera) -> float:
        r = camera.project(pose[self.vis]) - self.u[self.vis]
        return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))

    def plane_targets(self, pose: np.ndarray, camera: Camera) -> np.ndarray:
        """2D points in metric camera-plane units: targets of R[:2] X + t[:2]."""
        uc = self.u[self.vis] - camera.principal_point
        if camera.model == "perspective":
            depth = camera.to_camera(pose[self.vis])[:, 2:3]
        else:
            depth = camera.translation[2]
        return uc * depth / camera.focal_length

    def residual(self, pose: np.ndarray, camera: Camera) -> np.ndarray:
        """Centred camera-plane residual (V, 2); the free 2D translation is eliminated."""
        r2 = camera.rotation[:2]
        r = self.plane_targets(pose, camera) - pose[self.vis] @ r2.T
        return r - r.mean(axis=0)

    def projected_atoms(self, camera: Camera, sel: np.ndarray | None = None) -> np.ndarray:
        atoms = self.d.atoms if sel is None else self.d.atoms[sel]
        p = np.einsum("ij,kpj->kpi", camera.rotation[:2], atoms[:, self.vis])
        return p - p.mean(axis=1, keepdims=True)

    def solve_coefficients(self, sel: list[int], pose: np.ndarray, camera: Camera) -> np.ndarray:
        idx = np.asarray(sel)
        targets = self.plane_targets(pose, camera)
        mean_proj = self.d.mean[self.vis] @ camera.rotation[:2].T
        b = targets - mean_proj
        b = (b - b.mean(axis=0)).ravel()
        a = self.projected_atoms(camera, idx).reshape(len(idx), -1).T
        return _solve_limb_constrained(
            a,
            b,
            self.ridge_all[idx],
            self.atom_bones[idx] @ self.atom_bones[idx].T,
            self.atom_bones[idx] @ self.mean_bones,
            self.c0,
        )

    def refit(self, sel: list[int], coef: np.ndarray, camera: Camera) -> _PmpState:
        pose = self.d.compose(coef, sel)
        cam = camera
        for _ in range(_PMP_ALTERNATIONS):
            coef = self.solve_coefficients(sel, pose, cam)
            pose = self.d.compose(coef, sel)
            cam = self.camera(pose, cam)
        return _PmpState(list(sel), coef, pose, cam, self.error(pose, cam))

    def pursue(self, sel: list[int], coef: np.ndarray) -> _PmpState:
        """Projected matching pursuit from a starting selection."""
        pose = self.d.compose(coef, sel) if sel else self.d.mean.copy()
        cam = self.camera(pose) if sel else self.torso_camera(pose)
        state = (
            self.refit(sel, coef, cam)
            if sel
            else _PmpState([], np.zeros(0), pose, cam, self.error(pose, cam))
        )
        while len(state.sel) < _MAX_ATOMS:
            r = self.residual(state.pose, state.camera)
            proj = self.projected_atoms(state.camera)
            norms = np.sqrt(np.einsum("kpi,kpi->k", proj, proj))
            scores = np.abs(np.einsum("kpi,pi->k", proj, r)) / np.maximum(norms, 1e-12)
            scores[state.sel] = -np.inf
            best = int(np.argmax(scores))
            trial = self.refit(state.sel + [best], np.append(state.coef, 0.0), state.camera)
            if trial.error > state.error * (1.0 - _PMP_REL_TOL):
                break
            state = trial
        return state

    def from_pose(self, target: np.ndarray) -> _PmpState:
        """Start PMP from a 3D pose: greedy 3D pursuit of its atoms, then 2D pursuit."""
        resid = (target - self.d.mean).ravel()
        flat = self.d.atoms.reshape(len(self.d.atoms), -1)
        sel: list[int] = []
        coef = np.zeros(0)
        for _ in range(_MAX_ATOMS // 2):
            cur = resid - (coef @ flat[sel] if sel else 0.0)
            scores = np.abs(flat @ cur)
            scores[sel] = -np.inf
            sel.append(int(np.argmax(scores)))
            coef = np.linalg.lstsq(flat[sel].T, resid, rcond=None)[0]
        return self.pursue(sel, coef)


def _batched_weak_cost(points: np.ndarray, targets: np.ndarray, iterations: int = 15) -> np.ndarray:
    """Residual of the best scaled orthographic view of each of M poses.

    The loop of :func:`_weak_camera_params`, batched over poses.

    Args:
        points: (M, V, 3) poses.
        targets: (V, 2) image points.
        iterations: Majorize-minimize steps.

    Returns:
        (M,) sum of squared 2D residuals [input units^2].
    """
    xc = points - points.mean(axis=1, keepdims=True)
    uc = targets - targets.mean(axis=0)
    var = np.maximum(np.einsum("mvi,mvi->m", xc, xc), 1e-300)
    u, _, vt = np.linalg.svd(np.einsum("vi,mvj->mij", uc, xc))
    r2 = u @ vt[:, :2]
    rot = np.concatenate([r2, np.cross(r2[:, 0], r2[:, 1])[:, None]], axis=1)
    proj = np.einsum("mij,mvj->mvi", rot[:, :2], xc)
    norm2 = np.maximum(np.einsum("mvi,mvi->m", proj, proj), 1e-300)
    scale = np.einsum("mvi,vi->m", proj, uc) / norm2
    for _ in range(iterations):
        depth = scale[:, None] * np.einsum("mvj,mj->mv", xc, rot[:, 2])
        full = np.concatenate([np.broadcast_to(uc, depth.shape + (2,)), depth[..., None]], axis=2)
        u, sv, vt = np.linalg.svd(np.einsum("mvi,mvj->mij", full, xc))
        d = np.sign(np.linalg.det(u @ vt))
        u[:, :, 2] *= d[:, None]
        rot = u @ vt
        scale = (sv[:, 0] + sv[:, 1] + d * sv[:, 2]) / var
    proj = scale[:, None, None] * np.einsum("mij,mvj->mvi", rot[:, :2], xc)
    return np.einsum("mvi,mvi->m", proj - uc, proj - uc)


def _limb_flip(pose: np.ndarray, camera: Camera, joints: Sequence[str], pivot: str) -> np.ndarray:
    """Reflect some keypoints in depth about the plane through ``pivot`` facing the camera."""
    pc = camera.to_camera(pose)
    z0 = pc[KEYPOINT_INDEX[pivot], 2]
    for name in joints:
        i = KEYPOINT_INDEX[name]
        pc[i, 2] = 2.0 * z0 - pc[i, 2]
    return (pc - camera.translation) @ camera.rotation


_LIMBS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("left_shoulder", ("left_elbow", "left_wrist")),
    ("right_shoulder", ("right_elbow", "right_wrist")),
    ("left_hip", ("left_knee", "left_ankle")),
    ("right_hip", ("right_knee", "right_ankle")),
    ("left_elbow", ("left_wrist",)),
    ("right_elbow", ("right_wrist",)),
    ("left_knee", ("left_ankle",)),
    ("right_knee", ("right_ankle",)),
)


def _recanonicalize(pose: np.ndarray, camera: Camera) -> tuple[np.ndarray, Camera]:
    """Re-express a pose in the exact body frame, moving the camera with it."""
    canon, rot, origin = canonicalize(pose)
    # X = rot^T canon + origin, so Xc = R rot^T canon + (R origin + t).
    new_cam = camera.replace(
        rotation=camera.rotation @ rot.T,
        translation=camera.to_camera(origin),
    )
    return canon, new_cam


def _candidate(
    pose: np.ndarray, camera: Camera, error: float, norm: float, implausibility: float
) -> LiftCandidate:
    score = error / norm + _PRIOR_SCORE_WEIGHT * implausibility
    return LiftCandidate(pose, camera, float(score), float(error), flip_signature(pose, camera))


def _rank(candidates: list[LiftCandidate]) -> tuple[LiftCandidate, ...]:
    ordered = sorted(candidates, key=lambda c: c.score)
    kept: list[LiftCandidate] = []
    for cand in ordered:
        if cand.score > ordered[0].score + _CANDIDATE_MARGIN:
            break
        dup = any(
            np.linalg.norm(cand.keypoints - k.keypoints, axis=1).mean() < _DEDUP_DISTANCE
            for k in kept
        )
        if not dup:
            kept.append(cand)
        if len(kept) >= _MAX_CANDIDATES:
            break
    return tuple(kept)


def _lift_pmp(
    pose_2d: np.ndarray,
    visible: np.ndarray,
    dictionary: PoseDictionary,
    model: str,
    focal: float | None,
    pp: np.ndarray,
    norm: float,
) -> tuple[LiftCandidate, ...]:
    problem = _PmpProblem(pose_2d, visible, dictionary, model, focal, pp)
    states = [problem.pursue([], np.zeros(0))]
    if len(dictionary.exemplars):
        # Start from the exemplars whose best weak-perspective view matches the input.
        poses = (
            dictionary.mean
            + dictionary.exemplar_norms[:, None, None] * dictionary.atoms[dictionary.exemplars]
        )
        cost = _batched_weak_cost(poses[:, visible], pose_2d[visible])
        for e in np.argsort(cost)[:_EXEMPLAR_STARTS]:
            states.append(
                problem.pursue([int(dictionary.exemplars[e])], dictionary.exemplar_norms[[e]])
            )
    best = min(states, key=lambda s: s.error)
    # Depth-flip restarts: reflect each limb of the best solution about its root.
    for pivot, joints in _LIMBS:
        flipped = _limb_flip(best.pose, best.camera, joints, pivot)
        states.append(problem.from_pose(canonicalize(flipped)[0]))
    cands = []
    for s in states:
        pose, cam = _recanonicalize(s.pose, s.camera)
        cands.append(_candidate(pose, cam, s.error, norm, dictionary.implausibility(pose)))
    return _rank(cands)


# --------------------------------------------------------------------------- BlazePose


def _umeyama_rotation(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation (no scale) aligning src (K,3) to dst (K,3)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    h = (src - ms).T @ (dst - md)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, md - rot @ ms


def _lift_blazepose(
    pose_2d: np.ndarray,
    visible: np.ndarray,
    world: np.ndarray,
    model: str,
    focal: float | None,
    pp: np.ndarray,
    norm: float,
    up: np.ndarray,
) -> tuple[LiftCandidate, ...]:
    # Members with any missing keypoint cannot be aligned on all joints; use the rest.
    ok = np.isfinite(world).all(axis=(1, 2))
    if not ok.any():
        raise InvalidKeypointsError("world_keypoints: no member has all 14 keypoints finite.")
    members = world[ok]
    reference = members[0]
    for _ in range(3):  # Align to the current median, recompute the median.
        aligned = []
        for m in members:
            rot, t = _umeyama_rotation(m, reference)
            aligned.append(m @ rot.T + t)
        reference = np.median(np.asarray(aligned), axis=0)
    pose = canonicalize(reference, up=up)[0]
    cam = fit_camera(
        pose[visible], pose_2d[visible], model=model, focal_length=focal, principal_point=pp
    )
    proj = cam.project(pose[visible]) - pose_2d[visible]
    err = float(np.sqrt(np.mean(np.sum(proj**2, axis=1))))
    return (_candidate(pose, cam, err, norm, 0.0),)


# --------------------------------------------------------------------------- entry


def _validate_2d(pose_2d: npt.ArrayLike, min_visible: int) -> tuple[np.ndarray, np.ndarray, float]:
    arr, batched = as_keypoints(pose_2d, dim=2, name="pose_2d")
    if batched:
        raise InvalidKeypointsError(f"pose_2d must have shape (14, 2): one pose. Got {arr.shape}.")
    u = arr[0]
    if np.isinf(u).any():
        raise InvalidKeypointsError("pose_2d contains infinite values.")
    visible = np.isfinite(u).all(axis=1)
    if visible.sum() < min_visible:
        missing = [KEYPOINTS[i] for i in np.flatnonzero(~visible)]
        raise InvalidKeypointsError(
            f"pose_2d has {visible.sum()} visible keypoints; this method needs at least "
            f"{min_visible}. Missing (NaN): {', '.join(missing)}."
        )
    pts = u[visible]
    extent = float(np.ptp(pts, axis=0).max())
    sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if not (extent > 0) or sv[1] <= _COLLAPSE_RATIO * sv[0]:
        raise InvalidKeypointsError(
            "pose_2d is collapsed: its visible keypoints lie at one point or on one line."
        )
    return u, visible, extent


@functools.lru_cache(maxsize=4)
def _default_dictionary() -> PoseDictionary:
    from humanoid_pose.corpus import default_corpus

    return build_dictionary(default_corpus())


def _as_dictionary(corpus: Any) -> PoseDictionary:
    if corpus is None:
        return _default_dictionary()
    if isinstance(corpus, PoseDictionary):
        return corpus
    if isinstance(corpus, str) or hasattr(corpus, "__fspath__"):
        from humanoid_pose.corpus import load_corpus

        return build_dictionary(load_corpus(corpus))
    return build_dictionary(corpus)


def lift(
    pose_2d: npt.ArrayLike,
    method: str = "default",
    *,
    corpus: npt.ArrayLike | PoseDictionary | str | None = None,
    camera: str | None = None,
    image_size: tuple[int, int] | None = None,
    focal_length: float | None = None,
    principal_point: npt.ArrayLike | None = None,
    world_keypoints: npt.ArrayLike | None = None,
    world_up: npt.ArrayLike = (0.0, 0.0, 1.0),
    humanoid: Humanoid | None = None,
    noise: float = 0.0,
) -> Pose3D:
    """Lift one 2D pose to a 3D skeleton.

    ``method="default"`` runs :data:`DEFAULT_METHOD`, the kinematic fit: in
    ``benchmarks/bench_lifting.py`` (24 poses x 3 view bands, exact 2D, seed 0)
    it had the lowest PA-MPJPE in every view band (38 / 30 / 26 mm for azimuth
    0-30 / 30-60 / 60-90 deg; PMP 132 / 102 / 90 mm; flat baseline 103 / 117 /
    147 mm), and its output is a configuration the humanoid can hold. Told the
    ``noise``, it also beats the flat baseline on noisy 2D (2 %: 91 / 78 / 66 mm
    against 115 / 128 / 153 mm).

    Args:
        pose_2d: (14, 2) keypoints, image y down, in [px] or normalized box units;
            NaN rows are missing keypoints.
        method: ``"default"``, ``"pmp"``, ``"kinematic"`` or ``"blazepose"``.
        corpus: 3D poses (M, 14, 3) [m], a path to an ``.npz`` holding such an
            array, or a prebuilt :class:`PoseDictionary`; default: the corpus
            sampled from the humanoid's kinematics (:mod:`humanoid_pose.corpus`).
        camera: ``"weak-perspective"`` or ``"perspective"``; default perspective
            when ``focal_length`` or ``image_size`` is given, else weak.
        image_size: (width, height) [px] of the source image: sets the principal
            point to the centre and, without ``focal_length``, a typical phone
            focal length (:data:`TYPICAL_FOCAL_RATIO` of the longer side).
        focal_length: Fixed focal length [input units].
        principal_point: (2,) [input units]; default image centre or (0, 0).
        world_keypoints: (M, 14, 3) BlazePose world keypoints of the cluster
            members [m]; required by ``"blazepose"``. Members with a missing
            keypoint are skipped.
        world_up: The vertical of ``world_keypoints``: (0, 0, 1) for the
            viewer-aligned frame of :mod:`humanoid_pose.estimation` (default),
            (0, -1, 0) for raw BlazePose world landmarks (y down).
        humanoid: The model for ``"kinematic"``; default our humanoid.
        noise: Expected 2D noise of ``pose_2d`` (std per coordinate) as a fraction
            of the body's 2D height, e.g. the spread of a cluster's members. The
            kinematic fit weighs its priors in proportion and keeps limbs near the
            image plane, so that noise does not turn into depth. 0 (default):
            exact 2D, which the fit then follows closely.

    Returns:
        The :class:`Pose3D`, with the competing depth-flip solutions.

    Raises:
        InvalidKeypointsError: Wrong shape, infinite values, fewer visible
            keypoints than the method needs, a collapsed pose.
        UnknownNameError: An unknown method or camera model.
    """
    if not (np.isfinite(noise) and 0.0 <= noise < 1.0):
        raise ValueError(f"noise must be a fraction of the body height in [0, 1). Got {noise!r}.")
    name = DEFAULT_METHOD if method == "default" else method
    if name not in METHODS:
        raise UnknownNameError("lifting method", method, METHODS + ("default",))
    u, visible, extent = _validate_2d(pose_2d, 4 if name == "blazepose" else _MIN_VISIBLE)
    if image_size is not None:
        size = np.asarray(image_size, dtype=float)
        if size.shape != (2,) or not (size > 0).all():
            raise ValueError(f"image_size must be (width, height) > 0. Got {image_size!r}.")
        if focal_length is None:
            focal_length = TYPICAL_FOCAL_RATIO * float(size.max())
        if principal_point is None:
            principal_point = size / 2.0
    if camera is None:
        camera = "perspective" if focal_length is not None else "weak-perspective"
    if camera not in CAMERA_MODELS:
        raise UnknownNameError("camera model", camera, CAMERA_MODELS)
    if camera == "perspective" and focal_length is None:
        raise ValueError("A perspective camera needs focal_length or image_size.")
    pp = np.zeros(2) if principal_point is None else np.asarray(principal_point, dtype=float)
    if pp.shape != (2,):
        raise InvalidKeypointsError(f"principal_point must have shape (2,). Got {pp.shape}.")

    if name == "pmp":
        cands = _lift_pmp(u, visible, _as_dictionary(corpus), camera, focal_length, pp, extent)
    elif name == "blazepose":
        if world_keypoints is None:
            raise InvalidKeypointsError(
                "method 'blazepose' needs world_keypoints of shape (M, 14, 3)."
            )
        world = np.array(world_keypoints, dtype=float)
        if world.ndim == 2:
            world = world[None]
        if world.ndim != 3 or world.shape[1:] != (NUM_KEYPOINTS, 3) or len(world) == 0:
            raise InvalidKeypointsError(
                f"world_keypoints must have shape (M, 14, 3). Got {np.shape(world_keypoints)}."
            )
        up = np.asarray(world_up, dtype=float)
        if up.shape != (3,) or not np.linalg.norm(up) > 0:
            raise ValueError(f"world_up must be a non-zero (3,) vector. Got {world_up!r}.")
        cands = _lift_blazepose(u, visible, world, camera, focal_length, pp, extent, up)
    else:
        from humanoid_pose.kinematic_lift import lift_kinematic

        cands = _rank(
            lift_kinematic(
                u, visible, humanoid, camera, focal_length, pp, extent, noise=float(noise)
            )
        )
    best = cands[0]
    return Pose3D(
        keypoints=best.keypoints,
        camera=best.camera,
        reprojection_error=best.reprojection_error,
        reprojection_error_normalized=best.reprojection_error / extent,
        method=name,
        candidates=cands,
        flip_signature=best.flip_signature,
        visible=visible,
        score=best.score,
    )


def flat_lift(pose_2d: npt.ArrayLike, height: float = 1.7) -> np.ndarray:
    """The flat baseline: every keypoint at depth 0, scaled to ``height``.

    Args:
        pose_2d: (14, 2) image keypoints (y down).
        height: Body height [m] the 2D extent is scaled to.

    Returns:
        (14, 3) pose in the body frame of a frontal view: x = depth (0), y = image
        right (the body's left when it faces the camera), z = image up [m],
        centred at the mid-hip point.
    """
    u, _, extent = _validate_2d(pose_2d, 2)
    scale = height / float(np.ptp(u[:, 1][np.isfinite(u[:, 1])]) or extent)
    out = np.zeros((NUM_KEYPOINTS, 3))
    out[:, 1] = u[:, 0] * scale
    out[:, 2] = -u[:, 1] * scale
    return out - 0.5 * (out[_LHIP] + out[_RHIP])
