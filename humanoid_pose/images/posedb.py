"""The pose database: every estimated image, kept in SQLite so no work is done twice.

Results are keyed by ``(content hash, estimator name, estimator version)``; each
carries a status, ``"ok"`` (at least one person), ``"no_person"`` or
``"skipped: <reason>"``, and its detections. A second table maps every image
record seen, ``(source, record id)``, to its content hash and provenance (url,
licence, attribution), and a third tags records with the search query that
produced them, so the pipeline can ask for "the poses of query q".

Only one process writes (the extraction's main process); it commits in batches,
so a crash or Ctrl-C loses at most the uncommitted batch. The database runs in WAL
mode, so workers may read it concurrently (:func:`open_read_only`).

Two runs sharing one database take turns writing: a write waits up to ``timeout``
for the other's batch, and tries again ``retries`` times; then it fails with a
:class:`PoseDatabaseLockedError` that says what this process had stored (often
nothing). A damaged file fails with a :class:`PoseDatabaseError` saying to delete
it: the database is a cache, every estimate in it can be made again. Text that is
not valid UTF-8 (lone surrogates from undecodable file names or JSON escapes) is
stored with those characters written as ``\\uXXXX``, the same on every write and
lookup.

One concept over 300 lines: one SQLite cache, whose writes, locking, corruption
handling and queries all turn on the same schema.
"""

from __future__ import annotations

import hashlib
import sqlite3
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from humanoid_pose.errors import HumanoidPoseError
from humanoid_pose.images.detection import PoseDetection
from humanoid_pose.skeleton import NUM_KEYPOINTS

__all__ = [
    "PoseDatabase",
    "PoseArrays",
    "StoredResult",
    "STATUS_OK",
    "STATUS_NO_PERSON",
    "STATUS_SKIPPED",
    "PoseDatabaseError",
    "PoseDatabaseLockedError",
    "unloadable_hash",
    "open_read_only",
]

STATUS_OK = "ok"
STATUS_NO_PERSON = "no_person"
STATUS_SKIPPED = "skipped"
"""Prefix of the status of an image that could not be loaded or estimated."""

_SCHEMA_VERSION = 2  # 2 added records.fingerprint; version 1 files are migrated.
_LOCK_RETRIES = 3  # Tries after the first busy timeout, when another process writes.
_RETRY_PAUSE = 0.05  # First pause between tries [s]; doubles, at most 1 s.
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS results (
    content_hash TEXT NOT NULL,
    estimator TEXT NOT NULL,
    version TEXT NOT NULL,
    status TEXT NOT NULL,
    width INTEGER,
    height INTEGER,
    num_people INTEGER NOT NULL,
    seconds REAL,
    created REAL NOT NULL,
    PRIMARY KEY (content_hash, estimator, version)
);
CREATE TABLE IF NOT EXISTS detections (
    content_hash TEXT NOT NULL,
    estimator TEXT NOT NULL,
    version TEXT NOT NULL,
    rank INTEGER NOT NULL,
    score REAL NOT NULL,
    stage TEXT NOT NULL,
    keypoints BLOB NOT NULL,
    confidence BLOB NOT NULL,
    world_keypoints BLOB,
    PRIMARY KEY (content_hash, estimator, version, rank)
);
CREATE TABLE IF NOT EXISTS records (
    source TEXT NOT NULL,
    record_id TEXT NOT NULL,
    content_hash TEXT NOT NULL,
    url TEXT,
    licence TEXT,
    attribution TEXT,
    fingerprint TEXT,
    PRIMARY KEY (source, record_id)
);
CREATE INDEX IF NOT EXISTS records_by_hash ON records (content_hash);
CREATE TABLE IF NOT EXISTS record_tags (
    source TEXT NOT NULL,
    record_id TEXT NOT NULL,
    tag TEXT NOT NULL,
    PRIMARY KEY (source, record_id, tag)
);
"""


class PoseDatabaseError(HumanoidPoseError):
    """A pose database that cannot be opened or read, is damaged, or has an unknown schema."""


class PoseDatabaseLockedError(PoseDatabaseError):
    """Another process held the pose database's write lock through every try."""


