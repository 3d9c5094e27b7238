"""The extraction stage: image records -> pose database, on one machine or a cluster.

:func:`extract_poses` streams records through an :class:`Executor` whose workers
each hold one estimator, and writes every result to a :class:`PoseDatabase` from
the calling process, committing every ``batch_size`` results.

Content hash (the database key): ``record.metadata["content_hash"]`` when the
source provides one (e.g. from annotations or a render spec), else the SHA-256 of
the decoded pixels (:func:`~humanoid_pose.images.sources.base.content_hash`), computed in
the worker that loads them, so the pixels never travel. Pixels rather than encoded
bytes, because every source produces pixels and only some have bytes. Work is
skipped before any loading when the record itself, ``(source, id)``, is already
in the database for this estimator; and after loading, before estimation, when
the worker can read the database file and the pixels' hash is already there (the
same picture under another name).

Usage::

    db = PoseDatabase(cache_dir / "poses.sqlite")
    summary = extract_poses(source.search("tree pose", 300), BlazePoseEstimator, db,
                            workers=2, tag="tree pose")
    # The same on a cluster (pip install 'humanoid-pose[distributed]'); record loaders
    # must work on the workers (shared paths, URLs):
    summary = extract_poses(records, BlazePoseEstimator, db,
                            executor=DaskExecutor("tcp://scheduler:8786"))
    poses = db.query(tag="tree pose", estimator=summary.estimator, version=summary.version)

Records whose metadata carries ``"detections"`` (a sequence of
:class:`~humanoid_pose.images.estimation.PoseDetection`, e.g. COCO annotations) are
stored as they are, without loading or estimating, under the estimator name
:data:`ANNOTATION_ESTIMATOR` and the version ``metadata["annotation_version"]``.

The executors are :mod:`humanoid_pose.images.executors` (importable from here too). One
concept over 300 lines: the task the workers run and the loop that writes its
results, with their skip rules and counts.
"""

from __future__ import annotations

import contextlib
import logging
import re
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from tqdm.auto import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from humanoid_pose._deprecated import moved_names
from humanoid_pose.errors import HumanoidPoseError
from humanoid_pose.images.detection import PoseDetection, PoseEstimator, validate_image
from humanoid_pose.images.executors import Executor, LocalExecutor
from humanoid_pose.images.posedb import (
    STATUS_NO_PERSON,
    STATUS_OK,
    STATUS_SKIPPED,
    PoseDatabase,
    StoredResult,
    open_read_only,
    unloadable_hash,
)
from humanoid_pose.images.sources.base import (  # The metadata keys are the source contract's.
    ANNOTATION_VERSION_KEY,
    CONTENT_HASH_KEY,
    DETECTIONS_KEY,
    FINGERPRINT_KEY,
    ImageRecord,
    UnreadableImageError,
    content_hash,
)

__all__ = [
    "ANNOTATION_ESTIMATOR",
    "ExtractionSummary",
    "extract_poses",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "DaskExecutor": "humanoid_pose.images.executors",
        "WorkerTask": "humanoid_pose.images.executors",
    },
)

logger = logging.getLogger(__name__)

ANNOTATION_ESTIMATOR = "annotation"
"""Estimator name under which records' ready-made detections are stored."""

_OBJECT_REPR = re.compile(r" ?<[\w.]+ object at 0x[0-9a-fA-F]+>")  # Noise in PIL's messages.
_DEFAULT_BATCH = 32  # Results per commit: a crash loses at most this many.


