"""The run report's figures: the paper's figures for one run, and more, as PNG files.

Every figure function is pure: arrays in, a PNG file out (matplotlib's Agg
backend, no display), written to a temporary file beside it and renamed over its
name, so a symlink planted there is replaced, never written through.
:func:`~humanoid_pose.run.html.write_report` assembles them into ``report.html``.

One concept over 300 lines: a dozen figures of one style, each a function of its own.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from humanoid_pose._files import replace_atomically, write_png
from humanoid_pose.skeleton import KEYPOINT_INDEX, PARTS, as_keypoints

__all__ = [
    "BONES",
    "plot_member_views",
    "draw_skeleton",
    "plot_pca",
    "plot_silhouettes",
    "plot_purity",
    "plot_level_poses",
    "contact_sheet",
    "plot_views_3d",
    "plot_balance",
    "save_image",
]

# Segments drawn for a skeleton: the 10 parts plus the shoulder and hip girdles,
# which the parts leave out but which make a drawing read as a body.
BONES: tuple[tuple[str, str], ...] = tuple((p.proximal, p.distal) for p in PARTS) + (
    ("left_shoulder", "right_shoulder"),
    ("left_hip", "right_hip"),
    ("neck", "left_shoulder"),
    ("neck", "right_shoulder"),
)

logger = logging.getLogger(__name__)

_LEFT_COLOUR = (0.15, 0.45, 0.95)
_RIGHT_COLOUR = (0.95, 0.35, 0.15)
_CENTRE_COLOUR = (0.2, 0.7, 0.3)


def _point(keypoints: np.ndarray, name: str) -> np.ndarray:
    if name == "mid_hip":
        return 0.5 * (
            keypoints[KEYPOINT_INDEX["left_hip"]] + keypoints[KEYPOINT_INDEX["right_hip"]]
        )
    return keypoints[KEYPOINT_INDEX[name]]


def _bone_colour(a: str, b: str) -> tuple[float, float, float]:
    if a.startswith("left") or b.startswith("left"):
        return _LEFT_COLOUR
    if a.startswith("right") or b.startswith("right"):
        return _RIGHT_COLOUR
    return _CENTRE_COLOUR


def _figure(**kwargs):
    """A matplotlib Figure drawn by the Agg canvas, outside pyplot: the caller's
    backend (a notebook's inline plots) is left as it is, and nothing is registered
    with pyplot that would have to be closed. Matplotlib is heavy: imported here, by
    the figures only."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def draw_skeleton(
    image_rgb: np.ndarray, keypoints: npt.ArrayLike, thickness: int = 2
) -> np.ndarray:
    """Draw a 2D skeleton on a copy of an image.

    Args:
        image_rgb: RGB uint8 image (H, W, 3).
        keypoints: (14, 2) in [px]; NaN keypoints and their bones are skipped.
        thickness: Line width in [px].

    Returns:
        A new RGB uint8 image (H, W, 3).
    """
    import cv2  # OpenCV is heavy: imported only by the functions that draw or write images.

    kp, _ = as_keypoints(keypoints, dim=2)
    kp = kp[0]
    out = np.ascontiguousarray(image_rgb.copy())
    for a, b in BONES:
        pa, pb = _point(kp, a), _point(kp, b)
        if not (np.isfinite(pa).all() and np.isfinite(pb).all()):
            continue
        colour = tuple(int(255 * c) for c in _bone_colour(a, b))
        cv2.line(
            out,
            tuple(int(v) for v in pa),
            tuple(int(v) for v in pb),
            colour,
            thickness,
            cv2.LINE_AA,
        )
    for p in kp:
        if np.isfinite(p).all():
            cv2.circle(
                out, tuple(int(v) for v in p), thickness + 1, (255, 255, 255), -1, cv2.LINE_AA
            )
    return out


def _plot_skeleton_2d(ax, keypoints: np.ndarray, alpha: float = 1.0, lw: float = 2.0) -> None:
    for a, b in BONES:
        pa, pb = _point(keypoints, a), _point(keypoints, b)
        if np.isfinite(pa).all() and np.isfinite(pb).all():
            ax.plot([pa[0], pb[0]], [pa[1], pb[1]], color=_bone_colour(a, b), lw=lw, alpha=alpha)
    ax.scatter(keypoints[:, 0], keypoints[:, 1], s=8, c="k", alpha=alpha, zorder=3)


