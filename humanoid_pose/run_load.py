"""Read a run folder back: pose.json checked field by field, pose.npz without pickles.

A field of the wrong type or shape (a damaged or edited ``pose.json``) is a
:class:`~humanoid_pose.errors.RunFolderError` that names the field, never a bare
``KeyError`` or ``TypeError``; older schema versions lack some sections and read
as runs without them.

One concept over 300 lines: every section of ``pose.json`` and ``pose.npz`` is
read back and checked here, field by field.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from humanoid_pose.balance_report import VERDICTS
from humanoid_pose.errors import RunFolderError
from humanoid_pose.run_records import (
    SavedBalance,
    SavedClustering,
    SavedIK,
    SavedLevel,
    SavedMembers,
    SavedPose2D,
    SavedPose3D,
    SavedTrajectory,
)
from humanoid_pose.run_schema import (
    MEMBER_ARRAYS,
    RUN_ARRAYS,
    SCHEMA,
    SCHEMA_VERSION,
    TRAJECTORY_ARRAYS,
)

__all__ = ["read_run"]

_MAX_DOCUMENT_BYTES = 256 * 2**20  # Largest pose.json read [bytes].
_MAX_ARRAY_BYTES = 1 * 2**30  # Largest pose.npz member read [bytes] (a 10k-image run: ~10 MB).
_MAX_QPOS = 500  # Longest qpos a run may hold.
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
_MISSING = object()


class _Fields:
    """One JSON object of pose.json; each read names its path in pose.json on error."""

    def __init__(self, value: Any, where: str, file: Path) -> None:
        self.file = file
        self.where = where
        if not isinstance(value, Mapping):
            self.fail(where, "an object", value)
        self.value = value

    def fail(self, where: str, expected: str, got: Any) -> None:
        shown = repr(got)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise RunFolderError(
            f"{self.file}: {where or 'the document'} must be {expected}, got {shown} "
            "(a damaged or edited pose.json; write the run again)."
        )

    def path(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        if key not in self.value:
            if default is _MISSING:
                self.fail(self.path(key), "present", "nothing")
            return default
        return self.value[key]

    def text(self, key: str, default: Any = _MISSING, *, optional: bool = False) -> Any:
        v = self.raw(key, default)
        if isinstance(v, str) or (optional and v is None) or v is default:
            return v
        self.fail(self.path(key), "a string", v)

    def flag(self, key: str, default: Any = _MISSING, *, optional: bool = False) -> Any:
        v = self.raw(key, default)
        if isinstance(v, bool) or (optional and v is None) or v is default:
            return v
        self.fail(self.path(key), "true or false", v)

    def integer(self, key: str, default: Any = _MISSING, *, minimum: int | None = None) -> Any:
        v = self.raw(key, default)
        if v is default or (
            isinstance(v, int) and not isinstance(v, bool) and (minimum is None or v >= minimum)
        ):
            return v
        self.fail(self.path(key), "an integer" + ("" if minimum is None else f" >= {minimum}"), v)

    def number(self, key: str, default: Any = _MISSING, *, optional: bool = False) -> Any:
        v = self.raw(key, default)
        if v is default or (optional and v is None):
            return v
        if isinstance(v, int | float) and not isinstance(v, bool):
            try:
                if math.isfinite(v):
                    return float(v)
            except OverflowError:  # An integer past any float.
                pass
        self.fail(self.path(key), "a finite number" + (" or null" if optional else ""), v)

    def object(self, key: str, *, optional: bool = True) -> _Fields | None:
        v = self.raw(key, None if optional else _MISSING)
        if v is None and optional:
            return None
        return _Fields(v, self.path(key), self.file)

    def items(self, key: str, default: Any = _MISSING) -> list[Any]:
        v = self.raw(key, default)
        if v is None and default is not _MISSING:
            return []
        if not isinstance(v, list):
            self.fail(self.path(key), "a list", v)
        return v

    def objects(self, key: str, default: Any = _MISSING) -> list[_Fields]:
        where = self.path(key)
        return [
            _Fields(x, f"{where}[{i}]", self.file) for i, x in enumerate(self.items(key, default))
        ]

    def array(
        self,
        key: str,
        shape: tuple[int | None, ...],
        *,
        optional: bool = False,
        finite: bool = True,
        length: tuple[int, int] | None = None,
    ) -> Any:
        """A numeric array of ``shape`` (None: any size), finite unless told, and a
        first axis within ``length`` (inclusive) when given."""
        v = self.raw(key, None if optional else _MISSING)
        if v is None and optional:
            return None
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError, OverflowError):
            a = None
        if (
            a is None
            or a.ndim != len(shape)
            or any(n is not None and n != m for n, m in zip(shape, a.shape))
            or (finite and not np.isfinite(a).all())
            or (length is not None and not length[0] <= len(a) <= length[1])
        ):
            dims = " x ".join("n" if n is None else str(n) for n in shape)
            bound = "" if length is None else f", n in [{length[0]}, {length[1]}]"
            what = f"an array of shape ({dims}{bound}) of {'finite ' if finite else ''}numbers"
            self.fail(self.path(key), what, v)
        return a


def read_run(run_dir: str | Path) -> dict[str, Any]:
    """The fields of a :class:`~humanoid_pose.learned.LearnedPose` saved in ``run_dir``.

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
    doc = _Fields(value, "", file)
    schema, version = doc.raw("schema", None), doc.raw("schema_version", 0)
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
    arrays = _read_arrays(run / "pose.npz")
    return _fields(doc, arrays)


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


