"""Read a run folder back: pose.json through its schema, pose.npz without pickles.

``pose.json`` is checked against :class:`humanoid_pose.run.schema.PoseDocument`, the
one description its writer checks against too; a field of the wrong type or shape
(a damaged or edited file) is a :class:`~humanoid_pose.errors.RunFolderError` that
names the field, never a bare ``KeyError`` or ``TypeError``. Older schema versions
lack some sections and read as runs without them. What a schema cannot say is
checked here: indices within the clustered poses, arrays of pose.npz against each
other and against the run's qpos.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from humanoid_pose._json import field_path
from humanoid_pose.errors import RunFolderError
from humanoid_pose.run.records import (
    SavedBalance,
    SavedClustering,
    SavedIK,
    SavedLevel,
    SavedMembers,
    SavedPose2D,
    SavedPose3D,
    SavedTrajectory,
)
from humanoid_pose.run.schema import (
    MEMBER_ARRAYS,
    RUN_ARRAYS,
    SCHEMA,
    SCHEMA_VERSION,
    TRAJECTORY_ARRAYS,
    BalanceDoc,
    ClusteringDoc,
    KeypointsDoc,
    LiftDoc,
    PoseDocument,
)

__all__ = ["read_run"]

_MAX_DOCUMENT_BYTES = 256 * 2**20  # Largest pose.json read [bytes].
_MAX_ARRAY_BYTES = 1 * 2**30  # Largest pose.npz member read [bytes] (a 10k-image run: ~10 MB).
# Arrays LearnedPose.save writes beside RUN_ARRAYS, balance_* and views_*.
_OWN_ARRAYS = (
    "qpos",
    "approximate_pose_2d",
    "median_pose_2d",
    "level_poses_2d",
    "pose_3d",
    "pose_3d_approximate",
    "final_cluster",
    "hierarchy_cluster",
)


def _expected(error: Mapping[str, Any]) -> str:
    """What a field must be, in words, from one of pydantic's errors."""
    kind, ctx = error["type"], error.get("ctx") or {}
    words = {
        "missing": "present",
        "extra_forbidden": "absent (not a field of pose.json)",
        "bool_type": "true or false",
        "string_type": "a string",
        "int_type": "an integer",
        "int_from_float": "an integer",
        "float_type": "a finite number",
        "finite_number": "a finite number",
        "list_type": "a list",
        "dict_type": "an object",
        "model_type": "an object",
        "model_attributes_type": "an object",
    }
    if kind in words:
        return words[kind]
    if kind in ("greater_than_equal", "less_than_equal"):
        return f"a number {'>=' if 'ge' in ctx else '<='} {ctx.get('ge', ctx.get('le'))}"
    if kind == "too_short":
        return f"a list of at least {ctx.get('min_length')} items"
    if kind == "too_long":
        return f"a list of at most {ctx.get('max_length')} items"
    if kind == "literal_error":
        return f"one of {ctx.get('expected')}"
    if kind == "value_error":
        return str(ctx.get("error", error["msg"])).removeprefix("must be ")
    return error["msg"]


def _document(value: Any, file: Path) -> PoseDocument:
    """pose.json checked against :class:`PoseDocument`; the first fault named."""
    try:
        return PoseDocument.model_validate(value)
    except ValidationError as exc:
        error = exc.errors(include_url=False)[0]
        shown = repr(error.get("input"))
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise RunFolderError(
            f"{file}: {field_path(tuple(error['loc']))} must be {_expected(error)}, got "
            f"{shown} (a damaged or edited pose.json; write the run again)."
        ) from None


def _array(value: Any) -> np.ndarray | None:
    """A JSON array as floats, null entries NaN; None stays None."""
    return None if value is None else np.array(value, dtype=float)


