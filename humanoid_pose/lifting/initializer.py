"""Fast starts for the kinematic fit: nearest neighbours among projected corpus poses.

A table of 2D views is learnt once from the kinematic corpus
(:func:`~humanoid_pose.lifting.corpus.sample_configurations`) and its mirror
image: every configuration, with a random set of segment-length factors (the
person is not the humanoid), seen orthographically from random directions (all
around the body, from below to well above it, the camera slightly rolled).
A 2D pose's nearest views, compared on the keypoints it shows after removing
their centre and scale, give the fit its starting joint angles, lean,
proportions and camera rotation: a k-nearest-neighbour regressor from 2D to the
fit's parameters, which replaces most of the fit's random restarts.

The table is cached as an ``.npz`` next to the corpus cache
(:func:`~humanoid_pose.lifting.corpus.cache_dir`), keyed by the corpus's
contents and :data:`_VERSION`.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from humanoid_pose.lifting.corpus import cache_dir, sample_configurations
from humanoid_pose.lifting.frames import mirror_3d
from humanoid_pose.robot.humanoid import Humanoid

__all__ = ["ScaleFunction", "StartTable", "joint_mirror", "nearest_starts", "start_table"]

logger = logging.getLogger(__name__)

_VERSION = 1  # Bump when the table's sampling changes, so stale caches are not reused.
_VIEWS = 12  # Views of each configuration (and of its mirror image).
_ELEVATION = (-25.0, 45.0)  # Range of camera elevations [deg], positive above the hips.
_CAMERA_ROLL = 6.0  # Std of the camera's roll about its optical axis [deg].
_LOG_FACTOR_SPREAD = np.log(1.25)  # Segment factors drawn log-uniform within +- this.
_SEED = 20240611  # Seed of the views and factors (fixed: the table is a cache).
_NEAR_DUPLICATE = 0.05  # Neighbours whose normalized 2D is this close to a kept one are skipped.

# Body frame -> camera frame of a frontal camera (image x = body +y, image y = -z).
_FRONT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class StartTable:
    """Projected corpus views and the parameters that made them.

    Attributes:
        joints: (C, J) joint vectors of the configurations (corpus, then mirrors) [rad].
        leans: (C, 2) their root roll and pitch [rad].
        config: (M,) the configuration of each view.
        log_factors: (M, 8) the segment factors (log) of each view, in
            :data:`~humanoid_pose.lifting.kinematic.SEGMENTS` order.
        rotations: (M, 3, 3) body -> camera rotation of each view.
        points: (M, 14, 2) the orthographic projections (unit scale) [m].
    """

    joints: np.ndarray
    leans: np.ndarray
    config: np.ndarray
    log_factors: np.ndarray
    rotations: np.ndarray
    points: np.ndarray

    @property
    def square_norms(self) -> np.ndarray:
        """(M, 14) squared norms of the projected keypoints (computed once)."""
        cached = self.__dict__.get("_square_norms")
        if cached is None:
            cached = np.einsum("mki,mki->mk", self.points, self.points)
            object.__setattr__(self, "_square_norms", cached)
        return cached


def joint_mirror(humanoid: Humanoid) -> tuple[np.ndarray, np.ndarray]:
    """The left/right mirror of a joint vector as ``q_mirrored = q[perm] * sign``.

    Twins swap; midline roll and yaw joints change sign (the axes of a left/right
    pair are mirrored, as in ``models/humanoid.xml``).

    Returns:
        ``(perm, sign)``, both (J,).
    """
    names = humanoid.joint_names
    index = {n: i for i, n in enumerate(names)}

    def twin(n: str) -> str:
        if n.startswith("left_"):
            return "right_" + n[5:]
        if n.startswith("right_"):
            return "left_" + n[6:]
        return n

    perm = np.array([index.get(twin(n), i) for i, n in enumerate(names)])
    sign = np.array(
        [
            -1.0 if not n.startswith(("left_", "right_")) and n.endswith(("_x", "_z")) else 1.0
            for n in names
        ]
    )
    return perm, sign


ScaleFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Segment scaling of many poses: (M, 14, 3) poses [m], (M, S) factors -> (M, 14, 3)."""


