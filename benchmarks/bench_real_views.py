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

import numpy as np  # noqa: E402
import real_views as rv  # noqa: E402

from humanoid_pose import lifting  # noqa: E402
from humanoid_pose.lifting.camera import view_angles  # noqa: E402
from humanoid_pose.skeleton import MIRROR_PERMUTATION  # noqa: E402


def pa_mm(pred: np.ndarray, truth: np.ndarray) -> float:
    """PA-MPJPE [mm] over the keypoints both have."""
    ok = np.isfinite(truth).all(axis=1) & np.isfinite(pred).all(axis=1)
    return 1000.0 * lifting.pa_mpjpe(pred[ok], truth[ok])


def wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def real_views_setup() -> tuple[dict, list[rv.CalibratedCamera], np.ndarray, np.ndarray]:
    """The shipped data, its cameras, the corrected 2D (C, K, 14, 2) [px], undistorted too."""
    data = rv.load_real_views()
    cams = [
        rv.CalibratedCamera(n, m, d, r, c)
        for n, m, d, r, c in zip(
            rv.CAMERAS, data["matrix"], data["distortion"], data["rotation"], data["centre"]
        )
    ]
    uv = np.where(
        data["swapped"][..., None, None],
        data["keypoints"][:, :, MIRROR_PERMUTATION],
        data["keypoints"],
    )
    und = np.array([[rv.undistort(u, cams[c]) for u in uv[c]] for c in range(len(cams))])
    return data, cams, uv, und


def truth(und: np.ndarray, cams: list, frame: int, using: tuple[int, ...]) -> np.ndarray:
    return rv.triangulate({c: und[c, frame] for c in using}, cams)[0]


def single_view(data, cams, uv, und) -> None:
    n_cams, n_frames = uv.shape[:2]
    rows: dict[str, list[float]] = {
        "flat": [],
        "default": [],
        "calibrated lens": [],
        "blazepose": [],
    }
    az_err, t_lift = [], []
    for c, k in itertools.product(range(n_cams), range(n_frames)):
        u = uv[c, k]
        if not np.isfinite(u).all():
            continue  # A keypoint off the photo (cam03): the single-view lift needs all.
        others = tuple(o for o in range(n_cams) if o != c)
        gt = truth(und, cams, k, others)
        size = tuple(int(s) for s in data["image_size"][c])
        t0 = time.process_time()
        default = lifting.lift(u, image_size=size)
        t_lift.append(time.process_time() - t0)
        lens = lifting.lift(
            u, focal_length=float(cams[c].matrix[0, 0]), principal_point=cams[c].matrix[:2, 2]
        )
        world = data["world_keypoints"][c, k]
        world = world[MIRROR_PERMUTATION] if data["swapped"][c, k] else world
        blaze = lifting.lift(u, "blazepose", image_size=size, world_keypoints=world[None])
        rows["flat"].append(pa_mm(lifting.flat_lift(u), gt))
        rows["default"].append(pa_mm(default.keypoints, gt))
        rows["calibrated lens"].append(pa_mm(lens.keypoints, gt))
        rows["blazepose"].append(pa_mm(blaze.keypoints, gt))
        true_az = rv.true_view_angles(truth(und, cams, k, tuple(range(n_cams))), cams[c])[0]
        az_err.append(wrap(float(view_angles(default.camera.rotation)[0]) - true_az))
    flat = np.array(rows["flat"])
    print(f"one view: {len(flat)} photos (4 cameras x {n_frames} frames with every keypoint)")
    head = ("method", "mean", "median", "worst", "worst-flat", ">flat+10")
    print("  {:<16} {:>6} {:>7} {:>6} {:>10} {:>8}".format(*head))
    for name, values in rows.items():
        v = np.array(values)
        print(
            f"  {name:<16} {v.mean():6.1f} {np.median(v):7.1f} {v.max():6.1f} "
            f"{(v - flat).max():10.1f} {int(np.sum(v - flat > 10.0)):8d}"
        )
    az = np.abs(az_err)
    print(
        f"  default lift's camera azimuth error: median {np.median(az):.0f} deg, worst "
        f"{az.max():.0f}; {np.mean(t_lift):.2f} s CPU per lift\n"
    )