@dataclass(frozen=True)
class ExtractionSummary:
    """What :func:`extract_poses` did.

    Every record is counted once in ``estimated``, ``cached``, ``annotated`` or
    ``skipped`` (how it was handled this run), and once in ``with_person``,
    ``no_person`` or ``skipped`` (its outcome, also for cached records).

    Attributes:
        total: Records seen.
        estimated: Records the estimator ran on this run.
        cached: Records answered from the database (done before, maybe under
            another record with the same content).
        annotated: Records stored from their ready-made detections.
        with_person: Records with at least one person.
        no_person: Records where nobody was found.
        skipped: Records that could not be loaded or estimated (new or cached).
        skip_reasons: Number of skipped records per reason kind.
        estimator: Name of the estimator.
        version: Its version.
        seconds: Wall-clock time of the run in [s].
    """

    total: int
    estimated: int
    cached: int
    annotated: int
    with_person: int
    no_person: int
    skipped: int
    skip_reasons: Mapping[str, int] = field(default_factory=dict)
    estimator: str = ""
    version: str = ""
    seconds: float = 0.0

    def __str__(self) -> str:
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(self.skip_reasons.items()))
        return (
            f"{self.total} images: {self.estimated} estimated, {self.cached} cached, "
            f"{self.annotated} annotated; {self.with_person} with a person, {self.no_person} "
            f"without, {self.skipped} skipped{f' ({reasons})' if reasons else ''}; "
            f"{self.seconds:.1f} s"
        )


# -- the extraction task -------------------------------------------------------------


@dataclass(frozen=True)
class _Outcome:
    index: int
    content_hash: str
    status: str
    detections: tuple[PoseDetection, ...] = ()
    image_size: tuple[int, int] | None = None
    seconds: float = 0.0
    estimated: bool = False
    cached: bool = False


class _ExtractTask:
    """Load, hash, (look up), estimate. Runs in the workers."""

    def __init__(
        self,
        estimator_factory: Callable[[], PoseEstimator],
        db_path: str | None,
        name: str,
        version: str,
    ) -> None:
        self.estimator_factory = estimator_factory
        self.db_path = db_path
        self.name = name
        self.version = version
        self._estimator: PoseEstimator | None = None
        self._db = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_estimator": None, "_db": None}

    def setup(self) -> None:
        if self._estimator is None:
            self._estimator = self.estimator_factory()
            built = _estimator_identity(self._estimator)
            if built != (self.name, self.version):  # Results would be stored mislabelled.
                self._estimator.close()
                self._estimator = None
                raise HumanoidPoseError(
                    f"The workers' estimator is {built!r}, not {(self.name, self.version)!r}."
                )
        if self.db_path is not None and Path(self.db_path).exists():
            try:
                self._db = open_read_only(self.db_path)
            except Exception:  # Not reachable from this worker: estimate everything.
                self._db = None

    def teardown(self) -> None:
        if self._estimator is not None:
            self._estimator.close()
        if self._db is not None:
            self._db.close()
        self._estimator = self._db = None

    def adopt(self, estimator: PoseEstimator) -> None:
        """Use an estimator already built (in-process runs need not build another)."""
        self._estimator = estimator

    def _known(self, content_hash: str) -> str | None:
        if self._db is None:
            return None
        try:
            row = self._db.execute(
                "SELECT status FROM results WHERE content_hash=? AND estimator=? AND version=?",
                (content_hash, self.name, self.version),
            ).fetchone()
        except Exception:
            return None
        return None if row is None else row[0]

    def __call__(self, item: tuple[int, ImageRecord]) -> _Outcome:
        index, record = item
        start = time.perf_counter()
        try:
            image = validate_image(record.load(), name=f"image of {record.id!r}")
        except Exception as exc:  # Any failure to produce pixels is a skip, never a crash.
            return _Outcome(
                index,
                unloadable_hash(record.source, record.id),
                _skip_status("load", exc),
                seconds=time.perf_counter() - start,
            )
        digest = record.metadata.get(CONTENT_HASH_KEY) or content_hash(image)
        known = self._known(digest)
        if known is not None:
            return _Outcome(index, digest, known, cached=True)
        size = (image.shape[1], image.shape[0])
        try:
            detections = tuple(self._estimator.estimate(image))
        except Exception as exc:
            return _Outcome(
                index,
                digest,
                _skip_status("estimate", exc),
                image_size=size,
                seconds=time.perf_counter() - start,
                estimated=True,
            )
        status = STATUS_OK if detections else STATUS_NO_PERSON
        return _Outcome(
            index, digest, status, detections, size, time.perf_counter() - start, estimated=True
        )


