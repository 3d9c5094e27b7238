"""The whole job: keyword -> images -> 2D skeletons -> clustering -> 3D -> IK -> physics.

:func:`learn_pose` joins the stages; each stage lives in its own module and is
called here only through its public API. It returns a
:class:`~humanoid_pose.run.learned.LearnedPose`, whose :meth:`~LearnedPose.save`
writes the run folder (:mod:`humanoid_pose.run.folder`, its report by
:mod:`humanoid_pose.run.report`); :func:`render_saved_pose` draws a saved run again.

Over CONTRIBUTING.md's 300 lines because it is the one place the stages are composed:
:func:`learn_pose`'s argument checks, counts, provenance and its documented
arguments are most of it.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from contextlib import contextmanager
from itertools import islice
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from humanoid_pose._deprecated import moved_names
from humanoid_pose.cache import CACHE_ENV, cache_root
from humanoid_pose.consensus.unimodality import DEFAULT_SPLIT_ALPHA, check_split_alpha
from humanoid_pose.errors import HumanoidPoseError
from humanoid_pose.images.estimators import get_estimator
from humanoid_pose.images.extraction import ANNOTATION_ESTIMATOR, ExtractionSummary, extract_poses
from humanoid_pose.images.posedb import PoseArrays, PoseDatabase
from humanoid_pose.images.sources import open_source
from humanoid_pose.images.sources.base import DETECTIONS_KEY
from humanoid_pose.lifting.lifters import Lifter, LiftInputs, get_lifter
from humanoid_pose.run.learned import LearnedPose
from humanoid_pose.skeleton import DEFAULT_SIGMA, is_plausible

if TYPE_CHECKING:
    from humanoid_pose.images.detection import PoseEstimator
    from humanoid_pose.images.sources.base import ImageRecord, ImageSource

__all__ = [
    "NoPoseFoundError",
    "CacheError",
    "learn_pose",
    "Retrieved",
    "retrieve_detections",
    "default_cache_dir",
    "render_saved_pose",
    "MAX_IMAGES",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "LIFT_METHODS": "humanoid_pose.lifting.lifters",
        "SCHEMA": "humanoid_pose.run.schema",
        "SCHEMA_VERSION": "humanoid_pose.run.schema",
    },
)

logger = logging.getLogger(__name__)

MAX_IMAGES = 100_000
"""Most images one run retrieves: its image records (about 8 KiB each, with their
provenance) and detections are held in memory until the run is saved."""
# Silhouette distance of learn_pose: squared Euclidean reproduces the paper's
# convergence at 0.8 (see humanoid_pose.consensus.clustering's module docstring).
_SILHOUETTE_METRIC = "sqeuclidean"
# Expected 2D error of the approximate pose, as a fraction of the body height, told
# to the lifting: BlazePose error plus the blend of views makes it noisy, and a fit
# told 0 turns that noise into depth. On the rendered library (800 images) 0.02 gave
# PA-MPJPE warrior 84 -> 33 mm, standing 96 -> 24 mm, tree 159 -> 135 mm (measured
# with the Gaussian joint prior that preceded the Cauchy one).
_LIFT_NOISE = 0.02
# Expected 2D error of each member photo's keypoints, told to lift_views: what
# BlazePose full errs on the rendered library's standing postures (median 0.8-1.2 %
# of the 2D height per coordinate; squat and sitting, whose legs hide, 4-5 %). A
# member is one photo, not a blend of views, so it is less noisy than the approximate
# pose; told the approximate pose's 2 %, the priors and the pull towards its lift
# outweighed the views (docs/lifting_views.md, "Member noise 1 %").
_MEMBER_NOISE = 0.01


class NoPoseFoundError(HumanoidPoseError):
    """Nothing to cluster: no images, no person found, or fewer than 2 plausible poses."""

    exit_code = 3


_MAX_HOLD = 600.0  # The longest balance hold simulated [s]: ten minutes, 150x real time.


class CacheError(HumanoidPoseError):
    """The cache folder cannot be made or written (exit 2: the user's setting)."""

    exit_code = 2


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def _is_real(value: object) -> bool:
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool | np.bool_)
        and bool(np.isfinite(value))
    )