def read_run(run_dir: str | Path) -> dict[str, Any]:
    """The fields of a :class:`~humanoid_pose.run.learned.LearnedPose` saved in ``run_dir``.

    Args:
        run_dir: A folder written by :meth:`LearnedPose.save`.

    Returns:
        Keyword arguments of ``LearnedPose``.

    Raises:
        FileNotFoundError: When ``pose.json`` is missing.
        RunFolderError: When the schema is unknown or newer than this package's, a
            file is not JSON or not an npz archive, or a field is malformed.
    """
    run = Path(run_dir)
    file = run / "pose.json"
    with open(file, "rb") as fh:  # FileNotFoundError as it is.
        raw = fh.read(_MAX_DOCUMENT_BYTES + 1)
    if len(raw) > _MAX_DOCUMENT_BYTES:
        raise RunFolderError(f"{file} is larger than {_MAX_DOCUMENT_BYTES} bytes.")
    try:
        value = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise RunFolderError(f"{file} is not JSON ({exc}); write the run again.") from None
    if not isinstance(value, Mapping):
        raise RunFolderError(f"{file}: the document must be an object (a damaged pose.json).")
    schema, version = value.get("schema"), value.get("schema_version", 0)
    if (
        schema != SCHEMA
        or not isinstance(version, int)
        or isinstance(version, bool)
        or not 1 <= version <= SCHEMA_VERSION
    ):
        raise RunFolderError(
            f"{file} has schema {schema!r} version {version!r}; this package reads "
            f"{SCHEMA!r} up to version {SCHEMA_VERSION}."
        )
    doc = _document(value, file)
    arrays = _read_arrays(run / "pose.npz")
    return _fields(doc, arrays, file)


def _known_array(name: str) -> bool:
    """Whether pose.npz may hold ``name`` (what LearnedPose.save writes)."""
    return (
        name in RUN_ARRAYS
        or name in _OWN_ARRAYS
        or name.startswith(("balance_", "views_"))
        or (name.startswith("level_") and name.endswith("_kept"))
    )


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    """The known arrays of pose.npz (none without one), each checked by its header
    before it is read: pickled objects are refused, members whose header claims
    more than :data:`_MAX_ARRAY_BYTES` are an error, unknown members are skipped
    unread."""
    if not path.exists():
        return {}
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                name = info.filename.removesuffix(".npy")
                if not _known_array(name):
                    continue
                with archive.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    read_header = {
                        (1, 0): np.lib.format.read_array_header_1_0,
                        (2, 0): np.lib.format.read_array_header_2_0,
                    }.get(version)
                    if read_header is None:
                        raise ValueError(f"{name}: npy format version {version}")
                    shape, _, dtype = read_header(fh)
                    size = math.prod(shape) * dtype.itemsize
                    if size > _MAX_ARRAY_BYTES:
                        raise RunFolderError(
                            f"{path}: {name} claims {size} bytes (shape {shape}); at most "
                            f"{_MAX_ARRAY_BYTES} are read."
                        )
                with archive.open(info) as fh:
                    arrays[name] = np.lib.format.read_array(fh, allow_pickle=False)
    except RunFolderError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, OverflowError) as exc:
        raise RunFolderError(f"{path} is not a readable npz archive ({exc}).") from None
    for name, a in arrays.items():
        if a.dtype.kind not in "biuf":
            raise RunFolderError(f"{path}: {name} must hold numbers, not {a.dtype}.")
    return arrays


