"""Cameras of the lifting: scaled orthographic (weak perspective) and pinhole.

The camera frame is OpenCV's: x right, y down (image axes), z along the optical
axis away from the camera. ``"weak-perspective"`` (scaled orthographic: every
point is projected at the depth of the body origin) is used for unit-less inputs
such as the clustering's normalized box; ``"perspective"`` (pinhole with a fixed
focal length) when the 2D pose is in pixels of an image of known size or focal
length.

Over CONTRIBUTING.md's 300 lines because it is one concept, the camera of a 2D pose:
the projection model, fitting it to one view or many at once, the view angles of
a rotation and lenses carried into the normalized box.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import optimize
from scipy.spatial.transform import Rotation

from humanoid_pose.errors import InvalidKeypointsError, UnknownNameError

__all__ = [
    "CAMERA_MODELS",
    "NOMINAL_DEPTH",
    "ProjectionCamera",
    "batched_weak_cost",
    "box_lenses",
    "fit_camera",
    "fit_weak_cameras",
    "upright_rotation",
    "view_angles",
    "weak_camera_params",
]

_CAMERA_STEP_TOLERANCE = 1e-12  # Rotation change [entries] at which fit_weak_cameras stops.

CAMERA_MODELS: tuple[str, ...] = ("weak-perspective", "perspective")
NOMINAL_DEPTH = 3.0
"""Body-origin depth [m] assumed when weak perspective leaves it free."""
_CAMERA_ITERATIONS = 200  # Cap of the weak-perspective camera's majorize-minimize loop.
_WARM_ITERATIONS = 8  # The same loop's cap when it starts from the previous camera.


def _check_shape(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if arr.shape != shape:
        raise InvalidKeypointsError(f"{name} must have shape {shape}. Got {arr.shape}.")
    return arr


@dataclass(frozen=True)
class ProjectionCamera:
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

    def replace(self, **changes: Any) -> ProjectionCamera:
        """A copy with some fields changed."""
        fields = dict(
            rotation=self.rotation,
            translation=self.translation,
            focal_length=self.focal_length,
            principal_point=self.principal_point,
            model=self.model,
        )
        fields.update(changes)
        return ProjectionCamera(**fields)


def weak_camera_params(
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
    initial: ProjectionCamera | None = None,
) -> ProjectionCamera:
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
        The fitted :class:`ProjectionCamera`.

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
        rot, scale, t2 = weak_camera_params(x, u - pp)
    else:  # Warm start: a few majorize-minimize steps suffice inside an alternation.
        rot, scale, t2 = weak_camera_params(x, u - pp, initial.rotation, _WARM_ITERATIONS)
    if focal_length is None:
        depth = NOMINAL_DEPTH
        focal = scale * depth
    else:
        focal = float(focal_length)
        depth = focal / scale
    cam = ProjectionCamera(rot, np.array([*(t2 / scale), depth]), focal, pp, "weak-perspective")
    if model == "weak-perspective":
        return cam
    start = initial if initial is not None and initial.model == "perspective" else None
    if start is None:
        # A body must sit in front of the camera: push the depth past its extent.
        extent = np.ptp(x @ rot.T, axis=0)[2] if len(x) > 1 else 0.0
        trans = np.array([*(t2 / scale), max(depth, 1.5 * extent + 0.1)])
        start = ProjectionCamera(rot, trans, focal, pp, "perspective")
    return _refine_perspective(x, u, start)


def _refine_perspective(x: np.ndarray, u: np.ndarray, start: ProjectionCamera) -> ProjectionCamera:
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
    return ProjectionCamera(
        Rotation.from_rotvec(sol.x[:3]).as_matrix(), trans, f, pp, "perspective"
    )


def batched_weak_cost(points: np.ndarray, targets: np.ndarray, iterations: int = 15) -> np.ndarray:
    """Residual of the best scaled orthographic view of each of M poses.

    The loop of :func:`weak_camera_params`, batched over poses.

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


