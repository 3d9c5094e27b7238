"""Lifting real photos of a real person, against the cameras the lift is not shown.

Data: ``tests/data/pose2sim_views.npz`` (``real_views.py``; made by
``make_real_views.py`` from the Pose2Sim demo, BSD-3-Clause): BlazePose 2D of
one person in a motion-capture room, the same instant seen by four calibrated
cameras (1080-1088 x 1920 px; the person's keypoints 550-780 px high), 18 frames
the cameras agree on. The truth is the triangulation of the *other* cameras' keypoints, so no
lift is measured against its own input; left/right labels as the four cameras
agree (BlazePose swaps them on some back views; the lifts are given the
corrected labels, so this measures lifting, not labelling).

* **One view**: every camera's photo lifted alone, the truth triangulated from
  the other three: ``lift`` (default: a typical phone lens for the image size),
  the same told the calibrated lens, BlazePose's own 3D (``"blazepose"``), and
  the flat guess; the lift's camera azimuth against the calibrated one.
* **Two views**: ``lift_views`` on every pair of cameras, the truth triangulated
  from the other pair; beside it the mean of the pair's single-view lifts and
  flat guesses; the error of each member's estimated azimuth seen from the body,
  and of the angle between the two cameras.

PA-MPJPE [mm] over the keypoints the truth has, mean / median / worst; angles in
degrees. Run:  python benchmarks/bench_real_views.py
"""

from __future__ import annotations

import itertools
import logging
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # The repository: tests' helpers.

import numpy as np  # noqa: E402

from humanoid_pose import lifting  # noqa: E402
from humanoid_pose.lifting.camera import view_angles  # noqa: E402
from tests import real_views as rv  # noqa: E402


def single_lifts(real: rv.RealViews) -> tuple[dict[tuple[int, int], lifting.Pose3D], float]:
    """The default single-view lift of every photo with every keypoint, by (camera,
    frame), and the mean CPU time per lift [s]."""
    lifts, cpu = {}, []
    for c, k in itertools.product(range(len(real.cameras)), range(real.keypoints.shape[1])):
        if np.isfinite(real.keypoints[c, k]).all():  # cam03 misses keypoints: one view needs all.
            t0 = time.process_time()
            lifts[c, k] = lifting.lift(real.keypoints[c, k], image_size=real.image_size(c))
            cpu.append(time.process_time() - t0)
    return lifts, float(np.mean(cpu))


def single_view(real: rv.RealViews, lifts: dict, cpu: float) -> None:
    n_cams = len(real.cameras)
    rows: dict[str, list[float]] = {k: [] for k in ("flat", "default", "lens", "blazepose")}
    az_err = []
    for (c, k), default in lifts.items():
        u, cam = real.keypoints[c, k], real.cameras[c]
        gt = real.truth(k, tuple(o for o in range(n_cams) if o != c))
        lens = lifting.lift(
            u, focal_length=float(cam.matrix[0, 0]), principal_point=cam.matrix[:2, 2]
        )
        world = real.world_keypoints[c, k][None]
        blaze = lifting.lift(u, "blazepose", image_size=real.image_size(c), world_keypoints=world)
        for name, pose in (("default", default), ("lens", lens), ("blazepose", blaze)):
            rows[name].append(rv.pa_mpjpe_mm(pose.keypoints, gt))
        rows["flat"].append(rv.pa_mpjpe_mm(lifting.flat_lift(u), gt))
        found = float(view_angles(default.camera.rotation)[0])
        az_err.append(rv.angle_difference(found, real.azimuth[c, k]))
    flat = np.array(rows["flat"])
    print(f"one view: {len(flat)} photos with every keypoint, the truth from the other 3 cameras")
    head = ("method", "mean", "median", "worst", "worst-flat", ">flat+10")
    print("  {:<16} {:>6} {:>7} {:>6} {:>10} {:>8}".format(*head))
    labels = {"lens": "calibrated lens"}
    for name, values in rows.items():
        v = np.array(values)
        print(
            f"  {labels.get(name, name):<16} {v.mean():6.1f} {np.median(v):7.1f} {v.max():6.1f} "
            f"{(v - flat).max():10.1f} {int(np.sum(v - flat > 10.0)):8d}"
        )
    az = np.abs(az_err)
    print(
        f"  default lift's camera azimuth error: median {np.median(az):.0f} deg, worst "
        f"{az.max():.0f}; {cpu:.2f} s CPU per lift\n"
    )


