"""Affine structure from motion of a cluster's member photos (the shape, no skeleton).

Every member is a scaled orthographic view of one 3D shape. The centred member
matrix is factorized (Tomasi & Kanade 1992) and upgraded to metric by asking
each member's two camera rows to be orthogonal and of equal length, on random
samples of members as in RANSAC, so that another posture cannot bend it; then
cameras and shape alternate (affine bundle adjustment) with redescending member
weights, and members whose left/right labels are swapped are found.
Shapes are in member extents (each member's 2D pose over its longest side).
"""

from __future__ import annotations

import numpy as np

from humanoid_pose.lifting.camera import fit_weak_cameras
from humanoid_pose.skeleton import MIRROR_PERMUTATION, NUM_KEYPOINTS

__all__ = [
    "TRUNCATION",
    "affine_bundle_adjustment",
    "affine_factorization",
    "consensus_factorization",
    "member_weights",
    "photo_up",
    "solve_shape",
    "swapped_members",
    "typical_residual",
]

_ALTERNATIONS = 40  # Camera/shape alternations of the affine bundle adjustment.
_WEIGHT_SCALE = 1.5  # Scale of the member weights, in typical member residuals.
_SWAP_GAIN = 0.7  # Swapped labels are adopted when they cut a member's residual below this share.
_DAMPING = 1e-6  # Ridge that keeps a keypoint seen from one direction only where it was.
_PLANAR = 1.5  # Third singular value below this many noise edges: a planar shape.
_MIN_GRAM = 1e-3  # Smallest eigenvalue ratio of the metric upgrade's Gram matrix.
_SAMPLE_SIZE = 5  # Members per random sample of the consensus start (RANSAC).
_SAMPLES = 40  # Random samples drawn.
TRUNCATION = 2.0  # A member's residual counts up to this many noise levels in a score.


def affine_factorization(un: np.ndarray, mask: np.ndarray, floor: float) -> np.ndarray | None:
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


def consensus_factorization(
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
    cap = TRUNCATION * floor * np.sqrt(2.0)
    best, best_cost = None, np.inf
    for sample in samples:
        sel = np.zeros(len(un), dtype=bool)
        sel[full[sample]] = True
        shape = affine_factorization(
            np.where(sel[:, None, None], un, np.nan), mask & sel[:, None], floor
        )
        if shape is None:
            continue
        _, _, _, rms = fit_weak_cameras(shape, un, mask, iterations=15)
        ok = np.isfinite(rms) & (prior > 0)
        cost = float(np.sum(prior[ok] * np.minimum(rms[ok], cap) ** 2))
        if cost < best_cost:
            best, best_cost = shape, cost
    return best


def solve_shape(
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


def typical_residual(residual: np.ndarray, prior: np.ndarray, floor: float) -> float:
    """The typical member residual (their median), floored by the expected noise."""
    ok = np.isfinite(residual) & (prior > 0)
    return max(float(np.median(residual[ok])), floor)


def member_weights(residual: np.ndarray, prior: np.ndarray, floor: float) -> np.ndarray:
    """Geman-McClure weights of the members from their residuals.

    Redescending: a member three times as far off as the typical one counts
    about 4 % as much, so a third of the cluster being another posture does not
    bend the shape (a Cauchy weight would still give it a fifth of the say).
    """
    ok = np.isfinite(residual) & (prior > 0)
    scale = _WEIGHT_SCALE * typical_residual(residual, prior, floor)
    out = np.zeros_like(residual)
    out[ok] = prior[ok] / (1.0 + (residual[ok] / scale) ** 2) ** 2
    return out


def affine_bundle_adjustment(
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
        weights = member_weights(rms, prior, floor)
        new = solve_shape((rot, scale, trans), un, mask, weights, shape)
        step = float(np.abs(new - shape).max())
        shape = new
        if step < 1e-6:
            break
    rot, scale, trans, rms = fit_weak_cameras(shape, un, mask, iterations=10, initial_rotation=rot)
    return shape, (rot, scale, trans), rms, member_weights(rms, prior, floor)


def swapped_members(
    shape: np.ndarray, un: np.ndarray, mask: np.ndarray, rms: np.ndarray
) -> np.ndarray:
    """Members whose left/right labels, swapped back, explain them much better."""
    swapped_u = un[:, MIRROR_PERMUTATION]
    swapped_m = mask[:, MIRROR_PERMUTATION]
    _, _, _, rms_s = fit_weak_cameras(shape, swapped_u, swapped_m)
    ok = np.isfinite(rms) & np.isfinite(rms_s)
    return ok & (rms_s < _SWAP_GAIN * rms)


def photo_up(rot: np.ndarray, weights: np.ndarray) -> np.ndarray:
    # Photos are taken upright: each camera's image "up" (-y) is the world's up.
    up = -(weights[:, None] * rot[:, 1]).sum(axis=0)
    return up / max(np.linalg.norm(up), 1e-12)
