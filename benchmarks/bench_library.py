"""Rendered library: records/s, images/s, and how well BlazePose sees the renders.

Prints, for one process:
  * ground-truth records per second (FK + projection, no pixels),
  * rendered images per second (warm: models and GL contexts cached),
  * BlazePose (humanoid_pose.images.estimation, full frame and with the small-person
    passes) detection rate and mean keypoint error [px] against the ground-truth
    projection, per group and framing; false detections on empty frames.

Usage: python benchmarks/bench_library.py [--n 120] [--queries "tree pose,t-pose,squat"]
"""

from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from humanoid_pose.images.sources.library import RenderedLibrary  # noqa: E402


def _error(det_kp: np.ndarray, truth_kp: np.ndarray) -> float:
    both = np.isfinite(det_kp).all(1) & np.isfinite(truth_kp).all(1)
    if not both.any():
        return np.nan
    return float(np.linalg.norm(det_kp[both] - truth_kp[both], axis=1).mean())


def _load(record) -> tuple[int, ...]:
    return record.load().shape  # Pixels stay in the worker: only rendering is timed.


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=120, help="images per run (split over queries)")
    parser.add_argument("--queries", default="tree pose,t-pose,squat,warrior ii")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-blazepose", action="store_true")
    parser.add_argument(
        "--workers", type=int, default=0, help="also render in a spawn pool of this many processes"
    )
    args = parser.parse_args()
    queries = [q.strip() for q in args.queries.split(",") if q.strip()]
    per_query = max(1, args.n // len(queries))
    lib = RenderedLibrary(seed=args.seed)

    next(lib.search(queries[0], 1))  # Compile the proportion variants once.
    t0 = time.perf_counter()
    records = [r for q in queries for r in lib.search(q, per_query)]
    t_records = time.perf_counter() - t0
    rate = len(records) / t_records
    print(f"records: {len(records)} in {t_records:.2f} s = {rate:.0f} records/s")

    for r in records[: min(8, len(records))]:  # Warm: one GL context per variant.
        r.load()
    t0 = time.perf_counter()
    images = [r.load() for r in records]
    t_render = time.perf_counter() - t0
    print(
        f"render: {len(images)} images {images[0].shape[1]}x{images[0].shape[0]} in "
        f"{t_render:.2f} s = {len(images) / t_render:.1f} images/s (one process)"
    )
    cpu0 = time.process_time()
    for r in records[:40]:
        r.load()
    cpu = (time.process_time() - cpu0) / min(40, len(records))
    print(f"render CPU time: {1000 * cpu:.1f} ms/image = {1 / cpu:.1f} images/s per core")
    if args.workers > 0:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
            list(pool.map(_load, records[: 4 * args.workers]))  # Start and warm the workers.
            t0 = time.perf_counter()
            count = sum(1 for _ in pool.map(_load, records, chunksize=4))
            dt = time.perf_counter() - t0
        print(f"render, {args.workers} spawn workers: {count / dt:.1f} images/s")
    if args.no_blazepose:
        return

    from humanoid_pose.images.estimation import BlazePoseEstimator

    stats: dict[tuple[str, str], dict[str, list]] = defaultdict(lambda: defaultdict(list))
    times = {"full": 0.0, "full+small": 0.0}
    with BlazePoseEstimator(small_person_search=False) as bare, BlazePoseEstimator() as full:
        for rec, img in zip(records, images):
            truth = rec.metadata["ground_truth"]
            key = (truth["group"], truth["framing"])
            for name, est in (("full", bare), ("full+small", full)):
                t0 = time.perf_counter()
                dets = est.estimate(img)
                times[name] += time.perf_counter() - t0
                stats[key][f"{name}_found"].append(bool(dets))
                if dets and truth["group"] != "empty":
                    err = _error(dets[0].keypoints, truth["keypoints_2d"])
                    stats[key][f"{name}_err"].append(err)
                    stats[key][f"{name}_rel"].append(err / max(truth["person_height_px"], 1.0))
    n = len(images)
    print(
        f"blazepose: {1000 * times['full'] / n:.0f} ms/image full frame, "
        f"{1000 * times['full+small'] / n:.0f} ms/image with small-person passes"
    )
    print(
        f"{'group':8s} {'framing':7s} {'n':>4s} | {'det':>5s} {'err px':>7s} {'err/h':>6s} "
        f"| {'det+':>5s} {'err px':>7s} {'err/h':>6s}"
    )
    for (group, framing), s in sorted(stats.items()):
        count = len(s["full_found"])
        row = [f"{group:8s} {framing:7s} {count:4d}"]
        for name in ("full", "full+small"):
            rate = np.mean(s[f"{name}_found"])
            err = np.nanmean(s[f"{name}_err"]) if s[f"{name}_err"] else np.nan
            rel = np.nanmean(s[f"{name}_rel"]) if s[f"{name}_rel"] else np.nan
            row.append(f"{rate:5.2f} {err:7.1f} {rel:6.3f}")
        print(" | ".join(row))
    people = [(k, s) for k, s in stats.items() if k[0] in ("strong", "weak")]
    for name in ("full", "full+small"):
        found = np.concatenate([s[f"{name}_found"] for _, s in people])
        errs = np.concatenate([s[f"{name}_err"] for _, s in people if s[f"{name}_err"]])
        print(
            f"strong+weak, {name}: detection rate {found.mean():.2f}, "
            f"mean keypoint error {np.nanmean(errs):.1f} px, median {np.nanmedian(errs):.1f} px"
        )


if __name__ == "__main__":
    main()