def two_views(real: rv.RealViews, lifts: dict) -> None:
    n_cams, n_frames = real.keypoints.shape[:2]
    print("two views (lift_views), the truth from the other two cameras:")
    print(
        f"  {'cameras':<14} {'between':>7} {'views':>14} {'single':>7} {'flat':>6} "
        f"{'member az err':>13} {'angle err':>9} {'undecided':>9} {'s/call':>6}"
    )
    total = {"views": [], "single": [], "flat": []}
    for pair in itertools.combinations(range(n_cams), 2):
        rest = tuple(c for c in range(n_cams) if c not in pair)
        sizes = real.data["image_size"][list(pair)]
        err = {"views": [], "single": [], "flat": []}
        az_err, angle_err, between, times, undecided = [], [], [], [], 0
        for k in range(n_frames):
            gt = real.truth(k, rest)
            t0 = time.process_time()
            res = lifting.lift_views(real.keypoints[list(pair), k], noise=0.01, image_size=sizes)
            times.append(time.process_time() - t0)
            undecided += res.ambiguity is not None
            err["views"].append(rv.pa_mpjpe_mm(res.keypoints, gt))
            singles = [rv.pa_mpjpe_mm(lifts[c, k].keypoints, gt) for c in pair if (c, k) in lifts]
            err["single"].append(np.mean(singles) if singles else np.nan)
            err["flat"].append(
                np.mean([rv.pa_mpjpe_mm(lifting.flat_lift(real.keypoints[c, k]), gt) for c in pair])
            )
            truth_az = real.azimuth[list(pair), k]
            az_err += [
                abs(rv.angle_difference(a, t)) for a, t in zip(res.members.azimuth, truth_az)
            ]
            est = res.members.azimuth[1] - res.members.azimuth[0]
            angle_err.append(abs(rv.angle_difference(est, truth_az[1] - truth_az[0])))
            between.append(abs(rv.angle_difference(truth_az[1], truth_az[0])))
        names = "+".join(real.cameras[c].name for c in pair)
        print(
            f"  {names:<14} {np.mean(between):7.0f} {np.mean(err['views']):6.1f} / "
            f"{max(err['views']):5.1f} {np.nanmean(err['single']):7.1f} "
            f"{np.mean(err['flat']):6.1f} "
            f"{np.median(az_err):13.0f} {np.median(angle_err):9.0f} {undecided:9d} "
            f"{np.mean(times):6.2f}"
        )
        for key in total:
            total[key] += err[key]
    print(
        f"  {'all pairs':<14} {'':7} {np.mean(total['views']):6.1f} / {max(total['views']):5.1f} "
        f"{np.nanmean(total['single']):7.1f} {np.mean(total['flat']):6.1f}"
    )
    print(
        "  (between: the angle between the two cameras seen from the body [deg]; member az "
        "err, angle err: median absolute errors [deg])"
    )


def main() -> None:
    logging.getLogger("humanoid_pose.lifting").setLevel(logging.ERROR)
    real = rv.RealViews.load()
    err = real.data["triangulation_error"]
    print(
        f"Pose2Sim demo: {real.keypoints.shape[1]} frames x {len(real.cameras)} cameras; "
        f"four-camera triangulation error median {np.median(err):.1f} px, worst "
        f"{err.max():.1f} px; labels swapped back in {int(real.data['swapped'].sum())} "
        f"detections\n"
    )
    lifts, cpu = single_lifts(real)
    single_view(real, lifts, cpu)
    two_views(real, lifts)


if __name__ == "__main__":
    main()