def plot_pca(features: npt.ArrayLike, kept: npt.ArrayLike, path: str | Path) -> Path:
    """First three principal components of the features, kept vs discarded (Fig. 4).

    Args:
        features: (N, 28) feature vectors of the plausible poses.
        kept: (N,) boolean mask of the poses in the final cluster.
        path: PNG file to write.

    Returns:
        The path written.
    """
    x = np.asarray(features, dtype=float)
    kept = np.asarray(kept, dtype=bool)
    xc = x - x.mean(axis=0)
    n_comp = min(3, *xc.shape)
    if n_comp > 0 and len(xc) > 1:
        _, _, vt = np.linalg.svd(xc, full_matrices=False)
        pcs = xc @ vt[:n_comp].T
    else:
        pcs = np.zeros((len(xc), n_comp))
    pcs = np.pad(pcs, ((0, 0), (0, 3 - n_comp)))
    fig = _figure(figsize=(5.5, 4.5))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(*pcs[~kept].T, s=6, c="0.6", alpha=0.6, label=f"discarded ({(~kept).sum()})")
    ax.scatter(*pcs[kept].T, s=8, c="tab:blue", alpha=0.9, label=f"final cluster ({kept.sum()})")
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.set_zlabel("PC 3")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_silhouettes(
    kept: Sequence[float], discarded: Sequence[float], threshold: float, path: str | Path
) -> Path:
    """Average silhouette per level, selected and discarded clusters (Fig. 10).

    Args:
        kept: Average silhouette of the selected cluster at each level.
        discarded: Average silhouette of the discarded cluster at each level.
        threshold: The stop threshold (a horizontal line).
        path: PNG file to write.

    Returns:
        The path written.
    """
    fig = _figure(figsize=(5.5, 3.5))
    ax = fig.subplots()
    levels = np.arange(1, len(kept) + 1)
    ax.plot(levels, kept, "o-", label="selected cluster")
    ax.plot(levels, discarded, "s--", label="discarded cluster")
    ax.axhline(threshold, color="k", lw=1, ls=":", label=f"threshold {threshold:g}")
    ax.set_xlabel("clustering level")
    ax.set_ylabel("average silhouette")
    ax.set_ylim(-1.0, 1.0)
    ax.set_xticks(levels)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_purity(
    purity: Sequence[float],
    recall: Sequence[float],
    path: str | Path,
    *,
    final: tuple[float, float] | None = None,
) -> Path:
    """Purity and recall of the kept cluster per level, against ground truth.

    Args:
        purity: Share of each level's kept cluster that is the queried posture.
        recall: Share of the posture's poses in each level's kept cluster.
        path: PNG file to write.
        final: (purity, recall) of the final cluster, drawn after the last level
            (the consensus set), or None.

    Returns:
        The path written.
    """
    fig = _figure(figsize=(5.5, 3.5))
    ax = fig.subplots()
    levels = np.arange(1, len(purity) + 1)
    ax.plot(levels, purity, "o-", label="purity")
    ax.plot(levels, recall, "s--", label="recall")
    ticks, labels = list(levels), [str(x) for x in levels]
    if final is not None:
        x = len(purity) + 1
        ax.plot([x], [final[0]], "o", color="C0", mfc="none", ms=9)
        ax.plot([x], [final[1]], "s", color="C1", mfc="none", ms=9)
        ticks.append(x)
        labels.append("final")
    ax.set_xlabel("clustering level")
    ax.set_ylabel("share")
    ax.set_ylim(0.0, 1.05)
    ax.set_xticks(ticks, labels)
    ax.legend(fontsize=8, loc="lower left")  # Shares are mostly high: the corner is free.
    fig.tight_layout()
    return _save(fig, path)


