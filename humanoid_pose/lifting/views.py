"""One 3D pose from many photographs of a posture (multi-view lifting).

The final cluster of the consensus step holds many photographs of one posture,
taken from different sides. Averaging them into one 2D pose (the paper's
approximate pose) and lifting that single view leaves depth to priors; the
views that the average throws away are what resolves it, the way two cameras
triangulate a point. :func:`lift_views` fits one 3D skeleton and one camera per
member so that every member is explained:

1. **Free shapes** (:mod:`~humanoid_pose.lifting.affine`): every member is a
   scaled orthographic view of one 3D shape. Factorizations of random samples of
   members (Tomasi & Kanade 1992, with a metric upgrade), the plain one and a
   flat start seed an affine bundle adjustment with redescending member
   weights; members whose left/right labels are swapped (a detector error, not
   a mirrored image) are found and swapped back. The single-view lift of the
   approximate pose is one more start.
2. **The humanoid's skeleton** (:mod:`~humanoid_pose.lifting.skeleton_fit`):
   affine views cannot tell a shape from its mirror image in depth, so the
   humanoid is fitted to each start and to its reflection, joint angles within
   their limits and segment lengths free within human ranges, by bundle
   adjustment of every member's 2D keypoints through its own camera; anatomy
   (knees and elbows do not bend backwards) and the priors rank the fits, and
   fits the views cannot tell apart go to the one nearer the single-view lift.
   Given the members' lenses, this fit sees them as the pinhole photos they are
   (each focal length under a prior, the distance free): photos from 2-4 m are
   not scaled orthographic views, and fitted as such a T-pose's nearer, larger
   arm is explained by twisting the body. Starts are screened on up to 40
   members; the winner is refined on all.

Inputs are the members' 2D keypoints (N, 14, 2), image y down, in normalized box
units (as the clustering gives them) or pixels, NaN where missing, already
brought to one handedness (:func:`~humanoid_pose.consensus.mirror_alignment.align_mirror_images`).

Over CONTRIBUTING.md's 300 lines because it is one procedure: validation, the free
shapes, the skeleton fits of each start and its reflection, the choice between them
and the per-member report are the steps of :func:`lift_views` and nothing else
calls them.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from threadpoolctl import threadpool_limits

from humanoid_pose.errors import InvalidKeypointsError, UnknownNameError
from humanoid_pose.lifting.affine import (
    TRUNCATION,
    affine_bundle_adjustment,
    affine_factorization,
    consensus_factorization,
    member_weights,
    photo_up,
    swapped_members,
    typical_residual,
)
from humanoid_pose.lifting.camera import (
    CAMERA_MODELS,
    NOMINAL_DEPTH,
    ProjectionCamera,
    fit_camera,
    fit_weak_cameras,
    view_angles,
)
from humanoid_pose.lifting.frames import canonicalize, flip_signature
from humanoid_pose.lifting.lifter import TYPICAL_FOCAL_RATIO, lift, validate_noise
from humanoid_pose.lifting.metrics import pa_mpjpe
from humanoid_pose.lifting.results import LiftCandidate, MemberViews, Pose3D
from humanoid_pose.lifting.skeleton_fit import (
    NOISE_FLOOR,
    HumanoidViewsFit,
    MemberLenses,
    nearest_corpus_joints,
    upright_prior,
)
from humanoid_pose.robot.humanoid import Humanoid
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.skeleton import MIRROR_PERMUTATION, NUM_KEYPOINTS

__all__ = ["lift_views"]

logger = logging.getLogger(__name__)

_EFFECTIVE_MEMBERS = 30.0  # The most members' worth of evidence a cluster carries.
_MIN_KEYPOINTS = 8  # Fewest visible keypoints a member needs to take part.
_OUTLIER_RATIO = 2.0  # Members beyond this many typical residuals are outliers.
_CORPUS_STARTS = 3  # Starts of the 3D fit from the nearest corpus configurations...
_FITTED_STARTS = 2  # ...of which the best this many (by their cost as they are) are fitted.
_PRIOR_NOISE = 0.02  # The 2D noise at which the pull towards the single-view lift is full.
_SCREEN = 40  # Members the starts are screened on, beyond which they are a subset.
_START_TILT = 6.0  # Elevation [deg] added to the cameras the skeleton's fit starts from.
_TIE = 5.0  # Fits whose costs differ by less than this (in noise units squared)...
_TIE_SHARE = 0.002  # ...or this share of the best cost are a tie.
_RIVAL_DISTANCE = 0.03  # A fit this far [m, mean keypoint] from the chosen is a rival.
# A rival costing at most this share more than the pose leaves it undecided. On
# bench_views' target row (scaled orthographic) both random poses lifted > 100 mm off
# had theirs within 1.7 %, and 4 of the 5 other bodies lifted > 50 mm off within 3 %;
# correct poses with a rival that near occur too (a reflection anatomy allows), so
# this says "undecided", not "wrong".
_AMBIGUOUS_SHARE = 0.03
# ...and at least this far from it [m, PA-MPJPE]: twice the 25 mm the views are meant
# to reach; a nearer rival is the fit's ordinary uncertainty (joints of people
# holding a posture a little otherwise), not two different poses.
_AMBIGUOUS_DISTANCE = 0.05
_SAME_SHAPE = 0.01  # Free shapes closer than this share of their size are one.
_FLAT_DEPTH = 0.05  # A shape shallower than this share of its height has no reflection.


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
    lens: MemberLenses | None  # the members' fitted lenses (pinhole members)

    def scored(self, prior: np.ndarray, sigma: float) -> _SkeletonFit:
        """This fit with its cost: member residuals in units of ``sigma``, truncated.

        The truncation is what makes the fits comparable: a fit that bends the
        skeleton to explain another posture's photo gains at most the cap of that
        one member, while it pays for the bending on every other.
        """
        ok = np.isfinite(self.rms) & (prior > 0)
        counts = 2.0 * self.source.mask.sum(axis=1)
        data = np.sum(
            prior[ok] * counts[ok] * np.minimum((self.rms[ok] / sigma) ** 2, TRUNCATION**2)
        )
        return dataclasses.replace(self, cost=float(data + self.prior_cost))


def _per_member(value, shape: tuple[int, ...], name: str, what: str) -> np.ndarray:
    """``value`` as one entry per member (broadcast), or a clear error."""
    try:
        return np.array(np.broadcast_to(np.asarray(value, dtype=float), shape))
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be {what}, one for all members or one per member "
            f"(shape {shape}). Got shape {np.shape(value)}."
        ) from None


def _swap_back(
    un: np.ndarray, mask: np.ndarray, swapped: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Copies of the members and their visibility with the swapped ones' labels swapped back."""
    un_s, mask_s = un.copy(), mask.copy()
    un_s[swapped] = un[swapped][:, MIRROR_PERMUTATION]
    mask_s[swapped] = mask[swapped][:, MIRROR_PERMUTATION]
    return un_s, mask_s