def two_views(data, cams, uv, und) -> None:
    n_cams, n_frames = uv.shape[:2]
    print("two views (lift_views), the truth from the other two cameras:")
    print(
        f"  {'cameras':<14} {'between':>7} {'views':>14} {'single':>7} {'flat':>6} "
        f"{'member az err':>13} {'angle err':>9} {'undecided':>9} {'s/call':>6}"
    )
    all_views, all_single, all_flat = [], [], []
    for pair in itertools.combinations(range(n_cams), 2):
        rest = tuple(c for c in range(n_cams) if c not in pair)
        sizes = data["image_size"][list(pair)]
        e_views, e_single, e_flat, az_err, angle_err, between, times = [], [], [], [], [], [], []
        undecided = 0
        for k in range(n_frames):
            gt = truth(und, cams, k, rest)
            t0 = time.process_time()
            res = lifting.lift_views(uv[list(pair), k], noise=0.01, image_size=sizes)
            times.append(time.process_time() - t0)
            undecided += res.ambiguity is not None
            e_views.append(pa_mm(res.keypoints, gt))
            e_single.append(
                np.mean(
                    [
                        pa_mm(lifting.lift(uv[c, k], image_size=tuple(map(int, s))).keypoints, gt)
                        for c, s in zip(pair, sizes)
                        if np.isfinite(uv[c, k]).all()
                    ]
                    or [np.nan]
                )
            )
            e_flat.append(np.mean([pa_mm(lifting.flat_lift(uv[c, k]), gt) for c in pair]))
            full = truth(und, cams, k, tuple(range(n_cams)))
            true_az = [rv.true_view_angles(full, cams[c])[0] for c in pair]
            az_err += [abs(wrap(a - t)) for a, t in zip(res.members.azimuth, true_az)]
            angle_err.append(
                abs(
                    wrap(
                        (res.members.azimuth[1] - res.members.azimuth[0])
                        - (true_az[1] - true_az[0])
                    )
                )
            )
            between.append(abs(wrap(true_az[1] - true_az[0])))
        names = "+".join(cams[c].name for c in pair)
        print(
            f"  {names:<14} {np.mean(between):7.0f} {np.mean(e_views):6.1f} / {max(e_views):5.1f} "
            f"{np.nanmean(e_single):7.1f} {np.mean(e_flat):6.1f} {np.median(az_err):13.0f} "
            f"{np.median(angle_err):9.0f} {undecided:9d} {np.mean(times):6.2f}"
        )
        all_views += e_views
        all_single += e_single
        all_flat += e_flat
    print(
        f"  {'all pairs':<14} {'':7} {np.mean(all_views):6.1f} / {max(all_views):5.1f} "
        f"{np.nanmean(all_single):7.1f} {np.mean(all_flat):6.1f}"
    )
    print(
        "  (between: the angle between the two cameras seen from the body [deg]; member az "
        "err, angle err: median absolute errors [deg])"
    )


def main() -> None:
    logging.getLogger("humanoid_pose.lifting").setLevel(logging.ERROR)
    data, cams, uv, und = real_views_setup()
    err = data["triangulation_error"]
    print(
        f"Pose2Sim demo: {uv.shape[1]} frames x {uv.shape[0]} cameras; four-camera "
        f"triangulation error median {np.median(err):.1f} px, worst {err.max():.1f} px; "
        f"labels swapped back in {int(data['swapped'].sum())} detections\n"
    )
    single_view(data, cams, uv, und)
    two_views(data, cams, uv, und)


if __name__ == "__main__":
    main()
