"""Tests of humanoid_pose.images.extraction: skips, caching, resuming after SIGKILL, the
local process pool and the Dask executor."""

from __future__ import annotations

import functools
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from humanoid_pose.errors import HumanoidPoseError
from humanoid_pose.images.detection import PoseDetection
from humanoid_pose.images.estimation import BlazePoseEstimator
from humanoid_pose.images.executors import DaskExecutor, LocalExecutor
from humanoid_pose.images.extraction import ANNOTATION_ESTIMATOR, extract_poses
from humanoid_pose.images.posedb import PoseDatabase, open_read_only
from humanoid_pose.images.sources.base import DETECTIONS_KEY, ImageRecord, content_hash
from humanoid_pose.images.sources.folder import FileLoader, LocalFolderSource
from tests.test_folder_source import write_bad_files
from tests.utils import STANDING_2D

REPO = Path(__file__).resolve().parents[1]
_FAST = functools.partial(BlazePoseEstimator, small_person_search=False)


class LoggingEstimator:
    """BlazePose that appends the content hash of every image it estimates to a file."""

    def __init__(self, log_path: str, delay: float = 0.0) -> None:
        self._inner = BlazePoseEstimator(small_person_search=False)
        self.name = self._inner.name
        self.version = self._inner.version
        self._log = open(log_path, "a", buffering=1)  # noqa: SIM115  closed in close()
        self._delay = delay

    def estimate(self, image_rgb):
        self._log.write(content_hash(image_rgb) + "\n")  # Line-buffered: survives SIGKILL.
        time.sleep(self._delay)
        return self._inner.estimate(image_rgb)

    def close(self):
        self._inner.close()
        self._log.close()