def _text(value: Any) -> Any:
    """A str as valid UTF-8 text (lone surrogates as ``\\uXXXX``); other values as they are."""
    if isinstance(value, str) and not value.isascii():
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            return value.encode("utf-8", "backslashreplace").decode("utf-8")
    return value


def _is_busy(exc: sqlite3.Error) -> bool:
    name = getattr(exc, "sqlite_errorname", "") or ""
    text = str(exc).lower()
    return name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED")) or "database is locked" in text


def _is_corrupt(exc: sqlite3.Error) -> bool:
    name = getattr(exc, "sqlite_errorname", "") or ""
    text = str(exc).lower()
    return (
        name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB"))
        or "malformed" in text
        or "not a database" in text
    )


def unloadable_hash(source: str, record_id: str) -> str:
    """Key of a record whose pixels could not be loaded (no content hash exists)."""
    digest = hashlib.sha256(f"{source}\0{record_id}".encode()).hexdigest()
    return f"unloadable:{digest}"


def open_read_only(path: str | Path) -> sqlite3.Connection:
    """A read-only connection, safe beside the writer thanks to WAL mode."""
    return sqlite3.connect(f"file:{Path(path).resolve()}?mode=ro", uri=True, timeout=30.0)


@dataclass(frozen=True, eq=False)
class StoredResult:
    """What the database holds about one image for one estimator.

    Attributes:
        content_hash: The image's content hash.
        estimator: Estimator name.
        version: Estimator version.
        status: ``"ok"``, ``"no_person"`` or ``"skipped: <reason>"``.
        image_size: (width, height) in [px], or None for a skipped image.
        detections: The people found, most confident first.
        seconds: Time spent loading and estimating in [s], if known.
    """

    content_hash: str
    estimator: str
    version: str
    status: str
    image_size: tuple[int, int] | None
    detections: tuple[PoseDetection, ...]
    seconds: float | None = None


