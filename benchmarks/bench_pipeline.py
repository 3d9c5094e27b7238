"""Wall time per stage and end to end of the whole job (learn_pose + save).

For N images (default 300) of the built-in library with a fresh pose database
(nothing cached), prints each stage's time and share of the total, and the end
to end time with the video, against the target of 30 s on 2 cores, and the video
of the whole balance trajectory against its target of 8 s.

    python benchmarks/bench_pipeline.py [--images 300] [--query "tree pose"] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # Read once, when mujoco is imported.

from humanoid_pose import learn_pose  # noqa: E402

TARGET_S = 30.0  # The whole job for 300 images on 2 cores, video included.
VIDEO_TARGET_S = 8.0  # The video of the whole balance trajectory at 640x480.


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=300)
    parser.add_argument("--query", default="tree pose")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = learn_pose(
            args.query,
            n_images=args.images,
            cache_dir=Path(tmp) / "cache",
            workers=args.workers,
            progress=False,
        )
        result.save(Path(tmp) / "run", video=True)
        total = time.perf_counter() - t0
    print(f"{args.query!r}, {args.images} images, {os.cpu_count()} cores, fresh cache")
    print(f"{'stage':<12} {'time [s]':>9} {'share':>7}")
    for stage, seconds in result.timings.items():
        print(f"{stage:<12} {seconds:9.2f} {seconds / total:7.1%}")
    other = total - sum(result.timings.values())
    print(f"{'(other)':<12} {other:9.2f} {other / total:7.1%}   imports, model loading, saving")
    ratio = total / TARGET_S
    print(f"{'end to end':<12} {total:9.2f}   target {TARGET_S:.0f} s: ratio {ratio:.2f}")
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


if __name__ == "__main__":
    main()