def _free_shapes(
    un: np.ndarray, mask: np.ndarray, prior: np.ndarray, floor: float
) -> list[_FreeShape]:
    """Shapes that explain the members, from a robust, a plain and a flat start."""
    starts = [
        consensus_factorization(un, mask, prior, floor),
        affine_factorization(un, mask, floor),
    ]
    flat = np.nanmedian(np.where(mask[..., None], un, np.nan)[prior > 0], axis=0)
    starts.append(np.column_stack([np.nan_to_num(flat), np.zeros(NUM_KEYPOINTS)]))
    out: list[_FreeShape] = []
    for start in starts:
        if start is None:
            continue
        shape, cams, rms, w = affine_bundle_adjustment(start, un, mask, prior, floor)
        fix = swapped_members(shape, un, mask, rms)
        un_s, mask_s = _swap_back(un, mask, fix)
        if fix.any():
            shape, cams, rms, w = affine_bundle_adjustment(shape, un_s, mask_s, prior, floor)
        scale = float(np.ptp(shape[:, :2], axis=0).max()) or 1.0
        if any(
            pa_mpjpe(shape, o.shape) < _SAME_SHAPE * scale and (fix == o.swapped).all() for o in out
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
    fix = swapped_members(shape, un, mask, rms)
    un_s, mask_s = _swap_back(un, mask, fix)
    if fix.any():
        rot, scale, trans, rms = fit_weak_cameras(shape, un_s, mask_s)
    return _FreeShape(
        shape, (rot, scale, trans), rms, member_weights(rms, prior, floor), fix, un_s, mask_s
    )


def _skeleton_fit(
    fitter: HumanoidViewsFit,
    free: _FreeShape,
    prior: np.ndarray,
    floor: float,
    reflect: bool,
    lens: MemberLenses | None,
) -> _SkeletonFit | None:
    """Fit the humanoid to a free shape in 3D, then to every member's 2D keypoints."""
    h = fitter.h
    up = photo_up(free.cameras[0], free.weights)
    body, rot_body, origin = canonicalize(free.shape, up=up)
    span = float(np.ptp(body[:, 2])) or 1.0
    if reflect and np.ptp(body[:, 0]) < _FLAT_DEPTH * span:
        return None  # A flat shape is its own reflection.
    # Member extents -> metres: the humanoid's standing height sets the scale.
    metres = fitter.height / span
    refl = np.diag([-1.0 if reflect else 1.0, 1.0, 1.0])
    target = body @ refl * metres
    starts = [fitter.q0, *nearest_corpus_joints(h, target, _CORPUS_STARTS)]
    starts = sorted((fitter.start(q, target) for q in starts), key=fitter.cost_3d(target))
    params = min((fitter.fit_3d(target, s) for s in starts[:_FITTED_STARTS]), key=lambda f: f[1])[0]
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
    params, cams, rms, weights, logdet, fitted_lens, lens_cost = fitter.bundle_adjust(
        params, (rot, scale, trans), free.un, free.mask, prior, floor, lens=lens
    )
    fixed = float(np.sum(fitter.priors(params) ** 2)) + lens_cost
    fixed += float(np.sum(upright_prior(cams[0], np.sqrt(prior))[0] ** 2))
    fixed += float(np.sum(prior * logdet))
    return _SkeletonFit(np.inf, params, cams, weights, free, reflect, rms, fixed, fitted_lens)


def lift_views(
    poses_2d: npt.ArrayLike,
    *,
    weights: npt.ArrayLike | None = None,
    noise: float = 0.02,
    humanoid: Humanoid | None = None,
    camera: str | None = None,
    focal_length: float | npt.ArrayLike | None = None,
    image_size: tuple[int, int] | npt.ArrayLike | None = None,
    principal_point: npt.ArrayLike | None = None,
    initial: npt.ArrayLike | None = None,
) -> Pose3D:
    """One 3D skeleton that explains every member photograph, each with its own camera.

    Args:
        poses_2d: (N, 14, 2) member poses, image y down, in normalized box units or
            [px]; NaN for missing keypoints; one handedness
            (:func:`~humanoid_pose.consensus.mirror_alignment.align_mirror_images`). Members with
            fewer than 8 visible keypoints are skipped.
        weights: (N,) prior weights of the members (default 1); 0 leaves one out.
        noise: Expected 2D noise of a member (std per coordinate) as a fraction of
            its 2D extent (about the body height); it scales the robust residual
            floor and how much the priors weigh.
        humanoid: The skeleton to fit (default our humanoid).
        camera: ``"weak-perspective"`` (default without a lens) or
            ``"perspective"``: the members are then pinhole views with known focal
            lengths and principal points, each at its own free distance. The free
            shapes are always found with scaled orthographic views; the skeleton's
            bundle adjustment uses the members' lenses, which matters for photos
            taken from 2-4 m: there the near hand of a T-pose seen from 45 deg
            looks 15 % larger than the far one, which scaled orthographic views
            can only explain by twisting the body.
        focal_length: [px] (in the units of ``poses_2d``), one for all members or
            (N,) one each, for ``"perspective"``.
        image_size: (width, height) [px], or (N, 2) one per member: principal
            points at the image centres and, without ``focal_length``, a typical
            phone lens; implies ``"perspective"``.
        principal_point: (2,) or (N, 2) principal points in the units of
            ``poses_2d``, instead of the image centres (e.g. for members in
            normalized box units: :func:`~humanoid_pose.lifting.camera.box_lenses`).
        initial: (14, 3) a 3D pose [m] to start from besides the views' own shapes,
            e.g. the single-view lift of the approximate pose; default: the
            single-view lift (:func:`~humanoid_pose.lifting.lift`) of the members'
            per-keypoint median.

    Returns:
        The :class:`Pose3D` in the body frame [m] (method ``"views"``), its camera the
        inlier member seen most frontally, ``candidates`` the pose and the best fit
        that is another pose (most often its depth reflection; scores from the
        screening), ``members`` the per-member cameras, view angles, residuals,
        inlier and swapped-label flags; ``ambiguity`` says when that other pose,
        at least 50 mm away, explains the members within 3 % of the cost (the
        views then hardly decide between them; also logged as a warning).

    Raises:
        InvalidKeypointsError: Wrong shape, infinite values, fewer than 2 usable members.
        UnknownNameError: An unknown camera model.
    """
    noise = validate_noise(noise)
    u, mask, usable, prior, extent, centre = _validate(poses_2d, weights)
    focal, principal = None, np.zeros((len(u), 2))
    if image_size is not None:
        size = _per_member(image_size, (len(u), 2), "image_size", "(width, height) > 0")
        if not (size > 0).all():
            raise ValueError(f"image_size must be > 0. Got {image_size!r}.")
        principal = size / 2.0
        if focal_length is None:
            focal = TYPICAL_FOCAL_RATIO * size.max(axis=1)
        camera = camera or "perspective"
    if principal_point is not None:
        principal = _per_member(principal_point, (len(u), 2), "principal_point", "(x, y)")
        if not np.isfinite(principal).all():
            raise ValueError(f"principal_point must be finite. Got {principal_point!r}.")
    if focal_length is not None:
        focal = _per_member(focal_length, (len(u),), "focal_length", "> 0")
        if not (np.isfinite(focal).all() and (focal > 0).all()):
            raise ValueError(f"focal_length must be > 0, or (N,) of them. Got {focal_length!r}.")
    camera = camera or ("perspective" if focal is not None else "weak-perspective")
    if camera not in CAMERA_MODELS:
        raise UnknownNameError("camera model", camera, CAMERA_MODELS)
    if camera == "perspective" and focal is None:
        raise ValueError("A perspective camera needs focal_length or image_size.")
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
    floor = max(noise, NOISE_FLOOR)
    lens = None
    if camera == "perspective":
        lens = MemberLenses(focal / safe_extent, (principal - centre) / safe_extent[:, None])

    with threadpool_limits(limits=1, user_api="blas"):
        fitter = HumanoidViewsFit(h, noise)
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
        lens_s = None if lens is None else lens.subset(sub)
        fits = [
            _skeleton_fit(fitter, cand, prior_s, floor, reflect, lens_s)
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
        chosen = min(near, key=lambda r: pa_mpjpe(fitter.keypoints(r.params), initial))
        results = [chosen] + [r for r in results if r is not chosen]
        # The best fit that is another pose (most often the depth reflection).
        kp_chosen = fitter.keypoints(chosen.params)
        rival = next(
            (
                r
                for r in results[1:]
                if pa_mpjpe(fitter.keypoints(r.params), kp_chosen) > _RIVAL_DISTANCE
            ),
            None,
        )
        n_terms = max(float(np.sum(prior_s * 2.0 * chosen.source.mask.sum(axis=1))), 1.0)
        scores = [float(np.sqrt(max(r.cost, 0.0) / n_terms)) for r in (chosen, rival) if r]
        params = chosen.params
        if len(sub) < len(un):
            everyone = _given_shape(fitter.keypoints(params), un, mask, prior, floor)
            cams = everyone.cameras
            params, cams, _, weights, _, fitted_lens, _ = fitter.bundle_adjust(
                params, cams, everyone.un, everyone.mask, prior, floor, lens=lens
            )
            un, mask, swapped = everyone.un, everyone.mask, everyone.swapped
        else:
            un, mask, swapped = chosen.source.un, chosen.source.mask, chosen.source.swapped
            cams, weights, fitted_lens = chosen.cameras, chosen.weights, chosen.lens
        kp = fitter.keypoints(params)
        rot0 = cams[0]  # The bundle adjustment's: converged, where a fresh fit may not be.

    # Report the members against the skeleton that was chosen.
    canon, rot_c, origin_c = canonicalize(kp)
    if lens is None:
        r_fit, scale, trans, rms = fit_weak_cameras(
            kp, un, mask, iterations=10, initial_rotation=rot0
        )
        rot = np.einsum("nij,kj->nik", r_fit, rot_c)  # body frame -> camera: R rot_c^T
        trans = trans + scale[:, None] * np.einsum("nij,j->ni", r_fit[:, :2], origin_c)
    else:
        # The bundle adjustment's pinhole cameras: s, t stand for the distance f / s
        # and the offset (t - p) / s [m] (see HumanoidViewsFit.bundle_adjust).
        r_ba, s_ba, t_ba = cams
        rot = np.einsum("nij,kj->nik", r_ba, rot_c)
        focal = fitted_lens.focal * extent  # [input units]
        offset = np.column_stack(
            [(t_ba - fitted_lens.principal) / s_ba[:, None], fitted_lens.focal / s_ba]
        )
        offset = offset + np.einsum("nij,j->ni", r_ba, origin_c)
        rms = np.full(len(u), np.nan)
    azimuth, elevation = view_angles(rot)
    cams_out: list[ProjectionCamera | None] = []
    for i in range(len(u)):
        if not usable[i]:
            cams_out.append(None)
            azimuth[i] = elevation[i] = rms[i] = np.nan
            continue
        if lens is None:
            # Back to the member's input units: u = extent * un + centre.
            s_in = scale[i] * extent[i]
            t_in = trans[i] * extent[i] + centre[i]
            cams_out.append(
                ProjectionCamera(
                    rot[i], np.array([*(t_in / s_in), NOMINAL_DEPTH]), s_in * NOMINAL_DEPTH
                )
            )
            continue
        cam = ProjectionCamera(rot[i], offset[i], float(focal[i]), principal[i], "perspective")
        cams_out.append(cam)
        seen = u[i][MIRROR_PERMUTATION] if swapped[i] else u[i]
        d = (cam.project(canon) - seen)[mask[i]]
        rms[i] = float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) / extent[i]
    sigma = typical_residual(rms, prior, floor)
    inlier = usable & np.isfinite(rms) & (rms <= _OUTLIER_RATIO * sigma)
    fit_w = np.where(inlier, weights, 0.0)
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
    ambiguity = _ambiguity(candidates)
    if ambiguity is not None:
        logger.warning("lift_views: %s", ambiguity)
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
        noise=noise,
        ambiguity=ambiguity,
    )


def _ambiguity(candidates: list[LiftCandidate]) -> str | None:
    """Why the views do not decide the pose (a rival nearly as good), or None."""
    if len(candidates) < 2:
        return None
    chosen, rival = candidates[0].score ** 2, candidates[1].score ** 2
    gap = (rival - chosen) / max(chosen, np.finfo(float).tiny)
    if not np.isfinite(gap) or gap > _AMBIGUOUS_SHARE:
        return None
    distance = pa_mpjpe(candidates[1].keypoints, candidates[0].keypoints)
    if distance < _AMBIGUOUS_DISTANCE:
        return None
    return (
        f"the views barely decide the pose: another pose {1000.0 * distance:.0f} mm away "
        f"(candidates[1], PA-MPJPE) explains them about as well (cost {100.0 * gap:+.1f} % "
        f"against this one's)"
    )