def _cache_folder(cache_dir: str | Path | None) -> Path:
    """The cache folder, made; a clear error where it cannot be."""
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # A file where the folder should be, no permission, ...
        raise CacheError(
            f"The cache folder {str(cache)!r} cannot be made ({exc.strerror or exc}); "
            f"give another with cache_dir (--cache-dir) or {CACHE_ENV}."
        ) from None
    return cache


def default_cache_dir() -> Path:
    """The run's cache when none is given: :func:`humanoid_pose.cache.cache_root`."""
    return cache_root()


def _ground_truth_target(
    records: Sequence[ImageRecord], record_ids: Sequence[Any]
) -> np.ndarray | None:
    """(n,) True where a detection's image shows the queried posture, when the source
    knows (the rendered library's ``ground_truth.group == "strong"``); else None."""
    by_id = {r.id: r for r in records}
    target = []
    for rid in record_ids:
        rec = by_id.get(str(rid))
        truth = None if rec is None else rec.metadata.get("ground_truth")
        if not isinstance(truth, Mapping) or "group" not in truth:
            return None
        target.append(truth["group"] == "strong")
    return np.asarray(target, dtype=bool)


@contextmanager
def _timed(timings: dict[str, float], stage: str):
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0
        logger.info("stage %s: %.2f s", stage, timings[stage])


# --------------------------------------------------------------------- the job
def _open_source(source: str | ImageSource, seed: int, cache_dir: Path) -> ImageSource:
    if isinstance(source, str):
        return open_source(source, seed=seed, cache_dir=cache_dir)
    if not callable(getattr(source, "search", None)):
        raise TypeError(
            "source must be a spec (e.g. 'library', 'folder:PATH') or an ImageSource "
            f"(with search(query, n)); got {type(source).__name__}."
        )
    return source


def _source_name(source: str | ImageSource) -> str:
    return (
        source if isinstance(source, str) else str(getattr(source, "name", type(source).__name__))
    )


class Retrieved(NamedTuple):
    """What :func:`retrieve_detections` found: the images and their detected people."""

    records: list[ImageRecord]
    """The image records, in the source's order."""
    detections: PoseArrays
    """:class:`~humanoid_pose.images.posedb.PoseArrays` of this estimator for those records."""
    summary: ExtractionSummary
    """The :class:`~humanoid_pose.images.extraction.ExtractionSummary` of the estimation."""
    duplicates: dict[str, str]
    """Record id -> the id of the earlier record of this search with the same pixels
    (a copy under another name): its people are that record's, counted once."""


def retrieve_detections(
    query: str,
    source: str | ImageSource = "library",
    n_images: int = 300,
    *,
    seed: int = 0,
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    progress: bool = True,
    timings: dict[str, float] | None = None,
    estimator: str | Callable[[], PoseEstimator] = "blazepose",
) -> Retrieved:
    """The first stages of :func:`learn_pose`: search the images, estimate their poses.

    Estimates are kept in the pose database under ``cache_dir``, so a second call
    estimates nothing.

    Args:
        query: Posture keywords.
        source: Image source spec (see :func:`learn_pose`).
        n_images: Images to retrieve.
        seed: Seed of the rendered library.
        cache_dir: Pose database and downloads (default :func:`default_cache_dir`).
        workers: Estimator processes (None: every core; 0: in this process).
        progress: Show progress bars.
        timings: Where to add the wall time of ``search`` and ``estimation`` [s].
        estimator: The 2D pose estimator (see :func:`learn_pose`).

    Returns:
        A :class:`Retrieved`.

    Raises:
        NoPoseFoundError: When the source returns no images.
    """
    timings = {} if timings is None else timings
    cache = _cache_folder(cache_dir)
    entry = get_estimator(estimator)
    src = _open_source(source, seed, cache)
    with _timed(timings, "search"):
        records = list(islice(src.search(query, n_images), n_images))
    if not records:
        raise NoPoseFoundError(
            f"The source {_source_name(source)!r} returned no images for {query!r}."
        )

    db = PoseDatabase(cache / "poses.sqlite")
    try:
        with _timed(timings, "estimation"):
            summary = extract_poses(
                records,
                entry.factory,
                db,
                workers=workers,
                progress=progress,
                tag=query,
                identity=None if entry.identity is None else entry.identity(),
            )
        ids = [r.id for r in records]
        # Only this estimator's results: the database also keeps other estimators'
        # (and older versions') answers for the same images.
        annotated = all(r.metadata.get(DETECTIONS_KEY) is not None for r in records)
        one_source = records[0].source if len({r.source for r in records}) == 1 else None
        detections = db.query(
            estimator=ANNOTATION_ESTIMATOR if annotated else summary.estimator,
            version=None if annotated else summary.version,
            source=one_source,
            record_ids=ids,
        )
        hashes = db.content_hashes(ids, source=one_source)
    finally:
        db.close()
    logger.info("extraction: %s", summary)
    # Each image content is one record of this search: the one its detections name
    # (the database's first of them), else the first in the search's order.
    first = {str(h): str(r) for h, r in zip(detections.content_hashes, detections.record_ids)}
    duplicates: dict[str, str] = {}
    for rid in ids:
        h = hashes.get(rid)
        if h is None:
            continue
        original = first.setdefault(h, rid)
        if original != rid:
            duplicates[rid] = original
    if duplicates:
        logger.warning(
            "%d of %d images are copies of others in this search (same pixels), "
            "counted once: e.g. %s is %s",
            len(duplicates),
            len(ids),
            *next(iter(duplicates.items())),
        )
    return Retrieved(records, detections, summary, duplicates)