def _fields(doc: PoseDocument, arrays: dict[str, np.ndarray], file: Path) -> dict[str, Any]:
    clustering, scores = _clustering(doc.clustering, arrays, file)
    keypoints = doc.keypoints or KeypointsDoc()
    pose_2d = None
    if keypoints.approximate_2d is not None:
        approx_2d = _array(keypoints.approximate_2d)
        median = keypoints.median_2d
        pose_2d = SavedPose2D(approx_2d, approx_2d if median is None else _array(median))
    lifting = doc.lifting
    pose_3d = pose_3d_approximate = None
    if keypoints.lifted_3d is not None and lifting is not None:
        members = None
        if all(f"views_{n}" in arrays for n in MEMBER_ARRAYS):
            members = SavedMembers(
                **{n: _vector(arrays, f"views_{n}", file) for n in MEMBER_ARRAYS}
            )
            if len({len(getattr(members, n)) for n in MEMBER_ARRAYS}) != 1:
                raise RunFolderError(f"{file.parent / 'pose.npz'}: views_* differ in length.")
        pose_3d = _pose_3d(lifting, _array(keypoints.lifted_3d), members)
    approx = None if lifting is None else lifting.approximate
    if keypoints.lifted_3d_approximate is not None and approx is not None:
        pose_3d_approximate = _pose_3d(approx, _array(keypoints.lifted_3d_approximate), None)
    joint_targets = None if doc.joint_targets is None else dict(doc.joint_targets)
    joint_limits = None
    if doc.joint_limits is not None:  # Absent from runs saved before it was added.
        joint_limits = {k: (float(lo), float(hi)) for k, (lo, hi) in doc.joint_limits.items()}
    qpos = _array(doc.qpos)
    ik = None
    if doc.ik is not None:
        if qpos is None or joint_targets is None:
            raise RunFolderError(
                f"{file}: qpos and joint_targets must be present beside ik (a damaged or "
                "edited pose.json; write the run again)."
            )
        ik = SavedIK(
            qpos=qpos,
            joint_targets=dict(joint_targets),
            support=tuple(doc.ik.support),
            com_margin=doc.ik.com_margin,
            iterations=doc.ik.iterations,
            converged=doc.ik.converged,
            direction_error=np.radians(_array(doc.ik.direction_error_deg)),
        )
    balance = _balance(doc.balance, arrays, doc.model, None if qpos is None else len(qpos), file)
    return {
        "query": doc.query,
        "source": doc.source,
        "seed": doc.seed,
        "threshold": doc.threshold,
        "model": doc.model,
        "converged": doc.converged,
        "reason": doc.reason,
        "joint_targets": joint_targets,
        "joint_limits": joint_limits,
        "qpos": qpos,
        "pose_2d": pose_2d,
        "level_poses": _level_poses(arrays, file),
        "pose_3d": pose_3d,
        "pose_3d_approximate": pose_3d_approximate,
        "ik": ik,
        "clustering": clustering,
        "balance": balance,
        "scores": scores,
        "images": [p.model_dump(exclude_unset=True) for p in doc.provenance],
        "counts": dict(doc.counts or {}),
        "timings": dict(doc.timings or {}),
        "arrays": {
            k: v
            for k, v in arrays.items()
            if k in RUN_ARRAYS or k.startswith(("balance_", "views_"))
        },
    }


def _clustering(
    c: ClusteringDoc | None, arrays: dict[str, np.ndarray], file: Path
) -> tuple[SavedClustering | None, dict[str, Any] | None]:
    if c is None:
        return None, None
    # Every index into the plausible poses is below their count.
    levels = tuple(
        SavedLevel(
            level=lv.level,
            kept_size=lv.kept_size,
            discarded_size=lv.discarded_size,
            kept_silhouette=lv.kept_silhouette,
            discarded_silhouette=lv.discarded_silhouette,
            silhouette_method=lv.silhouette_method,
            kept_indices=_indices(
                arrays, f"level_{lv.level}_kept", file, optional=True, bound=c.n_input
            ),
        )
        for lv in c.levels
    )
    consensus = c.consensus
    if consensus is not None and consensus.radius is not None:
        # The report and the summary table print these beside the radius.
        for key in ("refinements", "silhouette"):
            if getattr(consensus, key) is None:
                raise RunFolderError(
                    f"{file}: clustering.consensus.{key} must be present beside its radius "
                    "(a damaged or edited pose.json; write the run again)."
                )
    clustering = SavedClustering(
        converged=c.converged,
        threshold=c.threshold,
        metric=c.metric,
        reason=c.reason,
        n_input=c.n_input,
        indices=_indices(arrays, "final_cluster", file, bound=c.n_input),
        levels=levels,
        consensus=None if consensus is None else consensus.model_dump(exclude_unset=True),
        stopping_rule=c.stopping_rule,
    )
    scores = None
    if "purity" in c.model_fields_set:  # Schema 4, a run whose source knew the postures.
        nan = float("nan")

        def value(v: float | None) -> float:
            return nan if v is None else v

        scores = {
            "purity": np.array([value(lv.purity) for lv in c.levels], dtype=float),
            "recall": np.array([value(lv.recall) for lv in c.levels], dtype=float),
            "final_purity": value(c.purity),
            "final_recall": value(c.recall),
            "n_target": c.n_target,
        }
    return clustering, scores


