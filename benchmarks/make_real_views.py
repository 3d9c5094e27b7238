"""Write ``tests/data/pose2sim_views.npz``: the Pose2Sim demo's frames the cameras agree on.

Reads pose2sim's wheel (``real_views.find_pose2sim_wheel``; ``pip download --no-deps
pose2sim==0.10.49 -d /tmp/p2s``), runs BlazePose on every frame of the four
videos, synchronizes them, and keeps every ``--step``-th frame whose four-camera
triangulation (left/right labels as the cameras agree) reprojects within
``--max-error`` px. Also copies the package's licence beside the file.

Saved arrays (C cameras, K kept frames): ``keypoints`` (C, K, 14, 2) BlazePose 2D
[px] as detected (labels not corrected), ``world_keypoints`` (C, K, 14, 3)
BlazePose's own 3D [m], ``swapped`` (C, K) whether the cameras' agreement says
that detection has left and right swapped, ``frame`` (C, K) the frame index in
each video, ``image_size`` (C, 2) [px], and each camera's ``matrix`` (C, 3, 3),
``distortion`` (C, 5), ``rotation`` (C, 3, 3, world -> camera) and ``centre``
(C, 3) [m]; ``triangulation_error`` (K,) [px].

Run:  python benchmarks/make_real_views.py [--wheel PATH] [--step 5] [--max-error 15]
"""

from __future__ import annotations

import argparse
import os
import zipfile

os.environ.setdefault("MUJOCO_GL", "egl")

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # The repository: tests' helpers.

import numpy as np  # noqa: E402

from tests import real_views as rv  # noqa: E402

LICENSE = rv.REAL_VIEWS.with_name("pose2sim_views_LICENSE.txt")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheel", default=None)
    parser.add_argument("--step", type=int, default=5)
    parser.add_argument("--max-error", type=float, default=15.0, help="[px]")
    args = parser.parse_args()
    wheel = rv.find_pose2sim_wheel(args.wheel)
    cameras = rv.read_calibration(wheel)
    uv, world, sizes = [], [], []
    for cam in cameras:
        u, w, size = rv.detect(rv.video_frames(wheel, cam.name))
        uv.append(u)
        world.append(w)
        sizes.append(size)
        print(f"{cam.name}: {len(u)} frames, {size[0]}x{size[1]} px, keypoints missing "
              f"{np.isnan(u[..., 0]).mean():.1%}")  # fmt: skip
    n = min(len(u) for u in uv)
    uv = np.array([u[:n] for u in uv])
    world = np.array([w[:n] for w in world])
    offsets = rv.synchronize(uv, cameras, reference=0)
    print(f"frame offsets against {cameras[0].name}: {offsets.tolist()}")
    first, last = max(0, -offsets.min()), n - max(0, offsets.max())
    kept = {k: [] for k in ("frame", "swapped", "error")}
    for f in range(first, last, args.step):
        frames = f + offsets
        points = {c: rv.undistort(uv[c, frames[c]], cameras[c]) for c in range(len(cameras))}
        swapped, err = rv.consistent_labels(points, cameras, anchor=0)
        print(f"frame {f}: triangulation {err:.1f} px, swapped {swapped}")
        if err <= args.max_error:
            kept["frame"].append(frames)
            kept["swapped"].append([swapped[c] for c in range(len(cameras))])
            kept["error"].append(err)
    frame = np.array(kept["frame"]).T
    cams = range(len(cameras))
    np.savez_compressed(
        rv.REAL_VIEWS,
        keypoints=np.array([uv[c, frame[c]] for c in cams]),
        world_keypoints=np.array([world[c, frame[c]] for c in cams]),
        swapped=np.array(kept["swapped"]).T,
        frame=frame,
        image_size=np.array(sizes),
        matrix=np.array([c.matrix for c in cameras]),
        distortion=np.array([c.distortion for c in cameras]),
        rotation=np.array([c.rotation for c in cameras]),
        centre=np.array([c.centre for c in cameras]),
        triangulation_error=np.array(kept["error"]),
    )
    with zipfile.ZipFile(wheel) as zf:
        name = next(n for n in zf.namelist() if n.endswith("licenses/LICENSE"))
        LICENSE.write_bytes(zf.read(name))
    print(f"{frame.shape[1]} frames kept -> {rv.REAL_VIEWS} (licence: {LICENSE.name})")


if __name__ == "__main__":
    main()