def _variants(real_people_dir: Path, folder: Path, copies: int) -> list[Path]:
    """Distinct JPEGs from the photographs: flipped and shrunk copies."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for path in sorted(real_people_dir.glob("*.jpg")):
        image = cv2.imread(str(path))
        for k in range(copies):
            img = image[:, ::-1] if k % 2 else image
            if k >= 2:
                img = cv2.resize(img, None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA)
            dst = folder / f"{path.stem}_{k}.jpg"
            cv2.imwrite(str(dst), img)
            out.append(dst)
    return out


def _pixel_hash(path: Path) -> str:
    return content_hash(FileLoader(str(path))())


@pytest.fixture(scope="module")
def photo_folder(real_people_dir, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("photos")
    _variants(real_people_dir, root / "walking", 2)
    good = next(iter(sorted(real_people_dir.glob("*.jpg")))).read_bytes()
    write_bad_files(root / "walking", good)
    return root


def test_skips_logged_and_cached(photo_folder, tmp_path, caplog):
    src = LocalFolderSource(photo_folder)
    db = PoseDatabase(tmp_path / "poses.sqlite")
    with caplog.at_level(logging.WARNING, logger="humanoid_pose.images.extraction"):
        summary = extract_poses(
            src.search("walking", 100), _FAST, db, workers=0, progress=False, tag="walking"
        )
    assert summary.total == 18
    assert summary.estimated == 12 and summary.with_person == 12 and summary.cached == 0
    assert summary.skipped == 6 and summary.skip_reasons == {"unreadable image": 6}
    for name in ("empty.jpg", "truncated.jpg", "garbage.jpg", "html.png", "bomb.png", "huge.png"):
        [line] = [r.getMessage() for r in caplog.records if name in r.getMessage()]
        assert "skipped: unreadable image" in line
    assert "object at 0x" not in caplog.text
    poses = db.query(tag="walking")
    assert len(poses) == 12 and np.isfinite(poses.keypoints).all()
    assert sorted(poses.record_ids) == sorted(
        f"walking/{p.name}" for p in (photo_folder / "walking").glob("pose2sim*.jpg")
    )
    # A rerun estimates nothing and reports the same outcomes.
    again = extract_poses(src.search("walking", 100), _FAST, db, workers=0, progress=False)
    assert (again.estimated, again.cached, again.with_person, again.skipped) == (0, 18, 12, 6)
    assert again.skip_reasons == {"unreadable image": 6}
    # Skipped images are retried on request (still unreadable).
    retry = extract_poses(
        src.search("walking", 100), _FAST, db, workers=0, progress=False, retry_skipped=True
    )
    assert (retry.estimated, retry.cached, retry.skipped) == (0, 12, 6)
    db.close()


def test_same_content_under_another_name_is_not_estimated_again(real_people_dir, tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    photo = sorted(real_people_dir.glob("*.jpg"))[0].read_bytes()
    for name in ("a.jpg", "b.jpg", "c.jpg"):
        (folder / name).write_bytes(photo)
    log = tmp_path / "log.txt"
    db = PoseDatabase(tmp_path / "p.sqlite")
    summary = extract_poses(
        LocalFolderSource(folder).search("", 10),
        functools.partial(LoggingEstimator, str(log)),
        db,
        workers=0,
        progress=False,
        batch_size=1,
    )
    assert (summary.estimated, summary.cached, summary.with_person) == (1, 2, 3)
    assert len(log.read_text().split()) == 1
    assert len(db) == 1 and len(db.query(source="folder", record_ids=["c.jpg"])) == 1
    db.close()


def test_annotated_records_skip_estimation(tmp_path):
    det = PoseDetection(STANDING_2D, np.ones(14), (100, 200), None, 1.0, "annotation")
    records = [
        ImageRecord(
            "a",
            "coco",
            FileLoader(str(tmp_path / "missing.jpg")),
            metadata={DETECTIONS_KEY: (det,), "content_hash": "coco:a", "annotation_version": "v1"},
        ),
        ImageRecord(
            "b",
            "coco",
            FileLoader(str(tmp_path / "missing.jpg")),
            metadata={DETECTIONS_KEY: (), "content_hash": "coco:b"},
        ),
    ]
    db = PoseDatabase(tmp_path / "p.sqlite")
    summary = extract_poses(records, _FAST, db, workers=0, progress=False, tag="t")
    assert (summary.annotated, summary.estimated, summary.with_person, summary.no_person) == (
        2,
        0,
        1,
        1,
    )
    poses = db.query(estimator=ANNOTATION_ESTIMATOR, tag="t")
    np.testing.assert_array_equal(poses.keypoints[0], STANDING_2D)
    assert db.status("coco:b", ANNOTATION_ESTIMATOR, "coco") == "no_person"
    bad = [ImageRecord("c", "coco", FileLoader("x"), metadata={DETECTIONS_KEY: ("nope",)})]
    with pytest.raises(HumanoidPoseError, match="PoseDetection"):
        extract_poses(bad, _FAST, db, workers=0, progress=False)
    db.close()


class _NotAnEstimator:
    def close(self):
        pass


def test_factory_must_build_an_estimator(tmp_path):
    with (
        PoseDatabase(tmp_path / "p.sqlite") as db,
        pytest.raises(HumanoidPoseError, match="name and version"),
    ):
        extract_poses([], _NotAnEstimator, db, workers=0, progress=False)


class _Square:
    """A picklable worker task for executor tests."""

    def setup(self):
        self.pid = os.getpid()

    def __call__(self, item):
        return item * item, self.pid

    def teardown(self):
        pass


def test_local_executor_bounded_and_parallel():
    pulled = []

    def items():
        for i in range(40):
            pulled.append(i)
            yield i

    results = []
    for value, _pid in LocalExecutor(2).map_unordered(_Square(), items(), max_in_flight=3):
        results.append(value)
        # Never more than max_in_flight items taken from the stream beyond those done.
        assert len(pulled) - len(results) <= 3
    assert sorted(results) == [i * i for i in range(40)]
    pids = {pid for _, pid in LocalExecutor(2).map_unordered(_Square(), range(20))}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert [v for v, _ in LocalExecutor(0).map_unordered(_Square(), range(3))] == [0, 1, 4]
    with pytest.raises(ValueError):
        LocalExecutor(-1)


def _results(db: PoseDatabase) -> dict:
    q = db.query()
    return {h: (kp, c) for h, kp, c in zip(q.content_hashes, q.keypoints, q.confidence)}


@pytest.mark.slow
def test_process_pool_and_dask_match_in_process(photo_folder, tmp_path):
    """The same database from the in-process run, a 2-process pool and a Dask
    LocalCluster with 2 worker processes (keypoints equal within 1e-6 px)."""
    distributed = pytest.importorskip("distributed")
    src = LocalFolderSource(photo_folder)
    dbs = {}
    for name in ("serial", "pool", "dask"):
        db = PoseDatabase(tmp_path / f"{name}.sqlite")
        if name == "serial":
            summary = extract_poses(
                src.search("walking", 100), _FAST, db, workers=0, progress=False
            )
        elif name == "pool":
            summary = extract_poses(
                src.search("walking", 100), _FAST, db, workers=2, progress=False
            )
        else:
            with (
                distributed.LocalCluster(
                    n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
                ) as cluster,
                distributed.Client(cluster) as client,
            ):
                executor = DaskExecutor(client)
                summary = extract_poses(
                    src.search("walking", 100), _FAST, db, executor=executor, progress=False
                )
                assert executor.workers == 2
        assert (summary.estimated, summary.with_person, summary.skipped) == (12, 12, 6), name
        dbs[name] = db
    reference = _results(dbs["serial"])
    assert len(reference) == 12
    for name in ("pool", "dask"):
        got = _results(dbs[name])
        assert got.keys() == reference.keys()
        for h, (kp, conf) in reference.items():
            np.testing.assert_allclose(got[h][0], kp, atol=1e-6, err_msg=name)
            np.testing.assert_allclose(got[h][1], conf, atol=1e-6, err_msg=name)
        assert dbs[name].counts() == dbs["serial"].counts()
    for db in dbs.values():
        db.close()


def test_dask_executor_needs_a_scheduler():
    pytest.importorskip("distributed")
    with pytest.raises(OSError):
        DaskExecutor("tcp://127.0.0.1:1", timeout=1)  # Nothing listens there.


_KILLED_RUN = textwrap.dedent(
    """
    import functools, signal, sys
    # As at a terminal: a suite started in the background of a non-interactive shell
    # passes SIGINT on ignored, and Python then installs no KeyboardInterrupt handler.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.path.insert(0, {repo!r})
    from humanoid_pose.images.extraction import extract_poses
    from humanoid_pose.images.posedb import PoseDatabase
    from humanoid_pose.images.sources.folder import LocalFolderSource
    from tests.test_extraction import LoggingEstimator

    if __name__ == "__main__":
        folder, db_path, log = sys.argv[1:]
        db = PoseDatabase(db_path)
        extract_poses(LocalFolderSource(folder).search("", 1000),
                      functools.partial(LoggingEstimator, log, 0.05), db, workers=0,
                      progress=False, batch_size=3)
    """
)


def _start_run(script: Path, tmp_path: Path, db_path: Path, log: Path, stderr=subprocess.DEVNULL):
    """Start ``script`` (a _KILLED_RUN) on ``tmp_path/imgs`` in its own process."""
    return subprocess.Popen(
        [sys.executable, str(script), str(tmp_path / "imgs"), str(db_path), str(log)],
        cwd=REPO,
        stderr=stderr,
    )


def _wait_until(proc: subprocess.Popen, condition, seconds: float = 60.0) -> None:
    """Poll ``condition()`` while ``proc`` runs, for at most ``seconds``."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and proc.poll() is None and not condition():
        time.sleep(0.02)