def learn_pose(
    query: str,
    source: str | ImageSource = "library",
    n_images: int = 300,
    model: str | Path | None = None,
    threshold: float = 0.8,
    seed: int = 0,
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    progress: bool = True,
    *,
    sigma: float | None = None,
    lifter: str | Lifter = "views",
    estimator: str | Callable[[], PoseEstimator] = "blazepose",
    lift_method: str | None = None,
    balance_duration: float = 5.0,
    silhouette_metric: str = _SILHOUETTE_METRIC,
    mirror_invariant: bool = True,
    lift_noise: float = _LIFT_NOISE,
    member_noise: float = _MEMBER_NOISE,
    split_alpha: float | None = DEFAULT_SPLIT_ALPHA,
) -> LearnedPose:
    """Learn the pose a keyword names, end to end.

    keyword -> images (``source``) -> 2D skeletons (BlazePose, cached in a pose
    database) -> plausibility filter -> consensus (mirror alignment, left/right
    labels, hierarchical binary clustering, consensus set:
    :func:`humanoid_pose.consensus.find.find_consensus`) -> approximate pose -> 3D
    skeleton -> mink IK -> physics balance check.

    Worker processes are spawned for the estimator: call this from under
    ``if __name__ == "__main__":`` in a script.

    Args:
        query: Posture keywords, e.g. ``"tree pose"``.
        source: ``"library"`` (rendered offline, the default), ``"folder:PATH"``,
            ``"coco:PATH"``, ``"openverse"`` or ``"wikimedia"`` (any kind of
            :data:`humanoid_pose.images.sources.SOURCE_KINDS`), or an
            :class:`~humanoid_pose.images.sources.base.ImageSource` object.
        n_images: Images to retrieve.
        model: MJCF humanoid to drive: None or ``"humanoid"`` for
            ``models/humanoid.xml``, ``"dm_suite"``, ``"cmu"`` or a path.
        threshold: Silhouette threshold that ends the clustering (the paper: 0.8).
        seed: Seed of the rendered library and of k-means.
        cache_dir: Pose database and downloads (default :func:`default_cache_dir`).
        workers: Estimator processes (None: every core; 0: in this process).
        progress: Show progress bars.
        sigma: Plausibility threshold in normalized box units (default
            :data:`~humanoid_pose.skeleton.DEFAULT_SIGMA`).
        lifter: A name from :data:`humanoid_pose.lifting.lifters.LIFTERS` or a
            :class:`~humanoid_pose.lifting.lifters.Lifter` object. ``"views"`` (default):
            one 3D pose fitted to every member of the final cluster, each with its
            own camera
            (:func:`humanoid_pose.lifting.lift_views`), with depth from the
            members' BlazePose world keypoints where their views spread less than
            30 deg and so do not decide it
            (:func:`humanoid_pose.lifting.depth_from_people`; the pose's
            ``depth_source`` says per keypoint); ``"approximate"``: the
            paper's single-view lift of the approximate pose; or a single-view
            method of :func:`humanoid_pose.lifting.lift` (``"kinematic"``,
            ``"pmp"``, ``"blazepose"``) for that lift. The approximate pose's lift
            (by the lifter's ``single_view`` method) is computed either way, for the
            report.
        estimator: The 2D pose estimator: a name from
            :data:`humanoid_pose.images.estimators.ESTIMATORS` (``"blazepose"``, default) or a
            zero-argument factory of a :class:`~humanoid_pose.images.detection.PoseEstimator`
            (built once per worker: it must pickle unless ``workers=0``).
        lift_method: The old name of ``lifter`` (a name only); deprecated, goes in 0.3.
        lift_noise: Expected 2D error of the approximate pose as a fraction of the
            body height, passed to its single-view lift as ``noise``.
        member_noise: Expected 2D error of each member photo's keypoints (std per
            coordinate) as a fraction of the body height, passed to
            :func:`~humanoid_pose.lifting.lift_views` as ``noise`` (default 1 %:
            what BlazePose shows on the rendered library's standing postures).
        balance_duration: How long the physics check holds the pose after moving
            into it from standing [s].
        silhouette_metric: ``"sqeuclidean"`` (default) or ``"euclidean"`` (equation 3
            read literally); see :mod:`humanoid_pose.consensus.clustering` for why.
        mirror_invariant: Bring every pose to the majority's handedness before
            clustering (:func:`~humanoid_pose.consensus.mirror_alignment.align_mirror_images`), so
            a tree pose on the left leg and one on the right count as one posture.
        split_alpha: Significance level of the clustering's unimodality stop
            (:mod:`humanoid_pose.consensus.unimodality`; default 1e-4): a set whose 2-means
            split is not significant is one posture and converges. None: the
            paper's silhouette rule alone (``threshold``).

    Returns:
        The :class:`LearnedPose`. When the clustering finds no consistent cluster
        (the paper's "sitting" case), ``converged`` is False, ``reason`` says why,
        and there is no 3D pose, IK or balance report.

    Raises:
        ValueError: On a bad query, image count or noise level.
        UnknownNameError: For an unknown source, keyword (rendered library) or model.
        NoPoseFoundError: No images, nobody detected, or fewer than 2 plausible poses.
        SourceError: When the source fails (network, unreadable folder).
    """
    # Deferred: these stages pull in MuJoCo, mink (about 2 s) and scikit-learn, which
    # importing the package (humanoid_pose.learn_pose is lazy) or the CLI's other
    # commands should not pay for.
    from humanoid_pose import lifting
    from humanoid_pose.consensus.find import find_consensus, purity_recall
    from humanoid_pose.robot import physics, retarget
    from humanoid_pose.robot.model import load_humanoid

    if not isinstance(query, str) or not query.strip():
        raise ValueError(f"query must be a non-empty string. Got {query!r}.")
    # Every argument is checked here, before the search: after the estimation a bad
    # one would cost minutes and fail as a raw numpy or islice error.
    if not _is_int(n_images) or not 1 <= n_images <= MAX_IMAGES:
        raise ValueError(
            f"n_images must be between 1 and {MAX_IMAGES} (a run holds its image records "
            f"in memory). Got {n_images}."
        )
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0. Got {seed!r}.")
    if not _is_real(threshold) or not 0.0 < threshold <= 1.0:
        raise ValueError(f"threshold must be a number in (0, 1] (a silhouette). Got {threshold!r}.")
    if not _is_real(balance_duration) or not 0.0 < balance_duration <= _MAX_HOLD:
        raise ValueError(
            f"balance_duration must be a number of seconds in (0, {_MAX_HOLD:g}]. "
            f"Got {balance_duration!r}."
        )
    if isinstance(cache_dir, str) and not cache_dir.strip():
        raise ValueError("cache_dir must name a folder; an empty string would be the current one.")
    if lift_method is not None:
        warnings.warn(
            "learn_pose(lift_method=...) is deprecated: pass lifter=... (the old name goes "
            "in 0.3).",
            DeprecationWarning,
            stacklevel=2,
        )
        lifter = lift_method
    lifter = get_lifter(lifter)
    get_estimator(estimator)  # A bad name fails here, before any image is fetched.
    split_alpha = check_split_alpha(split_alpha)
    # Checked before any image is fetched: the lifts would refuse them after the estimation.
    lift_noise = lifting.lifter.validate_noise(lift_noise, "lift_noise")
    member_noise = lifting.lifter.validate_noise(member_noise, "member_noise")
    sigma = DEFAULT_SIGMA if sigma is None else sigma
    cache = _cache_folder(cache_dir)
    timings: dict[str, float] = {}

    humanoid = load_humanoid(model)  # Fail early on a bad model, before any estimation.
    records, detections, summary, duplicates = retrieve_detections(
        query, source, n_images, seed=seed, cache_dir=cache, workers=workers,
        progress=progress, timings=timings, estimator=estimator,
    )  # fmt: skip
    ids = [r.id for r in records]

    with _timed(timings, "filter"):
        kp_px = detections.keypoints
        plausible = is_plausible(kp_px, sigma) if len(kp_px) else np.zeros(0, dtype=bool)
        n_plausible = int(plausible.sum())
    counts = {
        "retrieved": len(records),
        "with_person": int(summary.with_person),
        "skipped": int(summary.skipped),
        "detections": int(len(kp_px)),
        "plausible": n_plausible,
        "duplicates": len(duplicates),
    }
    if n_plausible < 2:
        raise NoPoseFoundError(
            f"Only {n_plausible} plausible pose(s) among {len(records)} images for {query!r} "
            f"({summary}); at least 2 are needed to cluster."
        )
    with _timed(timings, "clustering"):
        # The estimator's 3D keypoints, where it gives them, for the consensus
        # set's joint-angle check (an estimator without them: NaN, no check).
        world_all = np.asarray(detections.world_keypoints[plausible], dtype=float)
        clustering = find_consensus(
            kp_px[plausible],
            threshold=threshold,
            metric=silhouette_metric,
            mirror_invariant=mirror_invariant,
            split_alpha=split_alpha,
            world_keypoints=world_all if np.isfinite(world_all).any() else None,
            random_state=seed,
        )
        normalized = clustering.keypoints
        level_poses = np.array([p.keypoints for p in clustering.level_poses]).reshape(-1, 14, 2)
        pose_2d = clustering.approximate_pose
    counts["final_cluster"] = len(clustering.indices)
    # Evaluation only, after the clustering: the library knows each image's posture.
    target = _ground_truth_target(records, detections.record_ids[plausible])
    scores = None if target is None else purity_recall(clustering, target)._asdict()

    # Provenance: every retrieved image, flagged when one of its poses is in the final cluster.
    plausible_rows = np.flatnonzero(plausible)
    final_rows = set(plausible_rows[clustering.indices].tolist())
    in_final = {str(detections.record_ids[i]) for i in final_rows}
    images = []
    for r in records:
        entry = r.provenance()
        # A copy's people are its original's: it is in the final cluster as that one is.
        entry["in_final_cluster"] = duplicates.get(r.id, r.id) in in_final
        if r.id in duplicates:
            entry["duplicate_of"] = duplicates[r.id]
        images.append(entry)

    position = {rid: i for i, rid in enumerate(ids)}
    arrays = {
        "keypoints_px": kp_px,
        "image_index": np.array(
            [position.get(str(x), -1) for x in detections.record_ids], dtype=np.int64
        ),
        "plausible": plausible,
        "normalized": normalized,
        "mirrored": np.asarray(clustering.mirrored),
        "swapped": np.asarray(clustering.swapped),
        "features": np.asarray(clustering.features),
    }
    # The result is built once, frozen, when the last stage it holds is done.
    stages = dict(
        query=query,
        source=_source_name(source),
        seed=seed,
        threshold=threshold,
        model=str(model) if model is not None else "humanoid",
        converged=bool(clustering.converged),
        reason=clustering.reason,
        pose_2d=pose_2d,
        level_poses=level_poses,
        clustering=clustering,
        images=images,
        counts=counts,
        timings=timings,
        arrays=arrays,
        records=records,
        scores=scores,
    )
    if not clustering.converged:
        return LearnedPose(**stages)

    # The lifting's corpus and start table live in the run's cache too (--cache-dir).
    with _timed(timings, "lifting"), lifting.corpus.use_cache_dir(cache):
        rows = clustering.indices
        world = world_all[rows]  # The members' (their consensus check read them too).
        world = world if np.isfinite(world).all(axis=(1, 2)).any() else None
        approximate_3d = lifting.lift(
            pose_2d.keypoints,
            method=lifter.single_view,
            world_keypoints=world,
            humanoid=humanoid,
            noise=lift_noise,
        )
        pose_3d = lifter.lift(
            LiftInputs(
                approximate_2d=np.asarray(pose_2d.keypoints, dtype=float),
                approximate_3d=approximate_3d,
                members_2d=clustering.member_keypoints,
                members_px=kp_px[plausible][rows],
                image_sizes=np.asarray(detections.image_sizes[plausible][rows], dtype=float),
                mirrored=np.asarray(clustering.mirrored)[rows],
                swapped=np.asarray(clustering.swapped)[rows],
                world_keypoints=world,
                humanoid=humanoid,
                member_noise=member_noise,
            )
        )
    with _timed(timings, "ik"):
        ik = retarget.solve_ik(pose_3d.keypoints, humanoid)
    with _timed(timings, "physics"):
        balance = physics.check_balance(ik, humanoid, duration=balance_duration)
    final_ik = balance.ik  # The repaired IK when the balance check had to repair it.
    targets = dict(final_ik.joint_targets)
    arrays["humanoid_keypoints_3d"] = np.asarray(final_ik.keypoints)
    return LearnedPose(
        **stages,
        pose_3d_approximate=approximate_3d,
        pose_3d=pose_3d,
        ik=final_ik,
        joint_targets=targets,
        joint_limits={
            n: (float(lo), float(hi))
            for n, (lo, hi) in zip(humanoid.joint_names, humanoid.joint_ranges)
            if n in targets
        },
        qpos=np.asarray(final_ik.qpos),
        balance=balance,
    )