def _skip_status(stage: str, exc: BaseException) -> str:
    if isinstance(exc, UnreadableImageError):
        kind = "unreadable image"
    elif isinstance(exc, HumanoidPoseError):
        kind = f"{stage} failed"
    else:  # Not one of ours: keep the type, it points at a bug or an odd file.
        kind = f"{stage} failed ({type(exc).__name__})"
    message = " ".join(_OBJECT_REPR.sub("", str(exc)).split()) or type(exc).__name__
    return f"{STATUS_SKIPPED}: {kind}: {message}"


def _skip_kind(status: str) -> str:
    return status[len(STATUS_SKIPPED) + 2 :].split(":", 1)[0]


def _estimator_identity(estimator: PoseEstimator) -> tuple[str, str]:
    name, version = getattr(estimator, "name", None), getattr(estimator, "version", None)
    if not isinstance(name, str) or not isinstance(version, str) or not name:
        raise HumanoidPoseError(
            f"{estimator!r} is not a PoseEstimator: it needs str attributes name and version."
        )
    return name, version


def extract_poses(
    records: Iterable[ImageRecord],
    estimator_factory: Callable[[], PoseEstimator],
    db: PoseDatabase,
    *,
    executor: Executor | None = None,
    workers: int | None = None,
    progress: bool = True,
    tag: str | None = None,
    batch_size: int = _DEFAULT_BATCH,
    retry_skipped: bool = False,
    identity: tuple[str, str] | None = None,
) -> ExtractionSummary:
    """Estimate the poses of image records into the pose database, skipping work done.

    Args:
        records: The images, e.g. ``source.search(query, limit)``; consumed lazily.
        estimator_factory: Picklable callable building a :class:`PoseEstimator`,
            e.g. ``BlazePoseEstimator`` or ``functools.partial(BlazePoseEstimator,
            max_people=3)``. Called once per worker, and once here for its name
            and version unless ``identity`` gives them.
        db: Where results go; only this process writes to it.
        executor: Where to run; by default ``LocalExecutor(workers)``.
        workers: Worker processes of the default executor (None: every core).
        progress: Show a tqdm progress bar.
        tag: Search query to tag the records with (see :meth:`PoseDatabase.query`).
        batch_size: Results per commit.
        retry_skipped: Process records again that were skipped before (e.g. after
            a network failure) instead of counting them as done.
        identity: The ``(name, version)`` the factory's estimators have, when known
            without building one (:meth:`BlazePoseEstimator.identity`): this process
            then builds none (BlazePose: 0.5-0.6 s of importing MediaPipe and
            building its graph). Each worker checks it against the estimator it
            builds.

    Worker processes are started with ``spawn``, which re-imports the calling
    script's main module: call this from under ``if __name__ == "__main__":``.

    Returns:
        The :class:`ExtractionSummary`.

    Raises:
        HumanoidPoseError: When the factory does not build a valid estimator, or
            one whose name and version are not ``identity``.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1. Got {batch_size}.")
    start = time.perf_counter()
    executor = executor if executor is not None else LocalExecutor(workers)
    in_process = isinstance(executor, LocalExecutor) and executor.workers == 0
    probe = None
    if identity is None or in_process:
        probe = estimator_factory()
        name, version = _estimator_identity(probe)
        if identity is not None and (name, version) != tuple(identity):
            probe.close()
            raise HumanoidPoseError(
                f"identity {tuple(identity)!r} is not the estimator's {(name, version)!r}."
            )
    else:  # Known without building one here: the workers check it (_ExtractTask.setup).
        name, version = identity
    task = _ExtractTask(estimator_factory, str(db.path), name, version)
    if in_process:
        task.adopt(probe)  # Runs here: use the probe, closed by the task's teardown.
    elif probe is not None:
        probe.close()
    counts: Counter[str] = Counter()
    reasons: Counter[str] = Counter()
    pending_records: dict[int, ImageRecord] = {}
    since_commit = 0

    def outcome(status: str) -> None:
        if status == STATUS_OK:
            counts["with_person"] += 1
        elif status == STATUS_NO_PERSON:
            counts["no_person"] += 1
        else:
            counts["skipped"] += 1
            reasons[_skip_kind(status)] += 1

    def to_do() -> Iterator[tuple[int, ImageRecord]]:
        nonlocal since_commit
        for index, record in enumerate(records):
            counts["total"] += 1
            detections = record.metadata.get(DETECTIONS_KEY)
            if detections is not None:
                _store_annotated(db, record, detections, tag)
                counts["annotated"] += 1
                outcome(STATUS_OK if detections else STATUS_NO_PERSON)
                since_commit += 1
                bar.update()
                continue
            fingerprint = record.metadata.get(FINGERPRINT_KEY)
            done = db.record_status(record.source, record.id, name, version, fingerprint)
            if done is not None and not (retry_skipped and done[1].startswith(STATUS_SKIPPED)):
                if tag is not None:
                    db.add_record(record.provenance(), done[0], tag, fingerprint)
                counts["cached"] += 1
                outcome(done[1])
                bar.update()
                continue
            pending_records[index] = record
            yield index, record

    total = len(records) if hasattr(records, "__len__") else None
    bar = tqdm(total=total, disable=not progress, unit="img", desc=f"{name} poses")
    # Log lines (a skipped image) print above the bar instead of through it.
    redirect = logging_redirect_tqdm() if progress else contextlib.nullcontext()
    try:
        with redirect:
            for out in executor.map_unordered(task, to_do()):
                record = pending_records.pop(out.index)
                if out.status.startswith(STATUS_SKIPPED):
                    logger.warning("Skipped %s %r: %s", record.source, record.id, out.status)
                if out.cached:
                    counts["cached"] += 1
                elif out.estimated or out.status.startswith(STATUS_SKIPPED):
                    if out.estimated:
                        counts["estimated"] += 1
                    db.add_result(
                        StoredResult(
                            out.content_hash,
                            name,
                            version,
                            out.status,
                            out.image_size,
                            out.detections,
                            out.seconds,
                        )
                    )
                db.add_record(
                    record.provenance(), out.content_hash, tag, record.metadata.get(FINGERPRINT_KEY)
                )
                outcome(out.status)
                since_commit += 1
                if since_commit >= batch_size:
                    db.commit()
                    since_commit = 0
                bar.update()
    finally:
        db.commit()
        bar.close()
    summary = ExtractionSummary(
        total=counts["total"],
        estimated=counts["estimated"],
        cached=counts["cached"],
        annotated=counts["annotated"],
        with_person=counts["with_person"],
        no_person=counts["no_person"],
        skipped=counts["skipped"],
        skip_reasons=dict(reasons),
        estimator=name,
        version=version,
        seconds=time.perf_counter() - start,
    )
    logger.info("Extraction: %s", summary)
    return summary


def _store_annotated(
    db: PoseDatabase, record: ImageRecord, detections: Iterable[PoseDetection], tag: str | None
) -> None:
    detections = tuple(detections)
    for det in detections:
        if not isinstance(det, PoseDetection):
            raise HumanoidPoseError(
                f"Record {record.id!r}: metadata[{DETECTIONS_KEY!r}] must hold PoseDetection "
                f"objects. Got {type(det).__name__}."
            )
    digest = record.metadata.get(CONTENT_HASH_KEY) or unloadable_hash(record.source, record.id)
    version = str(record.metadata.get(ANNOTATION_VERSION_KEY, record.source))
    size = detections[0].image_size if detections else record.metadata.get("image_size")
    status = STATUS_OK if detections else STATUS_NO_PERSON
    db.add_result(
        StoredResult(
            digest,
            ANNOTATION_ESTIMATOR,
            version,
            status,
            None if size is None else tuple(size),
            detections,
        )
    )
    db.add_record(record.provenance(), digest, tag)