def _fields(doc: _Fields, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    file = doc.file
    clustering, scores = _clustering(doc.object("clustering"), arrays)
    keypoints = doc.object("keypoints") or _Fields({}, "keypoints", file)
    pose_2d = None
    approx_2d = keypoints.array("approximate_2d", (14, 2), optional=True)
    if approx_2d is not None:
        median = keypoints.array("median_2d", (14, 2), optional=True)
        pose_2d = SavedPose2D(approx_2d, approx_2d if median is None else median)
    lifting = doc.object("lifting")
    pose_3d = pose_3d_approximate = None
    lifted = keypoints.array("lifted_3d", (14, 3), optional=True)
    if lifted is not None and lifting is not None and lifting.value:
        members = None
        if all(f"views_{n}" in arrays for n in MEMBER_ARRAYS):
            members = SavedMembers(
                **{n: _vector(arrays, f"views_{n}", file) for n in MEMBER_ARRAYS}
            )
            if len({len(getattr(members, n)) for n in MEMBER_ARRAYS}) != 1:
                raise RunFolderError(f"{file.parent / 'pose.npz'}: views_* differ in length.")
        pose_3d = _pose_3d(lifting, lifted, members)
    approx = None if lifting is None else lifting.object("approximate")
    lifted_approx = keypoints.array("lifted_3d_approximate", (14, 3), optional=True)
    if lifted_approx is not None and approx is not None:
        pose_3d_approximate = _pose_3d(approx, lifted_approx, None)
    targets = doc.object("joint_targets")
    joint_targets = None
    if targets is not None:
        joint_targets = {k: targets.number(k) for k in targets.value}
    limits = doc.object("joint_limits")  # Absent from runs saved before it was added.
    joint_limits = None
    if limits is not None:
        joint_limits = {}
        for k in limits.value:
            lo, hi = limits.array(k, (2,))
            if lo > hi:
                limits.fail(limits.path(k), "[lower, upper] with lower <= upper", [lo, hi])
            joint_limits[k] = (float(lo), float(hi))
    # A free joint (7) and at most a few hundred joints: no humanoid has more.
    qpos = doc.array("qpos", (None,), optional=True, length=(7, _MAX_QPOS))
    ik = None
    ik_doc = doc.object("ik")
    if ik_doc is not None:
        if qpos is None or joint_targets is None:
            doc.fail("qpos and joint_targets", "present beside ik", None)
        ik = SavedIK(
            qpos=qpos,
            joint_targets=dict(joint_targets),
            support=tuple(_texts(ik_doc, "support")),
            com_margin=ik_doc.number("com_margin"),
            iterations=ik_doc.integer("iterations"),
            converged=ik_doc.flag("converged"),
            direction_error=np.radians(
                ik_doc.array("direction_error_deg", (None,), finite=False, length=(0, 100))
            ),
        )
    model = doc.text("model")
    balance = _balance(doc.object("balance"), arrays, model, None if qpos is None else len(qpos))
    counts = doc.object("counts")
    timings = doc.object("timings")
    return {
        "query": doc.text("query"),
        "source": doc.text("source"),
        "seed": doc.integer("seed"),
        "threshold": doc.number("threshold"),
        "model": model,
        "converged": doc.flag("converged"),
        "reason": doc.text("reason"),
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
        "images": [dict(o.value) for o in doc.objects("provenance", [])],
        "counts": (
            {} if counts is None else {k: counts.integer(k, minimum=0) for k in counts.value}
        ),
        "timings": {} if timings is None else {k: timings.number(k) for k in timings.value},
        "arrays": {
            k: v
            for k, v in arrays.items()
            if k in RUN_ARRAYS or k.startswith(("balance_", "views_"))
        },
    }


def _clustering(
    c: _Fields | None, arrays: dict[str, np.ndarray]
) -> tuple[SavedClustering | None, dict[str, Any] | None]:
    if c is None or not c.value:
        return None, None
    file = c.file
    levels_doc = c.objects("levels")
    # Every index into the plausible poses is below their count.
    n_input = c.integer("n_input", minimum=0)
    levels = tuple(
        SavedLevel(
            level=(n := lv.integer("level", minimum=1)),
            kept_size=lv.integer("kept_size", minimum=0),
            discarded_size=lv.integer("discarded_size", minimum=0),
            kept_silhouette=lv.number("kept_silhouette"),
            discarded_silhouette=lv.number("discarded_silhouette"),
            silhouette_method=lv.text("silhouette_method"),
            kept_indices=_indices(arrays, f"level_{n}_kept", file, optional=True, bound=n_input),
        )
        for lv in levels_doc
    )
    consensus = c.object("consensus")
    if consensus is not None:  # The report and the summary table print these.
        for key in ("size", "hierarchy_size", "swapped_labels"):
            consensus.integer(key, minimum=0)
        if consensus.number("radius", None, optional=True) is not None:
            consensus.integer("refinements", minimum=0)
            consensus.number("silhouette")
    clustering = SavedClustering(
        converged=c.flag("converged"),
        threshold=c.number("threshold"),
        metric=c.text("metric", "euclidean"),
        reason=c.text("reason"),
        n_input=n_input,
        indices=_indices(arrays, "final_cluster", file, bound=n_input),
        levels=levels,
        consensus=None if consensus is None else dict(consensus.value),
        stopping_rule=c.text("stopping_rule", "silhouette"),
    )
    scores = None
    if "purity" in c.value:  # Schema 4, a run whose source knew the postures.
        nan = float("nan")
        scores = {
            "purity": np.array([lv.number("purity", nan) for lv in levels_doc], dtype=float),
            "recall": np.array([lv.number("recall", nan) for lv in levels_doc], dtype=float),
            "final_purity": nan if (p := c.number("purity", optional=True)) is None else p,
            "final_recall": nan if (r := c.number("recall", optional=True)) is None else r,
            "n_target": c.integer("n_target", 0),
        }
    return clustering, scores


def _pose_3d(lift: _Fields, keypoints: np.ndarray, members: SavedMembers | None) -> SavedPose3D:
    return SavedPose3D(
        keypoints=keypoints,
        method=lift.text("method"),
        reprojection_error=lift.number("reprojection_error", optional=True),
        reprojection_error_normalized=lift.number(
            "reprojection_error_normalized", None, optional=True
        ),
        members=members,
        noise=lift.number("noise", None, optional=True),
        ambiguity=lift.text("ambiguity", None, optional=True),
        depth_source=_depth_source(lift),
    )


# humanoid_pose.lifting.DEPTH_SOURCES, spelled out: reading a run folder does not
# import the lifting (MuJoCo, mink).
_DEPTH_SOURCES = ("views", "people", "prior")


def _depth_source(lift: _Fields) -> tuple[str, ...] | None:
    value = lift.raw("depth_source", None)
    if value is None:
        return None
    if (
        not isinstance(value, list)
        or len(value) != 14
        or not all(isinstance(v, str) and v in _DEPTH_SOURCES for v in value)
    ):
        lift.fail(lift.path("depth_source"), f"null or 14 of {list(_DEPTH_SOURCES)}", value)
    return tuple(value)


def _balance(
    b: _Fields | None, arrays: dict[str, np.ndarray], model: str, nq: int | None = None
) -> SavedBalance | None:
    if b is None or not b.value:
        return None
    phases = b.objects("phases", [])
    for p in phases:
        p.text("name")
        p.number("start")
    trajectory = None
    if "balance_time" in arrays:
        got = {n: arrays.get(f"balance_{n}") for n in TRAJECTORY_ARRAYS}
        if got["qpos"] is None or got["time"].ndim != 1 or got["qpos"].ndim != 2:
            raise RunFolderError(
                f"{b.file.parent / 'pose.npz'}: balance_time must be (T,) and balance_qpos (T, nq)."
            )
        if any(a is not None and len(a) != len(got["time"]) for a in got.values()):
            raise RunFolderError(f"{b.file.parent / 'pose.npz'}: balance_* differ in length.")
        t, q = got["time"], got["qpos"]
        # What render replays: a finite trajectory in time order, one qpos per sample
        # as long as the run's own (the model's nq).
        if not (np.isfinite(t).all() and np.isfinite(q).all()) or np.any(np.diff(t) < 0):
            raise RunFolderError(
                f"{b.file.parent / 'pose.npz'}: balance_time and balance_qpos must be "
                "finite, the times in order."
            )
        if nq is not None and q.shape[1] != nq:
            raise RunFolderError(
                f"{b.file.parent / 'pose.npz'}: balance_qpos has {q.shape[1]} columns; "
                f"the run's qpos has {nq}."
            )
        trajectory = SavedTrajectory(
            **got,
            phase_names=tuple(p.value["name"] for p in phases),
            phase_starts=np.array([p.value["start"] for p in phases], dtype=float),
            model_name=model,
            model_path=b.text("model_path", ""),
        )
    return SavedBalance(
        upright=b.flag("upright"),
        fell_at=b.number("fell_at", None, optional=True),
        fell_phase=b.text("fell_phase", None, optional=True),
        phases=tuple(dict(p.value) for p in phases),
        repaired=b.flag("repaired", False),
        duration=b.number("duration", None, optional=True),
        document=dict(b.value),
        trajectory=trajectory,
        # Written since floor postures (held / collapsed / not held); older files
        # have only upright, from which the verdict follows.
        verdict=_verdict_word(b),
        verdict_at=b.number("verdict_at", None, optional=True),
        verdict_phase=b.text("verdict_phase", None, optional=True),
    )


def _verdict_word(b: _Fields) -> str:
    word = b.text("verdict", "", optional=True) or ""
    if word and word not in VERDICTS:
        b.fail(b.path("verdict"), f"one of {', '.join(VERDICTS)}", word)
    return word


def _texts(f: _Fields, key: str) -> list[str]:
    values = f.items(key)
    if not all(isinstance(v, str) for v in values):
        f.fail(f.path(key), "a list of strings", values)
    return values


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