def fit_weak_cameras(
    points_3d: npt.ArrayLike,
    targets: npt.ArrayLike,
    mask: npt.ArrayLike | None = None,
    *,
    iterations: int = 30,
    initial_rotation: npt.ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scaled orthographic cameras of many views at once: ``u ~ s R[:2] X + t``.

    The loop of :func:`weak_camera_params` (SVD start, then majorize-minimize
    with the depth the current camera gives each point), batched over views and
    with missing points masked out.

    Args:
        points_3d: (K, 3) one shape for every view, or (N, K, 3) one per view [m].
        targets: (N, K, 2) image points [input units]; NaN where missing.
        mask: (N, K) bool, points to use (default: the finite targets).
        iterations: Majorize-minimize steps.
        initial_rotation: (N, 3, 3) starting rotations (warm start), optional.

    Returns:
        ``(rotation, scale, translation, rms)``: (N, 3, 3) proper rotations body ->
        camera, (N,) scales [input units per m], (N, 2) offsets [input units] and
        (N,) RMS reprojection distances over the used points [input units] (NaN
        for a view with fewer than 3 points).
    """
    u = np.asarray(targets, dtype=float)
    if u.ndim != 3 or u.shape[2] != 2:
        raise InvalidKeypointsError(f"targets must have shape (N, K, 2). Got {u.shape}.")
    x = np.broadcast_to(np.asarray(points_3d, dtype=float), u.shape[:2] + (3,))
    m = np.isfinite(u).all(axis=2) & np.isfinite(x).all(axis=2)
    if mask is not None:
        m &= np.asarray(mask, dtype=bool)
    w = m.astype(float)
    count = w.sum(axis=1)
    safe = np.maximum(count, 1.0)
    u0 = np.where(m[..., None], u, 0.0)
    x0 = np.where(m[..., None], x, 0.0)
    xm = np.einsum("nk,nkd->nd", w, x0) / safe[:, None]
    um = np.einsum("nk,nkd->nd", w, u0) / safe[:, None]
    xc = (x0 - xm[:, None]) * w[..., None]
    uc = (u0 - um[:, None]) * w[..., None]
    var = np.maximum(np.einsum("nki,nki->n", xc, xc), 1e-300)
    if initial_rotation is None:
        left, _, vt = np.linalg.svd(np.einsum("nki,nkj->nij", uc, xc))
        r2 = left @ vt[:, :2]
        rot = np.concatenate([r2, np.cross(r2[:, 0], r2[:, 1])[:, None]], axis=1)
    else:
        rot = np.array(initial_rotation, dtype=float).reshape(len(u), 3, 3)
    proj = np.einsum("nij,nkj->nki", rot[:, :2], xc)
    scale = np.einsum("nki,nki->n", proj, uc) / np.maximum(
        np.einsum("nki,nki->n", proj, proj), 1e-300
    )
    scale = np.maximum(scale, 1e-12)
    for _ in range(iterations):
        depth = scale[:, None] * (xc @ rot[:, 2, :, None])[..., 0]  # matmul: small, many
        full = np.concatenate([uc, depth[..., None]], axis=2)
        left, sv, vt = np.linalg.svd(full.transpose(0, 2, 1) @ xc)
        d = np.sign(np.linalg.det(left @ vt))
        left[:, :, 2] *= d[:, None]
        previous, rot = rot, left @ vt
        scale = np.maximum((sv[:, 0] + sv[:, 1] + d * sv[:, 2]) / var, 1e-12)
        if np.abs(rot - previous).max() < _CAMERA_STEP_TOLERANCE:
            break  # Converged: further steps change the cameras by rounding only.
    trans = um - scale[:, None] * np.einsum("nij,nj->ni", rot[:, :2], xm)
    resid = scale[:, None, None] * np.einsum("nij,nkj->nki", rot[:, :2], xc) - uc
    rms = np.sqrt(np.einsum("nki,nki->n", resid, resid) / safe)
    rms[count < 3] = np.nan
    return rot, scale, trans, rms


def upright_rotation(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """The rotation body -> camera of a level camera looking at the body's origin.

    Args:
        azimuth_deg: Where the camera stands around the body [deg]: 0 in front
            (+x), +90 on the body's left (+y).
        elevation_deg: Its height angle seen from the origin [deg], positive above.

    Returns:
        (3, 3) rotation; camera frame x right, y down, z along the optical axis.
        :func:`view_angles` is its inverse.
    """
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    where = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    z = -where
    x = np.cross(z, [0.0, 0.0, 1.0])
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise ValueError(f"A camera straight above or below has no level. Got {elevation_deg!r}.")
    x /= norm
    return np.stack([x, np.cross(z, x), z])


def view_angles(rotation: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and elevation [deg] of cameras seen from the body (see :func:`upright_rotation`).

    Args:
        rotation: (3, 3) or (N, 3, 3) rotations body -> camera.

    Returns:
        ``(azimuth, elevation)`` [deg], floats or (N,) arrays.
    """
    rot = np.asarray(rotation, dtype=float)
    # The camera looks along its +z, R[2] in the body frame; it sits on the other side.
    where = -rot[..., 2, :]
    azimuth = np.degrees(np.arctan2(where[..., 1], where[..., 0]))
    elevation = np.degrees(np.arcsin(np.clip(where[..., 2], -1.0, 1.0)))
    return azimuth, elevation


def box_lenses(
    keypoints_px: npt.ArrayLike,
    image_sizes: npt.ArrayLike,
    focal_lengths: npt.ArrayLike,
    mirrored: npt.ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Each photo's lens in the normalized box units of its pose.

    :func:`~humanoid_pose.skeleton.normalize` maps a pose's keypoint box to the
    unit square (uniform scale, a shift), and mirror alignment reflects it about
    x = 0.5; both keep a pinhole image a pinhole image, with the focal length
    scaled and the principal point moved alike. This gives those, so that the
    normalized members of a cluster can still be fitted as the perspective
    photos they are (:func:`~humanoid_pose.lifting.lift_views`).

    Args:
        keypoints_px: (N, 14, 2) the poses as detected [px], NaN where missing.
        image_sizes: (N, 2) (width, height) [px] of their images; the principal
            point is taken at the image centre.
        focal_lengths: (N,) or one focal length [px].
        mirrored: (N,) bool, poses mirrored by the alignment (default none).

    Returns:
        ``(focal, principal)``: (N,) focal lengths and (N, 2) principal points in
        normalized box units.

    Raises:
        InvalidKeypointsError: On wrong shapes or a pose without a finite extent.
    """
    kp = np.asarray(keypoints_px, dtype=float)
    if kp.ndim != 3 or kp.shape[1:] != (14, 2):
        raise InvalidKeypointsError(f"keypoints_px must have shape (N, 14, 2). Got {kp.shape}.")
    n = len(kp)
    size = _check_shape("image_sizes", np.asarray(image_sizes, dtype=float), (n, 2))
    focal = np.array(np.broadcast_to(np.asarray(focal_lengths, dtype=float), (n,)))
    flip = np.zeros(n, bool) if mirrored is None else np.asarray(mirrored, dtype=bool)
    _check_shape("mirrored", flip, (n,))
    finite = np.isfinite(kp).all(axis=2)
    with np.errstate(invalid="ignore"):
        lo = np.nanmin(np.where(finite[..., None], kp, np.nan), axis=1)
        hi = np.nanmax(np.where(finite[..., None], kp, np.nan), axis=1)
    extent = (hi - lo).max(axis=1)
    if not (np.isfinite(extent).all() and (extent > 0).all()):
        raise InvalidKeypointsError("Every pose needs a finite, non-zero keypoint extent.")
    principal = (size / 2.0 - 0.5 * (lo + hi)) / extent[:, None] + 0.5
    principal[flip, 0] = 1.0 - principal[flip, 0]
    return focal / extent, principal
