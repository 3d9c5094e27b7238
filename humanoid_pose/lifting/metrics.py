"""Errors between 3D poses: MPJPE after similarity or scale alignment."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from humanoid_pose.errors import InvalidKeypointsError

__all__ = ["pa_mpjpe", "procrustes_align", "scale_translation_mpjpe", "similarity_transform"]


def similarity_transform(
    src: npt.ArrayLike, dst: npt.ArrayLike, *, scale: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares similarity taking ``src`` to ``dst`` (Umeyama 1991; no reflection).

    ``dst ~ c R src + t`` point by point, in any dimension D. The one Kabsch/Umeyama
    of the package: :func:`procrustes_align`, the people prior's alignments and the
    skeleton fit's start all use it.

    Args:
        src: (K, D) or (N, K, D) points.
        dst: Same shape.
        scale: Whether to fit the scale ``c`` (else 1).

    Returns:
        ``(R, c, t)``: rotations (D, D) or (N, D, D), scales () or (N,), translations
        (D,) or (N, D).
    """
    p = np.asarray(src, dtype=float)
    g = np.asarray(dst, dtype=float)
    if p.ndim == 2:
        # One point set: the products in the order the callers' own copies had, so
        # their results stay the same to the last bit (the motion that follows a lift
        # is chaotic enough to turn a last-bit change into degrees of tilt).
        ms, md = p.mean(axis=0), g.mean(axis=0)
        pc = p - ms
        u, s, vt = np.linalg.svd(pc.T @ (g - md))
        d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
        flip = np.ones(p.shape[1])
        flip[-1] = d
        rot = vt.T @ np.diag(flip) @ u.T
        if scale:
            var = float((pc * pc).sum())
            c = float(s @ flip) / var if var > 0 else 1.0
            return rot, np.float64(c), md - c * (rot @ ms)
        return rot, np.float64(1.0), md - rot @ ms
    pm, gm = p.mean(axis=1, keepdims=True), g.mean(axis=1, keepdims=True)
    pc, gc = p - pm, g - gm
    h = pc.transpose(0, 2, 1) @ gc  # (N, D, D); matmul: einsum is slow here
    u, s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    s = s.copy()
    s[:, -1] *= d
    vt = vt.copy()
    vt[:, -1] *= d[:, None]
    rot = (u @ vt).transpose(0, 2, 1)  # R = V U^T (applied to column vectors)
    if scale:
        var = (pc * pc).sum(axis=(1, 2))
        c = np.where(var > 0, s.sum(axis=1) / np.where(var > 0, var, 1.0), 1.0)
    else:
        c = np.ones(len(p))
    t = gm[:, 0] - c[:, None] * (pm @ rot.transpose(0, 2, 1))[:, 0]
    return rot, c, t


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
        rot, c, _ = similarity_transform(p, g, scale=scale)
        pr = pc @ rot.transpose(0, 2, 1)
    else:
        pr = pc
        var = (pc * pc).sum(axis=(1, 2))
        trace = (pc * gc).sum(axis=(1, 2))
        c = (
            np.where(var > 0, trace / np.where(var > 0, var, 1.0), 1.0)
            if scale
            else np.ones(len(p))
        )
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
