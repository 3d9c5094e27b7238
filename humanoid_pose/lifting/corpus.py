"""A corpus of 3D poses from the humanoid's own kinematics, for lifting priors.

Ramakrishna et al. learn their pose basis from motion capture. We have none, so
the corpus is sampled from the humanoid: joint configurations within the joint
limits, kept when the body does not pass through itself (MuJoCo contacts between
non-adjacent geoms) and the 2D skeleton passes the plausibility filter. It is
deliberately *not* built from the posture catalog, which is the evaluation's
ground truth.

A built corpus is cached as an ``.npz`` (key ``"poses"``, shape (M, 14, 3), [m])
under :func:`cache_dir` (the run's cache directory within :func:`use_cache_dir`,
else :func:`~humanoid_pose.cache.cache_root`), keyed by the model file's contents
and the sampling arguments. A cache that cannot be written (a read-only home) is
warned about, not fatal: the corpus is then built again by the next run.

Slightly over CONTRIBUTING.md's 300 lines: sampling, filtering and caching the corpus
are one concept.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
import contextlib
import hashlib
import logging
import os
from collections.abc import Iterator
from copy import deepcopy
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from humanoid_pose.cache import CACHE_ENV, cache_root
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.skeleton import NUM_KEYPOINTS, is_plausible

if TYPE_CHECKING:
    from humanoid_pose.robot.humanoid import Humanoid

__all__ = [
    "build_corpus",
    "sample_configurations",
    "load_corpus",
    "save_corpus",
    "default_corpus",
    "cache_dir",
    "use_cache_dir",
]

logger = logging.getLogger(__name__)

_VERSION = 3  # Bump when the sampling changes, so stale caches are not reused.
_UNIFORM_FRACTION = 0.35  # Share of samples with independent uniform joints.
_SYMMETRIC_FRACTION = 0.3  # Share of samples made left-right symmetric.
_PERTURB_SCALES = (0.08, 0.18, 0.3)  # Std of neutral-stance perturbations, x joint range.
_ROOT_PITCH = (-10.0, 35.0)  # Range of whole-body forward lean [deg].
_ROOT_ROLL = 12.0  # Largest sideways lean of the whole body [deg].
_PENETRATION = 0.04  # Deeper self-contacts [m] reject a sample (the neutral stance has 27 mm).
_MAX_DRAWS = 4  # Draw at most this many times n candidates.


_CACHE_ROOT: Path | None = None  # Set by use_cache_dir (a run's --cache-dir).


def cache_dir() -> Path:
    """Where built corpora are cached.

    The directory given to :func:`use_cache_dir` while it is in effect, else
    :func:`~humanoid_pose.cache.cache_root` (``$HUMANOID_POSE_CACHE``, else
    ``$XDG_CACHE_HOME/humanoid-pose``, else ``~/.cache/humanoid-pose``): the pose
    database's rule, so one run has one cache.
    """
    return cache_root(_CACHE_ROOT)


@contextlib.contextmanager
def use_cache_dir(path: str | os.PathLike | None) -> Iterator[Path]:
    """Cache corpora (and the lifting's start tables) under ``path`` for a while.

    Args:
        path: The run's cache directory (e.g. ``--cache-dir``); None keeps the
            default.

    Yields:
        The directory in effect.
    """
    global _CACHE_ROOT
    previous = _CACHE_ROOT
    if path is not None:
        _CACHE_ROOT = Path(path).expanduser()
    try:
        yield cache_dir()
    finally:
        _CACHE_ROOT = previous


def _self_collision_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy in which every body geom collides with every other (not the floor)."""
    copy = deepcopy(model)
    solid = (copy.geom_contype != 0) | (copy.geom_conaffinity != 0)
    world = copy.geom_bodyid == 0
    copy.geom_contype[:] = np.where(solid & ~world, 1, 0)
    copy.geom_conaffinity[:] = np.where(solid & ~world, 1, 0)
    copy.geom_margin[:] = 0.0
    # The broad phase filters body pairs by flags aggregated at compile time.
    for name in ("body_contype", "body_conaffinity"):
        if hasattr(copy, name):
            flags = getattr(copy, name)
            flags[:] = 0
            np.bitwise_or.at(flags, copy.geom_bodyid[solid & ~world], 1)
    return copy


def _sample_joints(
    humanoid: Humanoid, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = humanoid.joint_ranges[:, 0], humanoid.joint_ranges[:, 1]
    neutral = humanoid.joint_vector(humanoid.neutral_qpos())
    n_uniform = int(round(_UNIFORM_FRACTION * count))
    uniform = rng.uniform(lo, hi, size=(n_uniform, len(lo)))
    scale = rng.choice(_PERTURB_SCALES, size=(count - n_uniform, 1))
    perturbed = neutral + rng.normal(size=(count - n_uniform, len(lo))) * scale * (hi - lo)
    # Mix: a random subset of joints of each perturbed sample drawn uniformly, so
    # single limbs reach the extremes of their ranges while the rest stays natural.
    mask = rng.random(perturbed.shape) < 0.15
    perturbed = np.where(mask, rng.uniform(lo, hi, size=perturbed.shape), perturbed)
    samples = np.clip(np.concatenate([uniform, perturbed]), lo, hi)
    # Many postures are left-right symmetric (standing, squats, arms raised): make a
    # share of the samples so, copying each left joint onto its right twin (joint
    # axes of a left/right pair are mirrored, as in models/humanoid.xml) and keeping
    # the midline's roll and yaw joints neutral.
    names = humanoid.joint_names
    index = {n: i for i, n in enumerate(names)}
    pairs = [
        (i, index["right_" + n[5:]])
        for i, n in enumerate(names)
        if n.startswith("left_") and "right_" + n[5:] in index
    ]
    paired = {j for pair in pairs for j in pair}
    midline = [i for i in range(len(names)) if i not in paired]
    sym = rng.random(len(samples)) < _SYMMETRIC_FRACTION
    for left, right in pairs:
        samples[sym, right] = samples[sym, left]
    for i in midline:
        if not names[i].endswith("_y"):  # Pitch joints (bending forward) stay.
            samples[np.ix_(sym, [i])] = neutral[i]
    return samples, sym


def _cache_key(h: Humanoid, n: int, seed: int) -> str:
    model_bytes = h.path.read_bytes().hex() if h.path.exists() else h.name
    text = f"{_VERSION}|{model_bytes}|{h.joint_names}|{n}|{seed}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def sample_configurations(
    humanoid: Humanoid | None = None, n: int = 4000, seed: int = 0, *, cache: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Sample feasible configurations of the humanoid and their keypoints.

    Joint vectors are a mixture of independent uniform draws within the joint
    ranges and Gaussian perturbations of the neutral stance (some joints of
    which are redrawn uniformly); the whole body leans by a random pitch and
    roll. A sample is kept when no two non-adjacent geoms interpenetrate by more
    than 40 mm (the resting arms' capsules already overlap the hips by 27 mm)
    and its frontal 2D projection passes :func:`~humanoid_pose.skeleton.is_plausible`.

    Args:
        humanoid: Model to sample (default ``load_humanoid()``).
        n: Number of configurations wanted.
        seed: Seed of the sampler.
        cache: Read and write the cache (:func:`cache_dir`).

    Returns:
        ``(qpos, keypoints)``: (M, nq) configurations with the root at the origin,
        and (M, 14, 3) keypoint positions [m] in the world frame (z up, the root
        facing +x) shifted so the mid-hip point is the origin; M == n unless too
        few samples survive.
    """
    h = load_humanoid() if humanoid is None else humanoid
    if n < 1:
        raise ValueError(f"n must be a positive number of poses. Got {n}.")
    path = cache_dir() / f"corpus_{h.name}_{_cache_key(h, n, seed)}.npz"
    if cache and path.exists():
        try:
            with np.load(path, allow_pickle=False) as npz:
                qpos, poses = npz["qpos"], npz["poses"]
            if qpos.shape == (len(poses), h.model.nq):
                return qpos, _check_corpus(poses, str(path))
        except (OSError, ValueError, KeyError):
            pass
        logger.warning("Ignoring unreadable cached corpus %s.", path)
    rng = np.random.default_rng(seed)
    model = _self_collision_model(h.model)
    data = mujoco.MjData(model)
    root_adr = h.root_qpos_adr
    base = h.neutral_qpos()
    base[root_adr : root_adr + 3] = 0.0  # The floor is not in the collision model.
    kept: list[np.ndarray] = []
    kept_q: list[np.ndarray] = []
    for _ in range(_MAX_DRAWS):
        joints, symmetric = _sample_joints(h, n, rng)
        pitch = rng.uniform(*_ROOT_PITCH, size=n)
        roll = np.where(symmetric, 0.0, rng.uniform(-_ROOT_ROLL, _ROOT_ROLL, size=n))
        quats = Rotation.from_euler("xy", np.column_stack([roll, pitch]), degrees=True).as_quat(
            scalar_first=True
        )
        for q, quat in zip(joints, quats):
            data.qpos[:] = base
            data.qpos[root_adr + 3 : root_adr + 7] = quat
            data.qpos[h.qpos_adr] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_collision(model, data)
            if data.ncon and (data.contact.dist[: data.ncon] < -_PENETRATION).any():
                continue
            kp = data.site_xpos[h.keypoint_site_ids].copy()
            frontal = np.column_stack([-kp[:, 1], -kp[:, 2]])  # Seen from +x, image y down.
            if not is_plausible(frontal):
                continue
            kept.append(kp)
            kept_q.append(data.qpos.copy())
            if len(kept) >= n:
                break
        if len(kept) >= n:
            break
    if not kept:
        raise InvalidKeypointsError(f"No feasible pose among the samples of {h.name!r}.")
    poses = np.asarray(kept)
    poses -= 0.5 * (poses[:, 8:9] + poses[:, 9:10])  # Mid-hip at the origin.
    qpos = np.asarray(kept_q)
    if cache:
        _write_cache(path, poses=poses, qpos=qpos)
    return qpos, poses


def _write_cache(path: Path, **arrays: np.ndarray) -> None:
    """Write a cache file atomically; a cache that cannot be written is only a warning."""
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp.npz")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)
    except OSError as exc:
        logger.warning(
            "Cannot write the corpus cache %s (%s); the corpus is built again next run. "
            "Set --cache-dir or %s to a writable folder to keep it.",
            path,
            exc,
            CACHE_ENV,
        )
        with contextlib.suppress(OSError):
            tmp.unlink()


def build_corpus(
    humanoid: Humanoid | None = None,
    n: int = 4000,
    seed: int = 0,
    *,
    cache: bool = True,
) -> np.ndarray:
    """Sample feasible 3D poses of the humanoid (see :func:`sample_configurations`).

    Args:
        humanoid: Model to sample (default ``load_humanoid()``).
        n: Number of poses wanted.
        seed: Seed of the sampler.
        cache: Read and write the cache (:func:`cache_dir`).

    Returns:
        (M, 14, 3) keypoint positions [m], world frame (z up), mid-hip at the
        origin and the root facing +x; M == n unless too few samples survive.
    """
    return sample_configurations(humanoid, n, seed, cache=cache)[1]


def save_corpus(path: str | os.PathLike, poses: npt.ArrayLike) -> Path:
    """Write poses (M, 14, 3) [m] to an ``.npz`` (key ``"poses"``), atomically."""
    arr = _check_corpus(np.asarray(poses, dtype=float), str(path))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + f".{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, poses=arr)
    os.replace(tmp, out)
    return out


def _check_corpus(arr: np.ndarray, where: str) -> np.ndarray:
    if arr.ndim != 3 or arr.shape[1:] != (NUM_KEYPOINTS, 3) or len(arr) == 0:
        raise InvalidKeypointsError(
            f"Corpus {where} must hold an array of shape (M, 14, 3). Got {arr.shape}."
        )
    if not np.isfinite(arr).all():
        raise InvalidKeypointsError(f"Corpus {where} contains NaN or infinite values.")
    return arr


def load_corpus(path: str | os.PathLike) -> np.ndarray:
    """Read a user corpus: an ``.npz`` with one (M, 14, 3) array (or key ``"poses"``).

    Raises:
        InvalidKeypointsError: When the file is unreadable or holds no such array.
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = list(npz.keys())
            if "poses" in names:
                arr = npz["poses"]
            elif len(names) == 1:
                arr = npz[names[0]]
            else:
                raise InvalidKeypointsError(
                    f"Corpus {str(path)!r} has arrays {names}; name the poses 'poses'."
                )
    except (OSError, ValueError) as exc:
        if isinstance(exc, InvalidKeypointsError):
            raise
        raise InvalidKeypointsError(f"Cannot read corpus {str(path)!r}: {exc}") from exc
    return _check_corpus(np.asarray(arr, dtype=float), repr(str(path)))


def default_corpus() -> np.ndarray:
    """The corpus of our humanoid with the default arguments (built once, cached)."""
    return build_corpus()
