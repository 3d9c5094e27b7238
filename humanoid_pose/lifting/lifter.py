"""Lifting one 2D pose to a 3D skeleton: the entry point and the flat baseline.

A monocular 2D pose is ambiguous in depth: every limb may point towards or away
from the camera. :func:`lift` resolves the ambiguity with a prior (the
humanoid's kinematics, or a dictionary learnt from 3D poses) and says how sure
it is by returning the competing solutions. Methods: ``"kinematic"``
(:mod:`~humanoid_pose.lifting.kinematic`), ``"pmp"``
(:mod:`~humanoid_pose.lifting.pmp`) and the ``"blazepose"`` baseline
(:mod:`~humanoid_pose.lifting.blazepose`). Measured accuracy is printed by
``benchmarks/bench_lifting.py`` and kept in ``docs/lifting.md``.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from humanoid_pose.errors import InvalidKeypointsError, UnknownNameError
from humanoid_pose.lifting.blazepose import lift_blazepose
from humanoid_pose.lifting.camera import CAMERA_MODELS, fit_camera
from humanoid_pose.lifting.frames import LHIP, RHIP, flip_signature, recanonicalize
from humanoid_pose.lifting.kinematic import lift_kinematic
from humanoid_pose.lifting.pmp import PoseDictionary, as_dictionary, lift_pmp
from humanoid_pose.lifting.results import METHODS, LiftCandidate, Pose3D, rank_candidates
from humanoid_pose.skeleton import KEYPOINTS, NUM_KEYPOINTS, as_keypoints

if TYPE_CHECKING:
    from humanoid_pose.robot.humanoid import Humanoid

__all__ = [
    "DEFAULT_METHOD",
    "DEFAULT_NOISE",
    "TYPICAL_FOCAL_RATIO",
    "flat_lift",
    "lift",
    "validate_2d",
    "validate_noise",
]

DEFAULT_METHOD = "kinematic"
"""The method ``lift(method="default")`` runs; see :func:`lift` for why."""

DEFAULT_NOISE = 0.01
"""The 2D noise :func:`lift` assumes when told none, as a fraction of the body's 2D
height. Keypoints are never exactly a projection of our humanoid: another
person's proportions, another estimator's keypoint conventions and the
detector's error all differ from it by about this much, and a fit told the 2D
is exact turns that difference into depth. ``docs/lifting.md`` has the
benchmark's figures for 0, 0.5, 0.75 and 1 %. Pass 0 for exact projections of
the humanoid itself."""

TYPICAL_FOCAL_RATIO = 0.8
"""Focal length of a typical phone main camera (about 26 mm equivalent) as a
fraction of the image's longer side, used when only ``image_size`` is given."""

logger = logging.getLogger(__name__)

MIN_VISIBLE = 8  # Fewest visible keypoints PMP and the kinematic fit accept.
_COLLAPSE_RATIO = 1e-3  # Below this ratio of the 2D singular values the pose is a line.
_FALLBACK_FLOOR = 0.01  # Reprojection RMS (x 2D extent) above which exact 2D falls back to flat.
_FALLBACK_PER_NOISE = 3.0  # The same limit per unit of told 2D noise (the RMS grows with it).


def validate_noise(noise: object, name: str = "noise") -> float:
    """``noise`` as a float fraction of the body height in [0, 1), or a clear error.

    Raises:
        ValueError: On a value outside [0, 1), NaN, or one that is not a number.
    """
    try:
        value = float(noise)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        value = float("nan")
    if not 0.0 <= value < 1.0:  # NaN compares False.
        raise ValueError(f"{name} must be a fraction of the body height in [0, 1). Got {noise!r}.")
    return value


