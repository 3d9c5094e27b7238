"""Wall time per stage and end to end of the whole job (learn_pose + save), beside floors.

For N images (default 300) of the built-in library with a fresh pose database
(nothing cached), prints each stage's time and share of the total, the end to end
time with the video against the target of 20 s on 2 cores, and, measured in the
same run after it, the floors the stages cannot go below with today's parts:

* library rendering alone: the same N images rendered by the same number of
  worker processes, nothing else done with them;
* BlazePose alone: one full-frame pass of the bare model (MediaPipe's legacy
  ``Pose.process``) on those images, in the same number of workers, the images
  already in the workers' memory (model loading counted apart);
* the estimation stage's floor: the worker that took longest to render its share
  and run BlazePose on it, the two above back to back;
* the video's frames alone (the same frames and cameras, drawn and dropped) and
  their H.264 encoding alone (the drawn frames piped to ffmpeg).

Each floor is printed with the stage's ratio to it. ``--profile PATH`` writes a
cProfile of the run (``python -m pstats PATH``) and prints its 25 costliest calls.

    python benchmarks/bench_pipeline.py [--images 300] [--query "tree pose"] [--workers 2]
                                        [--profile run.prof] [--no-floors]
"""

from __future__ import annotations

import argparse
import cProfile
import multiprocessing as mp
import os
import pstats
import tempfile
import time
from itertools import islice
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # Read once, when mujoco is imported.

import numpy as np  # noqa: E402

from humanoid_pose import learn_pose  # noqa: E402

TARGET_S = 20.0  # The whole job for 300 images on 2 cores, video included (issue 32).
VIDEO_TARGET_S = 4.0  # The video of the tree pose's trajectory at 640x480, 30 fps.


def _render_share(records: list) -> tuple[float, list[np.ndarray]]:
    """In a worker: render each record's image; (seconds, images)."""
    t0 = time.perf_counter()
    images = [r.load() for r in records]
    return time.perf_counter() - t0, images


def _blazepose_share(images: list[np.ndarray]) -> tuple[float, float]:
    """In a worker: (model loading [s], one full-frame pass per image [s])."""
    from humanoid_pose.images.estimation import BlazePoseEstimator

    t0 = time.perf_counter()
    estimator = BlazePoseEstimator()
    pose = estimator._pose  # The bare model: no tiles, no mapping, no checks.
    load = time.perf_counter() - t0
    t0 = time.perf_counter()
    for image in images:
        pose.process(image)
    seconds = time.perf_counter() - t0
    estimator.close()
    return load, seconds


def stage_floors(query: str, n_images: int, workers: int, result) -> dict[str, float]:
    """The floors of the module docstring [s], measured now."""
    from humanoid_pose.images.sources import get_source

    records = list(islice(get_source("library", seed=0).search(query, n_images), n_images))
    shares = [records[k::workers] for k in range(workers)]
    ctx = mp.get_context("spawn")  # As the pipeline's workers.
    with ctx.Pool(workers) as pool:
        t0 = time.perf_counter()
        rendered = pool.map(_render_share, shares)
        render_wall = time.perf_counter() - t0
    images = [imgs for _, imgs in rendered]
    with ctx.Pool(workers) as pool:
        t0 = time.perf_counter()
        estimated = pool.map(_blazepose_share, images)
        blaze_wall = time.perf_counter() - t0
    per_worker = [r + e for (r, _), (_, e) in zip(rendered, estimated)]
    floors = {
        "library rendering": render_wall,
        "BlazePose (bare, one pass)": max(e for _, e in estimated),
        "BlazePose model loading": max(load for load, _ in estimated),
        "BlazePose wall with loading": blaze_wall,
        "estimation": max(per_worker),
    }
    if result.balance is not None and result.balance.trajectory is not None:
        floors.update(video_floors(result))
    return floors


def video_floors(result) -> dict[str, float]:
    """Draw the pose video's frames without encoding, then encode them without drawing."""
    from humanoid_pose.pictures import camera as hp_camera
    from humanoid_pose.pictures import render
    from humanoid_pose.robot.model import load_humanoid

    traj = result.balance.trajectory
    humanoid = load_humanoid(traj.model_name)
    model = humanoid.model
    fps = render.DEFAULT_FPS
    frames = render._trajectory_frames(traj, model.nq, fps)
    cameras = render._pose_video_cameras(humanoid, traj, frames, fps, 15.0, None)
    t0 = time.perf_counter()
    drawn = list(
        render._iter_frames(
            model, frames, cameras, hp_camera.DEFAULT_WIDTH, hp_camera.DEFAULT_HEIGHT, False,
            multisample=False,
        )
    )  # fmt: skip
    draw = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        render.write_video(drawn, Path(tmp) / "floor.mp4", fps, preset="veryfast")
        encode = time.perf_counter() - t0
    return {"video frames (draw only)": draw, "video encoding (encode only)": encode}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=300)
    parser.add_argument("--query", default="tree pose")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--profile", type=Path, default=None, help="write a cProfile here")
    parser.add_argument("--no-floors", action="store_true", help="the run only")
    args = parser.parse_args()
    workers = args.workers or os.cpu_count() or 1
    profiler = cProfile.Profile() if args.profile else None
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        if profiler is not None:
            profiler.enable()
        result = learn_pose(
            args.query,
            n_images=args.images,
            cache_dir=Path(tmp) / "cache",
            workers=workers,
            progress=False,
        )
        result.save(Path(tmp) / "run", video=True)
        if profiler is not None:
            profiler.disable()
        total = time.perf_counter() - t0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"{args.query!r}, {args.images} images, {workers} workers, {os.cpu_count()} cores, "
        f"fresh cache; load average at the end {load:.2f}"
    )
    floors = {} if args.no_floors else stage_floors(args.query, args.images, workers, result)
    print(f"{'stage':<12} {'time [s]':>9} {'share':>7}   floor [s] (ratio)")
    beside = {"estimation": ["estimation"], "video": [k for k in floors if k.startswith("video")]}
    for stage, seconds in result.timings.items():
        notes = [
            f"{floors[k]:.2f} {k if k != stage else ''} ({seconds / floors[k]:.2f}x)".replace(
                "  ", " "
            )
            for k in beside.get(stage, [])
            if floors.get(k)
        ]
        print(f"{stage:<12} {seconds:9.2f} {seconds / total:7.1%}   {'; '.join(notes)}")
    other = total - sum(result.timings.values())
    print(f"{'(other)':<12} {other:9.2f} {other / total:7.1%}   imports, model loading, saving")
    ratio = total / TARGET_S
    print(f"{'end to end':<12} {total:9.2f}   target {TARGET_S:.0f} s: ratio {ratio:.2f}")
    for name, seconds in floors.items():
        print(f"  floor: {name:<30} {seconds:7.2f} s")
    if "video" in result.timings and result.balance is not None:
        video = result.timings["video"]
        sim = result.balance.duration
        print(
            f"video of the whole trajectory ({sim:.1f} s simulated, 640x480): {video:.2f} s "
            f"(with the still); target {VIDEO_TARGET_S:.0f} s: ratio {video / VIDEO_TARGET_S:.2f}"
        )
        print(
            f"balance: upright={result.balance.upright}, repaired={result.balance.repaired}, "
            f"phases {[p['name'] for p in result.balance.phases]}"
        )
    print(f"converged: {result.converged}; counts: {result.counts}")
    if profiler is not None:
        profiler.dump_stats(args.profile)
        print(f"\nprofile written to {args.profile}; its 25 costliest calls (cumulative):")
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(25)


if __name__ == "__main__":
    main()