def _committed(db_path: Path) -> set[str]:
    """Content hashes of the results committed to the database (empty before its schema)."""
    if not db_path.exists():
        return set()
    try:
        con = open_read_only(db_path)
    except Exception:  # Not created yet.
        return set()
    try:
        return {h for (h,) in con.execute("SELECT content_hash FROM results")}
    except Exception:  # Schema not created yet.
        return set()
    finally:
        con.close()


def _log_lines(log: Path) -> int:
    return len(log.read_text().split()) if log.exists() else 0


@pytest.mark.slow
def test_killed_extraction_resumes_without_estimating_twice(real_people_dir, tmp_path):
    images = _variants(real_people_dir, tmp_path / "imgs", 4)
    all_hashes = {_pixel_hash(p) for p in images}
    assert len(all_hashes) == 24
    script = tmp_path / "run.py"
    script.write_text(_KILLED_RUN.format(repo=str(REPO)))
    db_path, log1 = tmp_path / "p.sqlite", tmp_path / "log1.txt"
    proc = _start_run(script, tmp_path, db_path, log1)
    try:
        _wait_until(proc, lambda: len(_committed(db_path)) >= 6)
        assert proc.poll() is None, "the run ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    committed = _committed(db_path)
    first_run = set(log1.read_text().split())
    assert 6 <= len(committed) < 24
    assert committed <= first_run
    log2 = tmp_path / "log2.txt"
    db = PoseDatabase(db_path)
    summary = extract_poses(
        LocalFolderSource(tmp_path / "imgs").search("", 1000),
        functools.partial(LoggingEstimator, str(log2)),
        db,
        workers=0,
        progress=False,
    )
    second_run = log2.read_text().split()
    assert len(second_run) == len(set(second_run))
    assert not committed & set(second_run), "an image committed before the kill ran again"
    assert committed | set(second_run) == all_hashes
    assert summary.cached == len(committed) and summary.estimated == 24 - len(committed)
    assert db.counts() == {"ok": 24} and len(db.query()) == 24
    db.close()