def render_saved_pose(
    pose_json: str | Path, out: str | Path, *, model: str | Path | None = None
) -> Path:
    """Re-render a saved pose, optionally on another humanoid.

    On the run's own humanoid the saved balance trajectory is drawn again (the
    same arrays as the run's video). On another humanoid the saved 3D keypoints
    of the humanoid holding the pose are retargeted onto ``model`` (mink IK),
    and that humanoid's own balance check (from standing, into the pose, held)
    is drawn; a fall is logged and shown, not hidden.

    Args:
        pose_json: A run's ``pose.json`` (or its folder).
        out: ``.mp4`` for a video, ``.png`` for a still.
        model: Humanoid to drive (default: the one the run used).

    Returns:
        The path written.

    Raises:
        HumanoidPoseError: When the run learned no pose, or ``out`` has another suffix.
    """
    # Deferred, as in learn_pose: MuJoCo, mink and the renderer.
    from humanoid_pose.pictures import render
    from humanoid_pose.robot import physics, retarget
    from humanoid_pose.robot.balance_report import verdict_short
    from humanoid_pose.robot.model import load_humanoid

    pose_json = Path(pose_json)
    run_dir = pose_json if pose_json.is_dir() else pose_json.parent
    learned = LearnedPose.load(run_dir)
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".png"):
        raise HumanoidPoseError(f"--out must end in .mp4 or .png. Got {out.name!r}.")
    keypoints = learned.arrays.get("humanoid_keypoints_3d")
    if keypoints is None and learned.pose_3d is not None:
        keypoints = learned.pose_3d.keypoints
    if keypoints is None:
        raise HumanoidPoseError(f"{run_dir} holds no learned pose to render ({learned.reason}).")
    same_model = model is None or str(model) == learned.model
    humanoid = load_humanoid(model if model is not None else learned.model)
    out.parent.mkdir(parents=True, exist_ok=True)
    saved = learned.balance.trajectory if learned.balance is not None else None
    if same_model and saved is not None:
        # The run's own simulation, drawn again: the same arrays as its video.
        if out.suffix.lower() == ".png":
            render.render_held_still(humanoid, np.asarray(saved.qpos)[-1], out)
        else:
            render.render_pose_video(saved, out, humanoid=humanoid)
        return out
    support = learned.ik.support if learned.ik is not None else None
    ik = retarget.solve_ik(keypoints, humanoid, support=support or None)
    balance = physics.check_balance(ik, humanoid)
    if not balance.ok:
        logger.warning(
            "%s on %s: %s; the video shows it.",
            learned.query,
            humanoid.name,
            verdict_short(balance),
        )
    if out.suffix.lower() == ".png":
        render.render_held_still(humanoid, balance.trajectory.qpos[-1], out)
        return out
    render.render_pose_video(balance.trajectory, out, humanoid=humanoid)
    return out