def plot_level_poses(
    poses: Sequence[np.ndarray], path: str | Path, labels: Sequence[str] | None = None
) -> Path:
    """The approximate pose at every clustering level (Figs. 6-8).

    Args:
        poses: One (14, 2) approximate pose per level, in the normalized box (y down).
        path: PNG file to write.
        labels: One title per pose; defaults to "level k".

    Returns:
        The path written.
    """
    n = max(len(poses), 1)
    cols = min(n, 5)
    rows = int(np.ceil(n / cols))
    fig = _figure(figsize=(2.0 * cols, 2.6 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for i, pose in enumerate(poses):
        ax = axes.ravel()[i]
        _plot_skeleton_2d(ax, np.asarray(pose, dtype=float))
        ax.set_xlim(-0.05, 1.05)
        ax.set_ylim(1.05, -0.05)
        ax.set_aspect("equal")
        ax.set_title(labels[i] if labels else f"level {i + 1}", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def contact_sheet(
    images: Sequence[np.ndarray],
    keypoints: Sequence[np.ndarray | None],
    path: str | Path,
    *,
    tile: int = 160,
    columns: int = 8,
    labels: Sequence[str] | None = None,
) -> Path:
    """A grid of thumbnails, each with its detected skeleton drawn on it.

    Args:
        images: RGB uint8 images of any size.
        keypoints: For each image its (14, 2) skeleton in that image's [px], or None.
        path: PNG file to write.
        tile: Thumbnail side in [px].
        columns: Thumbnails per row.
        labels: Optional caption per thumbnail (drawn at the bottom).

    Returns:
        The path written.
    """
    import cv2  # OpenCV is heavy (see draw_skeleton).

    n = len(images)
    rows = max(1, int(np.ceil(n / columns)))
    sheet = np.full((rows * tile, min(max(n, 1), columns) * tile, 3), 255, np.uint8)
    for i, (img, kp) in enumerate(zip(images, keypoints)):
        drawn = (
            draw_skeleton(img, kp, thickness=max(2, img.shape[1] // 200)) if kp is not None else img
        )
        h, w = drawn.shape[:2]
        s = tile / max(h, w)
        small = cv2.resize(
            drawn, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA
        )
        r, c = divmod(i, columns)
        y0 = r * tile + (tile - small.shape[0]) // 2
        x0 = c * tile + (tile - small.shape[1]) // 2
        sheet[y0 : y0 + small.shape[0], x0 : x0 + small.shape[1]] = small
        if labels:
            cv2.putText(
                sheet,
                labels[i][:22],
                (c * tile + 3, (r + 1) * tile - 5),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.35,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
    return save_image(sheet, path)


def _draw_bones(ax, flat: np.ndarray, label: str | None, **style) -> None:
    """Draw BONES of a (14, 2) projected skeleton; bone colours unless ``style`` sets one."""
    for i, (a, b) in enumerate(BONES):
        pa, pb = _point(flat, a), _point(flat, b)
        colour = style.get("color") or _bone_colour(a, b)
        rest = {k: v for k, v in style.items() if k != "color"}
        ax.plot(
            [pa[0], pb[0]], [pa[1], pb[1]], color=colour, label=label if i == 0 else None, **rest
        )


def plot_views_3d(
    keypoints_3d: npt.ArrayLike,
    path: str | Path,
    *,
    compare: npt.ArrayLike | None = None,
    labels: tuple[str, str] = ("lifted", "compared"),
) -> Path:
    """The 3D skeleton from the front, the side and above (Fig. 9).

    Args:
        keypoints_3d: (14, 3) in [m], body frame (x forward, y left, z up).
        path: PNG file to write.
        compare: Optional second (14, 3) skeleton in the same frame, drawn thin and
            dashed (grey) behind the first.
        labels: Legend names of the two skeletons.

    Returns:
        The path written.
    """
    kp, _ = as_keypoints(keypoints_3d, dim=3)
    kp = kp[0]
    other = None
    if compare is not None:
        other, _ = as_keypoints(compare, dim=3)
        other = other[0]
    views = (
        ("front (looking along -x)", lambda p: (p[..., 1], p[..., 2])),
        ("side (looking along +y)", lambda p: (p[..., 0], p[..., 2])),
        ("top (looking down)", lambda p: (-p[..., 1], p[..., 0])),
    )
    fig = _figure(figsize=(9, 3.6))
    axes = fig.subplots(1, 3)
    both = kp if other is None else np.concatenate([kp, other])
    for ax, (title, proj) in zip(axes, views):
        if other is not None:
            _draw_bones(
                ax, np.stack(proj(other), axis=-1), labels[1], color="0.55", lw=1.2, ls="--"
            )
        u, v = proj(kp)
        _draw_bones(ax, np.stack([u, v], axis=-1), labels[0] if other is not None else None, lw=2)
        ax.scatter(u, v, s=8, c="k", zorder=3)
        # One scale for all three views, so lengths compare across panels.
        ub, vb = proj(both)
        half = 0.55 * max(np.ptp(both, axis=0).max(), 1e-6)
        uc, vc = 0.5 * (ub.min() + ub.max()), 0.5 * (vb.min() + vb.max())
        ax.set_xlim(uc - half, uc + half)
        ax.set_ylim(vc - half, vc + half)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("[m]")
    if other is not None:
        axes[0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return _save(fig, path)


def plot_member_views(
    azimuth_deg: npt.ArrayLike,
    elevation_deg: npt.ArrayLike,
    inlier: npt.ArrayLike,
    path: str | Path,
    *,
    swapped: npt.ArrayLike | None = None,
) -> Path:
    """Where each photo of the cluster was taken from, seen from above the body.

    Angle: the camera's azimuth around the body (0 in front, at the top; +90 on the
    body's left); radius: 90 deg minus the elevation, so photos from above sit
    nearer the centre. Inliers are dots, outliers crosses, swapped-label members
    ringed.

    Args:
        azimuth_deg: (N,) [deg]; NaN for members that were not usable.
        elevation_deg: (N,) [deg].
        inlier: (N,) bool.
        path: PNG file to write.
        swapped: (N,) bool, optional.

    Returns:
        The path written.
    """
    az = np.radians(np.asarray(azimuth_deg, dtype=float))
    radius = 90.0 - np.asarray(elevation_deg, dtype=float)
    keep = np.asarray(inlier, dtype=bool)
    ok = np.isfinite(az) & np.isfinite(radius)
    fig = _figure(figsize=(4.2, 4.2))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")  # The body's front at the top.
    ax.set_theta_direction(1)  # Counter-clockwise: +90 deg (the body's left) to the left.
    ax.scatter(az[ok & keep], radius[ok & keep], s=14, c="tab:blue", label="inlier")
    ax.scatter(az[ok & ~keep], radius[ok & ~keep], s=22, c="tab:red", marker="x", label="outlier")
    if swapped is not None:
        sw = np.asarray(swapped, dtype=bool) & ok
        ax.scatter(
            az[sw],
            radius[sw],
            s=60,
            facecolors="none",
            edgecolors="tab:orange",
            label="labels swapped back",
        )
    ax.set_rlim(0, 120)
    ax.set_rticks([30, 60, 90])
    ax.set_yticklabels(["60", "30", "0"], fontsize=7)
    ax.set_title(
        "Where the photos were taken from\n(front at the top; radius: elevation)", fontsize=9
    )
    ax.legend(fontsize=7, loc="lower right", bbox_to_anchor=(1.15, -0.1))
    fig.tight_layout()
    return _save(fig, path)


def plot_balance(
    time: npt.ArrayLike,
    torso_height: npt.ArrayLike,
    tilt: npt.ArrayLike,
    com_margin: npt.ArrayLike,
    path: str | Path,
    *,
    height_floor: float | npt.ArrayLike | None = None,
    tilt_limit_deg: float | None = None,
    phases: Sequence[tuple[str, float]] = (),
    fell_at: float | None = None,
) -> Path:
    """Torso height, torso tilt and CoM margin over the simulated time.

    Args:
        time: (T,) in [s].
        torso_height: (T,) in [m].
        tilt: (T,) torso tilt from vertical in [rad].
        com_margin: (T,) signed distance of the CoM to the support polygon edge in [m].
        path: PNG file to write.
        height_floor: Height [m] below which the humanoid counts as fallen: one
            value, or (T,) one per sample (a line).
        tilt_limit_deg: Tilt [deg] above which it counts as fallen (a line).
        phases: ``(name, start [s])`` of the motion's phases (marked and named).
        fell_at: Time [s] the humanoid fell, marked in red.

    Returns:
        The path written.
    """
    t = np.asarray(time, dtype=float)
    fig = _figure(figsize=(5.5, 5.5))
    axes = fig.subplots(3, 1, sharex=True)
    axes[0].plot(t, np.asarray(torso_height) * 1.0)
    axes[0].set_ylabel("torso height [m]")
    if height_floor is not None:
        floor = np.broadcast_to(np.asarray(height_floor, dtype=float), t.shape)
        axes[0].plot(t, floor, color="r", ls=":", lw=1)
    axes[1].plot(t, np.degrees(np.asarray(tilt, dtype=float)))
    axes[1].set_ylabel("tilt [deg]")
    if tilt_limit_deg is not None:
        axes[1].axhline(tilt_limit_deg, color="r", ls=":", lw=1)
    axes[2].plot(t, np.asarray(com_margin, dtype=float) * 100.0)
    axes[2].axhline(0.0, color="r", ls=":", lw=1)
    axes[2].set_ylabel("CoM margin [cm]")
    axes[2].set_xlabel("simulated time [s]")
    for k, (name, start) in enumerate(phases):
        for ax in axes:
            ax.axvline(start, color="0.6", lw=0.6)
        axes[0].annotate(
            name,
            (start, 1.0 - 0.12 * (k % 3)),
            xycoords=("data", "axes fraction"),
            fontsize=6,
            va="top",
            color="0.35",
        )
    if fell_at is not None:
        for ax in axes:
            ax.axvline(fell_at, color="r", lw=1.2)
    fig.tight_layout()
    return _save(fig, path)


def save_image(image_rgb: np.ndarray, path: str | Path) -> Path:
    """Write an RGB uint8 image as PNG, creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replace_atomically(path) as tmp:
        if not write_png(image_rgb, tmp):
            raise OSError(f"Could not write {path}.")
    return path


def _save(fig, path: str | Path) -> Path:
    """Write a figure as PNG through a temporary file (a link at ``path`` is replaced)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replace_atomically(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    return path