def validate_2d(pose_2d: npt.ArrayLike, min_visible: int) -> tuple[np.ndarray, np.ndarray, float]:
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
    noise: float = DEFAULT_NOISE,
) -> Pose3D:
    """Lift one 2D pose to a 3D skeleton.

    ``method="default"`` runs :data:`DEFAULT_METHOD`, the kinematic fit: it
    was the most accurate method in ``benchmarks/bench_lifting.py`` (figures in
    ``docs/lifting.md``) and takes other people's proportions. Its candidates
    after the first are configurations the humanoid can nearly hold; the first,
    returned, is their mean weighted by posterior probability. When the best
    solution reprojects badly (the skeleton cannot take the shape it is shown)
    the lift falls back to the flat pose, says so in :attr:`Pose3D.fallback` and
    logs a warning.

    Args:
        pose_2d: (14, 2) keypoints, image y down, in [px] or normalized box units;
            NaN rows are missing keypoints.
        method: ``"default"``, ``"pmp"``, ``"kinematic"`` or ``"blazepose"``.
        corpus: 3D poses (M, 14, 3) [m], a path to an ``.npz`` holding such an
            array, or a prebuilt :class:`PoseDictionary`; default: the corpus
            sampled from the humanoid's kinematics (:mod:`humanoid_pose.lifting.corpus`).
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
            viewer-aligned frame of :mod:`humanoid_pose.images.estimation` (default),
            (0, -1, 0) for raw BlazePose world landmarks (y down).
        humanoid: The model for ``"kinematic"``; default our humanoid.
        noise: Expected 2D noise of ``pose_2d`` (std per coordinate) as a fraction
            of the body's 2D height, e.g. the spread of a cluster's members. The
            kinematic fit weighs its priors in proportion and keeps limbs near the
            image plane, so that noise does not turn into depth. Default
            :data:`DEFAULT_NOISE` (1 %): what another body or estimator differs
            from our humanoid by; 0: exact 2D, which the fit then follows closely
            (projections of the humanoid itself).

    Returns:
        The :class:`Pose3D`, with the competing depth-flip solutions; ``method``
        is ``"flat"`` where the kinematic fit fell back to the flat pose.

    Raises:
        InvalidKeypointsError: Wrong shape, infinite values, fewer visible
            keypoints than the method needs, a collapsed pose.
        UnknownNameError: An unknown method or camera model.
    """
    noise = validate_noise(noise)
    name = DEFAULT_METHOD if method == "default" else method
    if name not in METHODS:
        raise UnknownNameError("lifting method", method, METHODS + ("default",))
    u, visible, extent = validate_2d(pose_2d, 4 if name == "blazepose" else MIN_VISIBLE)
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
        cands = lift_pmp(u, visible, as_dictionary(corpus), camera, focal_length, pp, extent)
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
        cands = lift_blazepose(u, visible, world, camera, focal_length, pp, extent, up)
    else:
        cands = rank_candidates(
            lift_kinematic(
                u, visible, humanoid, camera, focal_length, pp, extent, noise=float(noise)
            )
        )
    best = cands[0]
    fallback = None
    assumed = noise if name == "kinematic" else None  # The others take no noise.
    if name == "kinematic":
        limit = max(_FALLBACK_FLOOR, _FALLBACK_PER_NOISE * float(noise))
        error = best.reprojection_error / extent
        if error > limit:
            fallback = (
                f"The kinematic fit reprojects with an RMS error of {error:.1%} of the 2D "
                f"pose's extent (limit {limit:.1%}): the humanoid cannot take the shape it "
                "is shown. The flat pose is returned; the fit's solutions follow it in "
                "candidates."
            )
            logger.warning("lift: %s", fallback)
            best = _flat_candidate(u, visible, best, camera, focal_length, pp)
            cands = (best, *cands)
            name = "flat"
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
        fallback=fallback,
        noise=assumed,
    )


def _flat_candidate(
    u: np.ndarray,
    visible: np.ndarray,
    fitted: LiftCandidate,
    camera: str,
    focal_length: float | None,
    principal_point: np.ndarray,
) -> LiftCandidate:
    """The flat pose as a candidate, with its camera.

    Keypoints missing from the 2D take the image position the fitted solution
    gives them, so the flat pose is complete.
    """
    filled = np.where(visible[:, None], u, fitted.camera.project(fitted.keypoints))
    flat = flat_lift(filled)
    cam = fit_camera(
        flat[visible],
        u[visible],
        model=camera,
        focal_length=focal_length,
        principal_point=principal_point,
    )
    pose, cam = recanonicalize(flat, cam)
    error = float(np.sqrt(np.mean(np.sum((cam.project(pose[visible]) - u[visible]) ** 2, axis=1))))
    extent = float(np.ptp(u[visible], axis=0).max())
    return LiftCandidate(pose, cam, error / extent, error, flip_signature(pose, cam))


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
    u, _, extent = validate_2d(pose_2d, 2)
    scale = height / float(np.ptp(u[:, 1][np.isfinite(u[:, 1])]) or extent)
    out = np.zeros((NUM_KEYPOINTS, 3))
    out[:, 1] = u[:, 0] * scale
    out[:, 2] = -u[:, 1] * scale
    return out - 0.5 * (out[LHIP] + out[RHIP])