def _build(humanoid: Humanoid, scale: ScaleFunction, n_segments: int) -> StartTable:
    qpos, poses = sample_configurations(humanoid)
    lo, hi = humanoid.joint_ranges[:, 0], humanoid.joint_ranges[:, 1]
    joints = np.clip(qpos[:, humanoid.qpos_adr], lo, hi)
    adr = humanoid.root_qpos_adr
    leans = Rotation.from_quat(qpos[:, adr + 3 : adr + 7], scalar_first=True).as_euler("xyz")[:, :2]
    perm, sign = joint_mirror(humanoid)
    joints = np.concatenate([joints, np.clip(joints[:, perm] * sign, lo, hi)])
    leans = np.concatenate([leans, leans * [-1.0, 1.0]])
    poses = np.concatenate([poses, mirror_3d(poses)])
    n_config = len(poses)

    rng = np.random.default_rng(_SEED)
    config = np.repeat(np.arange(n_config), _VIEWS)
    m = len(config)
    log_factors = rng.uniform(-_LOG_FACTOR_SPREAD, _LOG_FACTOR_SPREAD, (m, n_segments))
    azimuth = rng.uniform(-180.0, 180.0, m)
    elevation = rng.uniform(*_ELEVATION, m)
    roll = rng.normal(scale=_CAMERA_ROLL, size=m)
    # Camera at an azimuth about z and an elevation above the body, looking at it.
    view = Rotation.from_euler("zy", np.column_stack([azimuth, -elevation]), degrees=True)
    tilt = Rotation.from_euler("z", roll[:, None], degrees=True)
    rotations = tilt.as_matrix() @ _FRONT @ view.inv().as_matrix()
    scaled = scale(poses[config], np.exp(log_factors))
    points = np.einsum("mij,mkj->mki", rotations[:, :2], scaled)
    return StartTable(
        joints=joints,
        leans=leans,
        config=config,
        log_factors=log_factors.astype(np.float32),
        rotations=rotations.astype(np.float32),
        points=points.astype(np.float32),
    )


# The key of each humanoid's table, by object: finding it reads the model file and
# the corpus (about 20 ms), once per humanoid and cache folder instead of per lift.
_KEYS: weakref.WeakKeyDictionary[Humanoid, dict[tuple[int, str], str]] = weakref.WeakKeyDictionary()


def _table_path(humanoid: Humanoid, n_segments: int) -> tuple[str, os.PathLike]:
    folder = cache_dir()
    known = _KEYS.setdefault(humanoid, {})
    key = known.get((n_segments, str(folder)))
    if key is None:
        qpos, _ = sample_configurations(humanoid)
        digest = hashlib.sha256(f"{_VERSION}|{n_segments}|{humanoid.joint_names}".encode())
        digest.update(np.ascontiguousarray(qpos).tobytes())
        key = digest.hexdigest()[:16]
        known[(n_segments, str(folder))] = key
    return key, folder / f"starts_{humanoid.name}_{key}.npz"


_TABLES: dict[str, StartTable] = {}
_LOCK = threading.Lock()


def start_table(
    humanoid: Humanoid, scale: ScaleFunction, n_segments: int, *, cache: bool = True
) -> StartTable:
    """The start table of a humanoid: built at first use, then read from the cache.

    Args:
        humanoid: The model whose corpus is projected.
        scale: The fit's segment scaling, batched
            (:func:`~humanoid_pose.lifting.kinematic.scale_segments_batch`).
        n_segments: Number of segment groups ``scale`` takes.
        cache: Read and write the on-disk cache.

    Returns:
        The :class:`StartTable` (also kept in memory for the process).
    """
    with _LOCK:
        key, path = _table_path(humanoid, n_segments)
        if key in _TABLES:
            return _TABLES[key]
        table = None
        if cache and os.path.exists(path):
            try:
                with np.load(path, allow_pickle=False) as npz:
                    table = StartTable(**{f: npz[f] for f in StartTable.__dataclass_fields__})
            except (OSError, ValueError, KeyError, TypeError):
                logger.warning("Ignoring unreadable cached start table %s.", path)
                table = None
        if table is None:
            table = _build(humanoid, scale, n_segments)
            if cache:
                _write(table, cache_dir() / os.path.basename(path))
        _TABLES[key] = table
        return table