@pytest.mark.slow
def test_ctrl_c_commits_what_was_done(real_people_dir, tmp_path):
    """SIGINT (Ctrl-C) mid-run: every image whose result was stored before the
    interrupt is committed, though the batch was not full."""
    images = _variants(real_people_dir, tmp_path / "imgs", 4)
    script = tmp_path / "run.py"
    script.write_text(_KILLED_RUN.format(repo=str(REPO)).replace("batch_size=3", "batch_size=1000"))
    db_path, log = tmp_path / "p.sqlite", tmp_path / "log.txt"
    proc = _start_run(script, tmp_path, db_path, log, stderr=subprocess.PIPE)
    try:
        _wait_until(proc, lambda: _log_lines(log) >= 6)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0 and b"KeyboardInterrupt" in err
    estimated = log.read_text().split()
    committed = _committed(db_path)
    # Nothing was committed by batch (1000 > 24): all rows come from the final commit.
    # At most the image being estimated at the interrupt is lost.
    assert committed <= set(estimated) and len(committed) >= len(estimated) - 1 >= 5
    assert len(committed) < len(images)


def test_dask_executor_without_distributed(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(HumanoidPoseError, match=r"humanoid-pose\[distributed\]"):
        DaskExecutor("tcp://127.0.0.1:8786")


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_pool_workers_exit_when_the_main_process_is_killed(real_people_dir, tmp_path):
    _variants(real_people_dir, tmp_path / "imgs", 4)
    script = tmp_path / "run.py"
    script.write_text(_KILLED_RUN.format(repo=str(REPO)).replace("workers=0", "workers=2"))
    db_path, log = tmp_path / "p.sqlite", tmp_path / "log.txt"
    proc = _start_run(script, tmp_path, db_path, log)
    try:
        _wait_until(proc, lambda: _log_lines(log) >= 2)
        workers = _children(proc.pid)
        assert proc.poll() is None and len(workers) >= 2
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.1)
        lingering = [w for w in workers if _alive(w)]
        for w in lingering:  # Do not leave them behind even when the test fails.
            os.kill(w, signal.SIGKILL)
        assert not lingering, f"orphaned workers {lingering}"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_replaced_file_is_estimated_again(real_people_dir, tmp_path):
    """Same name, new content: the record's fingerprint changed, so it is redone."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    photos = sorted(real_people_dir.glob("*.jpg"))
    target = folder / "a.jpg"
    target.write_bytes(photos[0].read_bytes())
    log = tmp_path / "log.txt"
    factory = functools.partial(LoggingEstimator, str(log))
    with PoseDatabase(tmp_path / "p.sqlite") as db:
        first = extract_poses(
            LocalFolderSource(folder).search("", 5), factory, db, workers=0, progress=False
        )
        again = extract_poses(
            LocalFolderSource(folder).search("", 5), factory, db, workers=0, progress=False
        )
        os.utime(target, ns=(0, 0))  # Touched only: same pixels, found by content hash.
        touched = extract_poses(
            LocalFolderSource(folder).search("", 5), factory, db, workers=0, progress=False
        )
        target.write_bytes(photos[1].read_bytes())
        replaced = extract_poses(
            LocalFolderSource(folder).search("", 5), factory, db, workers=0, progress=False
        )
        assert [s.estimated for s in (first, again, touched, replaced)] == [1, 0, 0, 1]
        assert touched.cached == 1
        [h] = db.query(record_ids=["a.jpg"]).content_hashes
        assert h == _pixel_hash(target)
    assert len(log.read_text().split()) == 2


def test_progress_bar(photo_folder, tmp_path, capsys):
    records = list(LocalFolderSource(photo_folder).search("walking", 3))
    with PoseDatabase(tmp_path / "p.sqlite") as db:
        extract_poses(iter(records), _FAST, db, workers=0, progress=True)
    err = capsys.readouterr().err
    assert "blazepose poses" in err and "3img" in err.replace(" ", "")


def test_log_lines_print_above_the_progress_bar(photo_folder, tmp_path, capsys):
    """A skipped image's warning, logged to a console handler (as the CLI sets up),
    starts its own line instead of running on from the bar (tqdm's
    logging_redirect_tqdm); seen failing without it."""
    import sys

    root = logging.getLogger()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root.addHandler(handler)
    try:
        records = list(LocalFolderSource(photo_folder).search("walking", 100))
        with PoseDatabase(tmp_path / "p.sqlite") as db:
            extract_poses(iter(records), _FAST, db, workers=0, progress=True)
    finally:
        root.removeHandler(handler)
    lines = [ln for ln in capsys.readouterr().err.split("\n") if "skipped:" in ln]
    assert len(lines) == 6
    for line in lines:
        assert line.split("\r")[-1].lstrip().startswith("WARNING"), repr(line)


class _ParentMustNotBuild:
    """A factory that fails if it runs in the process that made it (the parent)."""

    def __init__(self) -> None:
        self.parent = os.getpid()

    def __call__(self):
        if os.getpid() == self.parent:
            raise AssertionError("the estimator was built in the parent process")
        return BlazePoseEstimator(small_person_search=False)


def test_blazepose_identity_without_building_one():
    for kwargs in ({}, {"small_person_search": False, "min_keypoint_confidence": 0.1}):
        est = BlazePoseEstimator(**kwargs)
        try:
            assert BlazePoseEstimator.identity(**kwargs) == (est.name, est.version)
        finally:
            est.close()


def test_known_identity_builds_no_estimator_here(real_people_dir, tmp_path):
    """With ``identity`` the parent builds no estimator (the factory raises if it
    does); a wrong identity is refused by the workers with a clear error, not a
    broken pool (seen as BrokenProcessPool before the worker's error was kept)."""
    identity = BlazePoseEstimator.identity(small_person_search=False)
    with PoseDatabase(tmp_path / "p.sqlite") as db:
        summary = extract_poses(
            LocalFolderSource(real_people_dir).search("", 2),
            _ParentMustNotBuild(),
            db,
            workers=1,
            progress=False,
            identity=identity,
        )
        assert summary.estimated == 2 and summary.version == identity[1]
    with PoseDatabase(tmp_path / "q.sqlite") as db:
        with pytest.raises(HumanoidPoseError, match="workers' estimator is"):
            extract_poses(
                LocalFolderSource(real_people_dir).search("", 2),
                _ParentMustNotBuild(),
                db,
                workers=1,
                progress=False,
                identity=("blazepose", "another version"),
            )