def _pose_3d(lift: LiftDoc, keypoints: np.ndarray, members: SavedMembers | None) -> SavedPose3D:
    return SavedPose3D(
        keypoints=keypoints,
        method=lift.method,
        reprojection_error=lift.reprojection_error,
        reprojection_error_normalized=lift.reprojection_error_normalized,
        members=members,
        noise=lift.noise,
        ambiguity=lift.ambiguity,
        depth_source=None if lift.depth_source is None else tuple(lift.depth_source),
    )


def _balance(
    b: BalanceDoc | None,
    arrays: dict[str, np.ndarray],
    model: str,
    nq: int | None,
    file: Path,
) -> SavedBalance | None:
    if b is None:
        return None
    phases = b.phases
    npz = file.parent / "pose.npz"
    trajectory = None
    if "balance_time" in arrays:
        got = {n: arrays.get(f"balance_{n}") for n in TRAJECTORY_ARRAYS}
        if got["qpos"] is None or got["time"].ndim != 1 or got["qpos"].ndim != 2:
            raise RunFolderError(f"{npz}: balance_time must be (T,) and balance_qpos (T, nq).")
        if any(a is not None and len(a) != len(got["time"]) for a in got.values()):
            raise RunFolderError(f"{npz}: balance_* differ in length.")
        t, q = got["time"], got["qpos"]
        # What render replays: a finite trajectory in time order, one qpos per sample
        # as long as the run's own (the model's nq).
        if not (np.isfinite(t).all() and np.isfinite(q).all()) or np.any(np.diff(t) < 0):
            raise RunFolderError(
                f"{npz}: balance_time and balance_qpos must be finite, the times in order."
            )
        if nq is not None and q.shape[1] != nq:
            raise RunFolderError(
                f"{npz}: balance_qpos has {q.shape[1]} columns; the run's qpos has {nq}."
            )
        trajectory = SavedTrajectory(
            **got,
            phase_names=tuple(p.name for p in phases),
            phase_starts=np.array([p.start for p in phases], dtype=float),
            model_name=model,
            model_path=b.model_path,
        )
    return SavedBalance(
        upright=b.upright,
        fell_at=b.fell_at,
        fell_phase=b.fell_phase,
        phases=tuple(p.model_dump(exclude_unset=True) for p in phases),
        repaired=b.repaired,
        duration=b.duration,
        document=b.model_dump(exclude_unset=True),
        trajectory=trajectory,
        # Written since floor postures (held / collapsed / not held); older files
        # have only upright, from which the verdict follows.
        verdict=b.verdict or "",
        verdict_at=b.verdict_at,
        verdict_phase=b.verdict_phase,
    )


def _vector(arrays: dict[str, np.ndarray], name: str, file: Path) -> np.ndarray:
    a = arrays[name]
    if a.ndim != 1:
        raise RunFolderError(f"{file.parent / 'pose.npz'}: {name} must be 1-D, not {a.shape}.")
    return a


def _indices(
    arrays: dict[str, np.ndarray],
    name: str,
    file: Path,
    *,
    optional: bool = False,
    bound: int | None = None,
) -> np.ndarray | None:
    a = arrays.get(name)
    if a is None:
        return None if optional else np.zeros(0, dtype=np.int64)
    if (
        a.ndim != 1
        or a.dtype.kind not in "iu"
        or (a.size and (a.min() < 0 or (bound is not None and a.max() >= bound)))
    ):
        below = "" if bound is None else f" below n_input = {bound}"
        raise RunFolderError(
            f"{file.parent / 'pose.npz'}: {name} must be 1-D non-negative integers{below}."
        )
    return a


def _level_poses(arrays: dict[str, np.ndarray], file: Path) -> np.ndarray | None:
    a = arrays.get("level_poses_2d")
    if a is not None and (a.ndim != 3 or a.shape[1:] != (14, 2)):
        raise RunFolderError(f"{file.parent / 'pose.npz'}: level_poses_2d must be (L, 14, 2).")
    return a