def _write(table: StartTable, out: Path) -> None:
    """Cache the table atomically; a cache that cannot be written costs a rebuild, no more."""
    tmp = out.with_name(out.name + f".{os.getpid()}.tmp.npz")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        # Uncompressed: 20 MB instead of 17, written in 0.02 s instead of 0.7.
        np.savez(tmp, **{f: getattr(table, f) for f in StartTable.__dataclass_fields__})
        os.replace(tmp, out)
    except OSError as err:
        logger.warning(
            "Cannot cache the start table in %s (%s); it is rebuilt next time.", out, err
        )
        with contextlib.suppress(OSError):
            tmp.unlink()


def _normalized(points: np.ndarray) -> np.ndarray:
    """Remove the centre and the RMS radius of (..., V, 2) point sets."""
    centred = points - points.mean(axis=-2, keepdims=True)
    radius = np.sqrt(np.mean(np.sum(centred**2, axis=-1), axis=-1))
    return centred / np.maximum(radius, 1e-12)[..., None, None]


def nearest_starts(
    table: StartTable, pose_2d: np.ndarray, visible: np.ndarray, count: int
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """The table's views nearest to a 2D pose, one per configuration.

    Both the pose and every view are compared on the visible keypoints, each
    centred on its mean and scaled to unit RMS radius, by the squared distance
    ``2 V - 2 <view, pose>``; only the inner product depends on the view, and it
    is computed from the raw views with their visible sums.

    Args:
        table: From :func:`start_table`.
        pose_2d: (14, 2) image points, y down [any units].
        visible: (14,) bool, the keypoints to compare.
        count: How many starts.

    Returns:
        Up to ``count`` tuples ``(joints (J,), lean (2,), log_factors (8,),
        rotation (3, 3))``, nearest first.
    """
    vis = np.asarray(visible, dtype=bool)
    n_vis = int(vis.sum())
    query = np.zeros((len(vis), 2))
    query[vis] = _normalized(np.asarray(pose_2d, dtype=float)[vis])
    weight = vis.astype(np.float32)
    pts = table.points
    mean = np.einsum("mki,k->mi", pts, weight) / n_vis
    radius2 = table.square_norms @ weight / n_vis - np.einsum("mi,mi->m", mean, mean)
    # <p - mean, q> = <p, q> because q sums to zero over the visible keypoints.
    inner = pts.reshape(len(pts), -1) @ query.astype(np.float32).ravel()
    similarity = inner / np.sqrt(np.maximum(radius2, 1e-12))
    # The few best (a configuration recurs in several views), sorted.
    top = min(len(similarity), _VIEWS * 20 * count)
    best = np.argpartition(-similarity, top - 1)[:top]
    order = best[np.argsort(-similarity[best], kind="stable")]
    out: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    seen: set[int] = set()
    kept: list[np.ndarray] = []
    for m in order:
        c = int(table.config[m])
        if c in seen:
            continue
        seen.add(c)
        view = _normalized(pts[m, vis].astype(float))
        if any(np.sum((view - k) ** 2) < _NEAR_DUPLICATE**2 * n_vis for k in kept):
            continue
        kept.append(view)
        out.append(
            (
                table.joints[c],
                table.leans[c],
                table.log_factors[m].astype(float),
                table.rotations[m].astype(float),
            )
        )
        if len(out) >= count:
            break
    return out