@dataclass(frozen=True, eq=False)
class PoseArrays:
    """Detections as arrays, one row per detection (N rows).

    Attributes:
        keypoints: (N, 14, 2) in [px], image y down, NaN where missing.
        confidence: (N, 14) in [0, 1].
        world_keypoints: (N, 14, 3) in [m] (viewer-aligned body frame), NaN where
            missing or when the estimator gave no 3D.
        scores: (N,) detection scores in [0, 1].
        image_sizes: (N, 2) (width, height) in [px].
        ranks: (N,) 0 for the most confident person of an image, 1 for the next...
        content_hashes: (N,) image content hashes.
        estimators: (N,) ``"name/version"`` of the estimator.
        sources, record_ids, urls, licences, attributions: (N,) provenance of the
            image (the first record seen with that content).
    """

    keypoints: np.ndarray
    confidence: np.ndarray
    world_keypoints: np.ndarray
    scores: np.ndarray
    image_sizes: np.ndarray
    ranks: np.ndarray
    content_hashes: np.ndarray
    estimators: np.ndarray
    sources: np.ndarray
    record_ids: np.ndarray
    urls: np.ndarray
    licences: np.ndarray
    attributions: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.scores)
        if self.keypoints.shape != (n, NUM_KEYPOINTS, 2):
            raise ValueError(f"keypoints must have shape ({n}, 14, 2). Got {self.keypoints.shape}.")
        for name in ("confidence", "world_keypoints", "image_sizes", "ranks", "content_hashes"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} must have {n} rows. Got {len(getattr(self, name))}.")

    def __len__(self) -> int:
        return len(self.scores)

    def as_dict(self) -> dict[str, np.ndarray]:
        """The arrays by field name (what :meth:`PoseDatabase.export_npz` saves)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


def _blob(arr: np.ndarray | None) -> bytes | None:
    return None if arr is None else np.ascontiguousarray(arr, dtype="<f8").tobytes()


def _unblob(blob: bytes | None, shape: tuple[int, ...]) -> np.ndarray | None:
    return None if blob is None else np.frombuffer(blob, dtype="<f8").reshape(shape).copy()


class PoseDatabase:
    """SQLite store of pose estimates.

    Args:
        path: Database file; created (with its folder) when missing.
        timeout: How long to wait for a lock held by another connection in [s].

    Raises:
        PoseDatabaseError: When the file is not a pose database of this schema.
    """

    def __init__(
        self, path: str | Path, *, timeout: float = 30.0, retries: int = _LOCK_RETRIES
    ) -> None:
        if not timeout >= 0 or not isinstance(retries, int) or retries < 0:
            raise ValueError(
                f"timeout must be >= 0 [s] and retries an integer >= 0. Got {timeout}, {retries}."
            )
        self.path = Path(path)
        self.timeout = float(timeout)
        self.retries = retries
        self._conn = None
        self._stored = 0  # Results this process committed.
        self._pending = 0  # Results added since the last commit.
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._conn = sqlite3.connect(self.path, timeout=timeout)
            self._retrying(self._open, what="Cannot open pose database")
        except BaseException:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
            raise

    def _open(self) -> None:
        self._conn.execute("PRAGMA journal_mode=WAL")
        # NORMAL is durable across process crashes in WAL mode (only an OS crash
        # can lose the last commits), and much faster than FULL.
        self._conn.execute("PRAGMA synchronous=NORMAL")
        self._conn.executescript(_SCHEMA)
        row = self._conn.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        if row is None:
            self._conn.execute("INSERT INTO meta VALUES ('schema', ?)", (str(_SCHEMA_VERSION),))
            self._conn.commit()
        elif row[0] == "1":
            self._conn.execute("ALTER TABLE records ADD COLUMN fingerprint TEXT")
            self._conn.execute(
                "UPDATE meta SET value=? WHERE key='schema'", (str(_SCHEMA_VERSION),)
            )
            self._conn.commit()
        elif row[0] != str(_SCHEMA_VERSION):
            raise PoseDatabaseError(
                f"{self.path} has schema version {row[0]}; this code reads {_SCHEMA_VERSION}."
            )

    def _retrying(self, fn, *args, what: str = "Pose database"):
        """Run fn, trying again while another process holds the write lock.

        sqlite3 errors come out as :class:`PoseDatabaseError` (locked, damaged, or
        another failure), with the path and what to do.
        """
        for attempt in range(self.retries + 1):
            try:
                return fn(*args)
            except sqlite3.Error as exc:
                if _is_busy(exc) and attempt < self.retries:
                    time.sleep(min(_RETRY_PAUSE * 2.0**attempt, 1.0))
                    continue
                raise self._error(exc, attempt + 1, what) from exc
        raise AssertionError("unreachable")  # pragma: no cover

    def _error(self, exc: sqlite3.Error, tries: int, what: str) -> PoseDatabaseError:
        if _is_busy(exc):
            if self._stored:
                kept = f"the {self._stored} results this process stored before are kept" + (
                    f", its {self._pending} uncommitted ones are not" if self._pending else ""
                )
            else:
                kept = "this process has stored nothing in it"
            return PoseDatabaseLockedError(
                f"{what} {self.path}: it is locked by another process (another run "
                f"estimating into the same cache?); gave up after {tries} tries of "
                f"{self.timeout:g} s. {kept[0].upper()}{kept[1:]}. Run again when the other "
                "process is done, or give this one its own --cache-dir."
            )
        if _is_corrupt(exc):
            return PoseDatabaseError(
                f"{what} {self.path}: it is damaged ({exc}). It is only a cache of "
                f"estimates and can be rebuilt: delete it (and {self.path.name}-wal and "
                f"{self.path.name}-shm beside it, if there) and run again; every image is "
                "then estimated again."
            )
        return PoseDatabaseError(f"{what} {self.path}: {exc}")

    def __repr__(self) -> str:
        return f"PoseDatabase({str(self.path)!r})"

    def __enter__(self) -> PoseDatabase:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Commit and close."""
        if self._conn is not None:
            try:
                self.commit()
            finally:
                self._conn.close()
                self._conn = None

    def commit(self) -> None:
        """Make everything added so far durable."""
        self._retrying(self._conn.commit)
        self._stored += self._pending
        self._pending = 0

    # -- writing -------------------------------------------------------------------

    def add_record(
        self,
        provenance: Mapping[str, Any],
        content_hash: str,
        tag: str | None = None,
        fingerprint: str | None = None,
    ) -> None:
        """Remember an image record, the content it had and the query that found it.

        Args:
            provenance: :meth:`ImageRecord.provenance` (id, source, url, licence,
                attribution).
            content_hash: The content hash of its pixels (or :func:`unloadable_hash`).
            tag: The search query that produced it, if any.
            fingerprint: What the source says identifies this version of the record
                (e.g. a file's size and modification time), if anything.
        """
        source, record_id = _text(provenance["source"]), _text(provenance["id"])
        # An upsert, not INSERT OR REPLACE: the row keeps its rowid, which orders
        # "the first record seen" for provenance.
        self._retrying(
            self._conn.execute,
            "INSERT INTO records (source, record_id, content_hash, url, licence, attribution, "
            "fingerprint) VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT (source, record_id) DO UPDATE "
            "SET content_hash=excluded.content_hash, url=excluded.url, "
            "licence=excluded.licence, attribution=excluded.attribution, "
            "fingerprint=excluded.fingerprint",
            (
                source,
                record_id,
                _text(content_hash),
                _text(provenance.get("url")),
                _text(provenance.get("licence")),
                _text(provenance.get("attribution")),
                _text(fingerprint),
            ),
        )
        if tag is not None:
            self._retrying(
                self._conn.execute,
                "INSERT OR IGNORE INTO record_tags VALUES (?, ?, ?)",
                (source, record_id, _text(tag)),
            )

    def add_result(self, result: StoredResult) -> None:
        """Store (or replace) the result of one image for one estimator."""
        key = (_text(result.content_hash), _text(result.estimator), _text(result.version))
        width, height = result.image_size if result.image_size is not None else (None, None)
        rows = [
            (
                *key,
                rank,
                det.score,
                _text(det.stage),
                _blob(det.keypoints),
                _blob(det.confidence),
                _blob(det.world_keypoints),
            )
            for rank, det in enumerate(result.detections)
        ]
        self._retrying(self._write_result, key, _text(result.status), width, height, result, rows)
        self._pending += 1

    def _write_result(self, key, status, width, height, result, rows) -> None:
        self._conn.execute(
            "DELETE FROM detections WHERE content_hash=? AND estimator=? AND version=?", key
        )
        self._conn.execute(
            "INSERT OR REPLACE INTO results VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (*key, status, width, height, len(result.detections), result.seconds, time.time()),
        )
        self._conn.executemany("INSERT INTO detections VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)

    # -- reading -------------------------------------------------------------------

    def record_status(
        self,
        source: str,
        record_id: str,
        estimator: str,
        version: str,
        fingerprint: str | None = None,
    ) -> tuple[str, str] | None:
        """``(content_hash, status)`` of a record already done by this estimator, else None.

        With a ``fingerprint``, only a record stored with the same fingerprint counts
        (a file replaced under the same name is done again).
        """
        sql = (
            "SELECT r.content_hash, s.status FROM records r JOIN results s "
            "ON s.content_hash = r.content_hash WHERE r.source=? AND r.record_id=? "
            "AND s.estimator=? AND s.version=?"
        )
        args: tuple = (source, record_id, estimator, version)
        if fingerprint is not None:
            sql += " AND r.fingerprint=?"
            args += (fingerprint,)
        row = self._one(sql, args)
        return None if row is None else (row[0], row[1])

    def status(self, content_hash: str, estimator: str, version: str) -> str | None:
        """Status of an image for this estimator, or None when never processed."""
        row = self._one(
            "SELECT status FROM results WHERE content_hash=? AND estimator=? AND version=?",
            (content_hash, estimator, version),
        )
        return None if row is None else row[0]

    def get(self, content_hash: str, estimator: str, version: str) -> StoredResult | None:
        """The stored result of an image for this estimator, or None."""
        key = tuple(_text(k) for k in (content_hash, estimator, version))
        row = self._one(
            "SELECT status, width, height, seconds FROM results "
            "WHERE content_hash=? AND estimator=? AND version=?",
            key,
        )
        if row is None:
            return None
        rows = self._all(
            "SELECT score, stage, keypoints, confidence, world_keypoints FROM detections "
            "WHERE content_hash=? AND estimator=? AND version=? ORDER BY rank",
            key,
        )
        size = None if row[1] is None else (row[1], row[2])
        detections = tuple(
            PoseDetection(
                keypoints=_unblob(kp, (NUM_KEYPOINTS, 2)),
                confidence=_unblob(conf, (NUM_KEYPOINTS,)),
                image_size=size,
                world_keypoints=_unblob(world, (NUM_KEYPOINTS, 3)),
                score=score,
                stage=stage,
            )
            for score, stage, kp, conf, world in rows
        )
        return StoredResult(
            *key, status=row[0], image_size=size, detections=detections, seconds=row[3]
        )

    def counts(self, estimator: str | None = None, version: str | None = None) -> dict[str, int]:
        """Number of images per status (``"ok"``, ``"no_person"``, each skip status)."""
        where, args = _where(estimator=estimator, version=version, prefix="")
        rows = self._all(f"SELECT status, COUNT(*) FROM results {where} GROUP BY status", args)
        return dict(rows)

    def __len__(self) -> int:
        return self._one("SELECT COUNT(*) FROM results")[0]

    def estimators(self) -> list[tuple[str, str]]:
        """The ``(name, version)`` pairs that have results."""
        return self._all(
            "SELECT DISTINCT estimator, version FROM results ORDER BY estimator, version"
        )

    def _one(self, sql: str, args: Sequence[Any] = ()) -> tuple | None:
        args = tuple(_text(a) for a in args)
        return self._retrying(lambda: self._conn.execute(sql, args).fetchone())

    def _all(self, sql: str, args: Sequence[Any] = ()) -> list[tuple]:
        args = tuple(_text(a) for a in args)
        return self._retrying(lambda: self._conn.execute(sql, args).fetchall())

    def query(
        self,
        *,
        estimator: str | None = None,
        version: str | None = None,
        tag: str | None = None,
        source: str | None = None,
        record_ids: Sequence[str] | None = None,
        min_score: float = 0.0,
        top_only: bool = False,
    ) -> PoseArrays:
        """Detections as arrays for the pipeline.

        Args:
            estimator: Only this estimator's results (any when None).
            version: Only this estimator version (any when None).
            tag: Only images a record with this search query produced.
            source: Only images a record of this source produced.
            record_ids: Only these record ids (of ``source`` when given).
            min_score: Only detections scoring at least this, in [0, 1].
            top_only: Only the most confident person of each image.

        Returns:
            :class:`PoseArrays`, rows ordered by content hash, estimator and rank
            (deterministic). Images with no person or skipped contribute no row.
        """
        where, args = _where(estimator=estimator, version=version, prefix="d.")
        clauses = [where[len("WHERE ") :]] if where else []
        clauses.append("d.score >= ?")
        args.append(float(min_score))
        if top_only:
            clauses.append("d.rank = 0")
        if tag is not None or source is not None or record_ids is not None:
            sub, sub_args = ["r.content_hash = d.content_hash"], []
            if source is not None:
                sub.append("r.source = ?")
                sub_args.append(source)
            if record_ids is not None:
                # A temporary table, not "IN (?, ?, ...)": SQLite caps bound variables.
                ids = [(_text(str(i)),) for i in record_ids]
                self._retrying(self._fill_query_ids, ids)
                sub.append("r.record_id IN (SELECT record_id FROM temp.query_ids)")
            if tag is not None:
                sub.append(
                    "EXISTS (SELECT 1 FROM record_tags t WHERE t.source = r.source "
                    "AND t.record_id = r.record_id AND t.tag = ?)"
                )
                sub_args.append(tag)
            clauses.append(f"EXISTS (SELECT 1 FROM records r WHERE {' AND '.join(sub)})")
            args.extend(sub_args)
            # The provenance is a record the query asked for: the same image under
            # another id (a copy, a link, another source) must not stand in for it.
            provenance = " AND ".join(c.replace("r.", "q.") for c in sub)
            provenance_args = list(sub_args)
        else:
            provenance, provenance_args = "q.content_hash = d.content_hash", []
        sql = (
            "SELECT d.content_hash, d.estimator, d.version, d.rank, d.score, d.keypoints, "
            "d.confidence, d.world_keypoints, s.width, s.height, "
            "p.source, p.record_id, p.url, p.licence, p.attribution "
            "FROM detections d JOIN results s ON s.content_hash = d.content_hash "
            "AND s.estimator = d.estimator AND s.version = d.version "
            "LEFT JOIN records p ON p.rowid = (SELECT MIN(q.rowid) FROM records q "
            f"WHERE {provenance}) "
            f"WHERE {' AND '.join(clauses)} "
            "ORDER BY d.content_hash, d.estimator, d.version, d.rank"
        )
        rows = self._all(sql, provenance_args + args)
        n = len(rows)
        kp = np.full((n, NUM_KEYPOINTS, 2), np.nan)
        conf = np.zeros((n, NUM_KEYPOINTS))
        world = np.full((n, NUM_KEYPOINTS, 3), np.nan)
        for i, row in enumerate(rows):
            kp[i] = _unblob(row[5], (NUM_KEYPOINTS, 2))
            conf[i] = _unblob(row[6], (NUM_KEYPOINTS,))
            if row[7] is not None:
                world[i] = _unblob(row[7], (NUM_KEYPOINTS, 3))

        def column(j: int, dtype=str) -> np.ndarray:
            return np.array([("" if r[j] is None else r[j]) for r in rows], dtype=dtype)

        return PoseArrays(
            keypoints=kp,
            confidence=conf,
            world_keypoints=world,
            scores=np.array([r[4] for r in rows], dtype=float),
            image_sizes=np.array([(r[8], r[9]) for r in rows], dtype=int).reshape(n, 2),
            ranks=np.array([r[3] for r in rows], dtype=int),
            content_hashes=column(0),
            estimators=np.array([f"{r[1]}/{r[2]}" for r in rows], dtype=str),
            sources=column(10),
            record_ids=column(11),
            urls=column(12),
            licences=column(13),
            attributions=column(14),
        )

    def content_hashes(
        self, record_ids: Sequence[str], source: str | None = None
    ) -> dict[str, str]:
        """The content hash each of these records was last seen with.

        Args:
            record_ids: Record ids.
            source: Only records of this source (any when None; then an id two
                sources share gives the first stored).

        Returns:
            Record id -> content hash, for the ids the database knows.
        """
        self._retrying(self._fill_query_ids, [(_text(str(i)),) for i in record_ids])
        sql = (
            "SELECT record_id, content_hash FROM records WHERE record_id IN "
            "(SELECT record_id FROM temp.query_ids)"
            + (" AND source = ?" if source is not None else "")
            + " ORDER BY rowid DESC"
        )
        rows = self._all(sql, [source] if source is not None else [])
        return {str(r): str(h) for r, h in rows}

    def _fill_query_ids(self, ids: list[tuple[str]]) -> None:
        self._conn.execute("CREATE TEMP TABLE IF NOT EXISTS query_ids (record_id TEXT PRIMARY KEY)")
        self._conn.execute("DELETE FROM temp.query_ids")
        self._conn.executemany("INSERT OR IGNORE INTO temp.query_ids VALUES (?)", ids)

    def export_npz(self, path: str | Path, **query: Any) -> Path:
        """Save :meth:`query`'s arrays to a compressed ``.npz`` file.

        Args:
            path: Output file (``.npz`` is appended by numpy when missing).
            **query: Filters passed to :meth:`query`.

        Returns:
            The path written.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **self.query(**query).as_dict())
        return path


def _where(*, estimator: str | None, version: str | None, prefix: str) -> tuple[str, list]:
    clauses, args = [], []
    if estimator is not None:
        clauses.append(f"{prefix}estimator = ?")
        args.append(estimator)
    if version is not None:
        clauses.append(f"{prefix}version = ?")
        args.append(version)
    return ("WHERE " + " AND ".join(clauses) if clauses else ""), args
