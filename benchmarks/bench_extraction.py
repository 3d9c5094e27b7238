"""Benchmark of the extraction stage: throughput and the small-person second pass.

Sections (all by default):

* ``throughput``: images/s of bare MediaPipe calls (``Pose.process`` on decoded
  RGB arrays) against our whole path (:func:`extract_poses` on JPEG files:
  read, decode, hash, estimate, map, store in SQLite), with 1 and 2 worker
  processes. Ours runs with ``small_person_search=False`` (the same one
  BlazePose call per image as the bare loop) and, for information, with the
  default second pass. Steady-state rates come from the database's row
  timestamps, after each worker's first result (spawn and model load excluded);
  end-to-end rates include them. Targets: ours >= 90 % of bare per worker;
  2 workers >= 1.7x one.
* ``library``: rendered-library images/s: rendering alone (``record.load()``) and
  the whole extraction of library records, 1 and 2 workers.
* ``small``: detection rate and pixel error against the ground-truth projection
  on rendered-library frames with small, often off-centre people
  (``small_person_share=1``), with and without the second pass; and the same
  on the default library mix.

The machine's cores may be shared with other work: every figure is repeated
(``--repeats``) and the best and the median are printed.

Usage::

    python benchmarks/bench_extraction.py                      # everything, a few minutes
    python benchmarks/bench_extraction.py --sections small --frames 60
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from humanoid_pose.images.estimation import BlazePoseEstimator  # noqa: E402
from humanoid_pose.images.executors import LocalExecutor
from humanoid_pose.images.extraction import extract_poses
from humanoid_pose.images.posedb import PoseDatabase, open_read_only  # noqa: E402
from humanoid_pose.images.sources.folder import FileLoader, LocalFolderSource  # noqa: E402

REAL_PEOPLE = Path(
    os.environ.get(
        "HUMANOID_POSE_REAL_PEOPLE",
        Path(__file__).resolve().parents[2] / "shared" / "data" / "real_people",
    )
)


def make_images(folder: Path, count: int) -> list[Path]:
    """``count`` distinct JPEGs from the real photographs (flips, scales, shifts)."""
    folder.mkdir(parents=True, exist_ok=True)
    photos = [cv2.imread(str(p)) for p in sorted(REAL_PEOPLE.glob("*.jpg"))]
    if not photos:
        raise SystemExit(f"No photographs under {REAL_PEOPLE}.")
    out = []
    for i in range(count):
        img = photos[i % len(photos)]
        k = i // len(photos)
        if k % 2:
            img = img[:, ::-1]
        scale = (1.0, 0.8, 0.65)[(k // 2) % 3]
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        img = np.roll(img, k // 6, axis=1)  # Keeps every file distinct.
        path = folder / f"img{i:04d}.jpg"
        cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 92])
        out.append(path)
    return out


def _bare_worker(paths: list[str], queue) -> None:
    import mediapipe as mp

    images = [FileLoader(p)() for p in paths]
    pose = mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1)
    pose.process(images[0])  # Warm up, as the steady state of ours excludes it.
    start = time.perf_counter()
    for img in images:
        pose.process(img)
    queue.put((len(images), time.perf_counter() - start))
    pose.close()


def bare_rate(paths: list[Path], workers: int) -> float:
    """Images/s of bare ``Pose.process`` calls in ``workers`` parallel processes."""
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    chunks = [[str(p) for p in paths[i::workers]] for i in range(workers)]
    procs = [ctx.Process(target=_bare_worker, args=(c, queue)) for c in chunks]
    for p in procs:
        p.start()
    results = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    # Wall time of the parallel section is the slowest worker's.
    return sum(n for n, _ in results) / max(t for _, t in results)


def ours_rate(folder: Path, workers: int, factory) -> tuple[float, float, float]:
    """(steady-state, end-to-end) images/s of extract_poses into a fresh database,
    and the CPU time of the calling (writing) process per image in [s]."""
    with tempfile.TemporaryDirectory() as tmp:
        db = PoseDatabase(Path(tmp) / "p.sqlite")
        cpu = time.process_time()
        start = time.perf_counter()
        summary = extract_poses(
            LocalFolderSource(folder).search("", 100_000),
            factory,
            db,
            executor=LocalExecutor(workers),
            progress=False,
        )
        total = time.perf_counter() - start
        cpu = time.process_time() - cpu
        db.close()
        con = open_read_only(Path(tmp) / "p.sqlite")
        created = sorted(t for (t,) in con.execute("SELECT created FROM results"))
        con.close()
    assert summary.estimated == len(created), summary
    k = max(workers, 1)
    steady = (len(created) - k) / (created[-1] - created[k - 1])
    return steady, summary.estimated / total, cpu / summary.estimated


def _stats(values: list[float]) -> str:
    return f"best {max(values):6.1f}  median {np.median(values):6.1f}"


def cpu_per_image(folder: Path, paths: list[Path], factory) -> tuple[float, float, float]:
    """(bare, ours, decode) CPU time per image in [s], in this process (all its threads).

    CPU time barely depends on other processes competing for the cores, so this is
    the fair per-worker comparison on a shared machine.
    """
    import mediapipe as mp

    start = time.process_time()
    images = [FileLoader(str(p))() for p in paths]
    decode = (time.process_time() - start) / len(paths)
    pose = mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1)
    pose.process(images[0])
    start = time.process_time()
    for img in images:
        pose.process(img)
    bare = (time.process_time() - start) / len(images)
    pose.close()
    del images
    # Ours pays the model load and first-call warm-up once per run: time a run of
    # one image and a run of all, and take the difference per extra image.
    cpu = []
    for records in (
        list(LocalFolderSource(folder).search("", 1)),
        list(LocalFolderSource(folder).search("", 100_000)),
    ):
        with tempfile.TemporaryDirectory() as tmp:
            db = PoseDatabase(Path(tmp) / "p.sqlite")
            start = time.process_time()
            summary = extract_poses(records, factory, db, workers=0, progress=False)
            cpu.append((time.process_time() - start, summary.estimated))
            db.close()
    ours = (cpu[1][0] - cpu[0][0]) / (cpu[1][1] - cpu[0][1])
    return bare, ours, decode


def section_throughput(n_images: int, repeats: int) -> None:
    print(
        f"\n== throughput: {n_images} JPEGs from the real photographs "
        f"({os.cpu_count()} cores, maybe shared; load average {os.getloadavg()[0]:.1f}) =="
    )
    fast = functools.partial(BlazePoseEstimator, small_person_search=False)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "imgs"
        paths = make_images(folder, n_images)
        cpu = np.array([cpu_per_image(folder, paths, fast) for _ in range(repeats)])
        # Other processes on the cores inflate even CPU time (caches, SMT): the minimum
        # of the repeats is the least disturbed figure, the median the typical one.
        for label, (bare_cpu, ours_cpu, _) in (
            ("min", cpu.min(axis=0)),
            ("median", np.median(cpu, axis=0)),
        ):
            print(
                f"CPU time per image, in-process ({label} of {repeats}): bare "
                f"{bare_cpu * 1e3:.1f} ms, ours one pass {ours_cpu * 1e3:.1f} ms -> ours runs "
                f"at {bare_cpu / ours_cpu:.1%} of bare's rate per core (target >= 90 %)"
            )
        decode_cpu = np.median(cpu[:, 2])
        print(
            f"  of ours, reading + decoding the JPEG alone: {decode_cpu * 1e3:.1f} ms; without "
            f"it ours runs at {bare_cpu / (ours_cpu - decode_cpu):.1%} of bare's rate"
        )
        _, default_cpu, _ = cpu_per_image(folder, paths[:12], BlazePoseEstimator)
        print(f"  ours with the default second pass: {default_cpu * 1e3:.1f} ms CPU per image")
        rates: dict[str, list[float]] = {}
        for _ in range(repeats):
            for workers in (1, 2):
                rates.setdefault(f"bare/{workers}", []).append(bare_rate(paths, workers))
                steady, e2e, main_cpu = ours_rate(folder, workers, fast)
                rates.setdefault(f"ours/{workers}", []).append(steady)
                rates.setdefault(f"ours-e2e/{workers}", []).append(e2e)
                rates.setdefault(f"main-cpu/{workers}", []).append(main_cpu)
                steady, e2e, _ = ours_rate(folder, workers, BlazePoseEstimator)
                rates.setdefault(f"default/{workers}", []).append(steady)
        labels = {
            "bare": "bare Pose.process",
            "ours": "ours (decode+estimate+map+store), one pass",
            "ours-e2e": "ours end-to-end incl. spawn + model load",
            "default": "ours with the default second pass (tiles)",
        }
        for key, label in labels.items():
            for workers in (1, 2):
                vals = rates[f"{key}/{workers}"]
                print(f"{label:48s} {workers} worker(s): {_stats(vals)} img/s")
        for workers in (1, 2):
            ratio = np.median(rates[f"ours/{workers}"]) / np.median(rates[f"bare/{workers}"])
            print(f"ours / bare, {workers} worker(s) (median): {ratio:.2f}  (target >= 0.90)")
        for key in ("bare", "ours"):
            ratio = np.median(rates[f"{key}/2"]) / np.median(rates[f"{key}/1"])
            print(f"{key}: 2 workers / 1 worker (median): {ratio:.2f}  (target >= 1.7)")
        main_ms = np.median(rates["main-cpu/2"]) * 1e3
        print(
            f"CPU time of the main (writing) process per image with 2 workers: {main_ms:.2f} ms "
            "(includes its one-off probe estimator and pool start; a worker needs ~35 ms)"
        )
        print(
            f"load average at the end: {os.getloadavg()[0]:.1f} (other work on the cores "
            "lowers the wall-clock figures and the 2-worker speed-up)"
        )


def section_library(n_images: int, repeats: int) -> None:
    from humanoid_pose.images.sources.library import RenderedLibrary

    print(f"\n== rendered library: {n_images} records of 'standing' ==")
    render_rates = []
    for r in range(repeats):
        records = list(RenderedLibrary(seed=100 + r).search("standing", n_images))
        records[0].load()  # Model compile and GL context, once per process.
        start = time.perf_counter()
        for rec in records[1:]:
            rec.load()
        render_rates.append((len(records) - 1) / (time.perf_counter() - start))
    print(f"render only (record.load(), 1 process): {_stats(render_rates)} img/s")
    for workers in (1, 2):
        steady_rates, e2e_rates = [], []
        for r in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                db = PoseDatabase(Path(tmp) / "p.sqlite")
                start = time.perf_counter()
                summary = extract_poses(
                    RenderedLibrary(seed=200 + r).search("standing", n_images),
                    BlazePoseEstimator,
                    db,
                    executor=LocalExecutor(workers),
                    progress=False,
                )
                e2e_rates.append(summary.total / (time.perf_counter() - start))
                created = sorted(t for (t,) in db._conn.execute("SELECT created FROM results"))
                steady_rates.append((len(created) - workers) / (created[-1] - created[workers - 1]))
                db.close()
        print(
            f"extraction of library records (render+estimate+store), {workers} worker(s): "
            f"steady {_stats(steady_rates)} img/s; end-to-end {_stats(e2e_rates)} img/s"
        )


def _evaluate(records, est: BlazePoseEstimator, deep: BlazePoseEstimator) -> dict:
    """Per frame with a person: median errors of pass 1 alone, of the default two
    passes and of two tile levels (inf when not found), and the final stage."""
    out = {k: [] for k in ("height", "err_first", "err_both", "err_deep", "stage")}
    for rec in records:
        truth = rec.metadata["ground_truth"]
        if truth["group"] == "empty":
            continue
        image = rec.load()
        gt = truth["keypoints_2d"]
        visible = np.isfinite(gt[:, 0])
        if visible.sum() < 7:
            continue  # Mostly outside the frame: nothing to measure.
        first = est.estimate_full_frame(image)
        both = est.estimate(image)
        deeper = both if both else deep.estimate(image)  # Same result when found.
        for key, dets in (("err_first", first), ("err_both", both), ("err_deep", deeper)):
            # Median over the keypoints inside the frame that the detection has.
            err = (
                np.nanmedian(np.linalg.norm(dets[0].keypoints[visible] - gt[visible], axis=1))
                if dets
                else np.inf
            )
            out[key].append(err)
        out["height"].append(truth["person_height_px"])
        out["stage"].append(both[0].stage if both else "-")
    return {k: np.asarray(v) for k, v in out.items()}


def _report(name: str, res: dict[str, np.ndarray]) -> None:
    n = len(res["height"])
    tol = 0.15 * res["height"]  # A detection is correct within 15 % of the person's height.
    print(
        f"{name}: {n} frames with a person, height {np.median(res['height']):.0f} px median "
        f"({res['height'].min():.0f}-{res['height'].max():.0f})"
    )
    for key, label in (
        ("err_first", "full frame only"),
        ("err_both", "with second pass"),
        ("err_deep", "tile_levels=2"),
    ):
        err = res[key]
        found = np.isfinite(err)
        correct = err < tol
        print(
            f"  {label:18s}: detected {found.mean():6.1%}  correct {correct.mean():6.1%}  "
            f"median error of correct {np.median(err[correct]) if correct.any() else np.nan:5.1f}"
            f" px  mean {np.mean(err[correct]) if correct.any() else np.nan:5.1f} px"
        )
    stages, counts = np.unique(res["stage"], return_counts=True)
    print(
        "  stage of the final detection: " + ", ".join(f"{s} {c}" for s, c in zip(stages, counts))
    )


def section_small(frames: int) -> None:
    from humanoid_pose.images.sources.library import RenderedLibrary

    print(f"\n== small people: {frames} rendered frames each ==")
    est, deep = BlazePoseEstimator(), BlazePoseEstimator(tile_levels=2)
    small = RenderedLibrary(seed=7, small_person_share=1.0, crop_share=0.0)
    res = _evaluate(small.search("standing", frames), est, deep)
    _report("small_person_share=1 (12-28 % of the height), 'standing'", res)
    res = _evaluate(small.search("t-pose", frames), est, deep)
    _report("small_person_share=1, 't-pose'", res)
    res = _evaluate(RenderedLibrary(seed=8).search("standing", frames), est, deep)
    _report("default library mix, 'standing'", res)
    blank = np.zeros((480, 640, 3), np.uint8)
    for name, e in (("default", est), ("tile_levels=2", deep)):
        start = time.perf_counter()
        for _ in range(3):
            e.estimate(blank)
        print(
            f"time on a 640x480 frame with nobody, {name}: "
            f"{(time.perf_counter() - start) / 3 * 1e3:.0f} ms"
        )
    est.close()
    deep.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--sections",
        nargs="+",
        default=["throughput", "library", "small"],
        choices=["throughput", "library", "small"],
    )
    parser.add_argument("--images", type=int, default=96, help="JPEGs for throughput")
    parser.add_argument("--library-images", type=int, default=40)
    parser.add_argument("--frames", type=int, default=60, help="frames per small-people set")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if "throughput" in args.sections:
        section_throughput(args.images, args.repeats)
    if "library" in args.sections:
        section_library(args.library_images, args.repeats)
    if "small" in args.sections:
        section_small(args.frames)


if __name__ == "__main__":
    main()
