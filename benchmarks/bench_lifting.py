"""Measured accuracy of lifting 2D poses to 3D (issue 5).

Ground truth: the catalog postures (and their mirror images) and random feasible
configurations of the humanoid (sampled with another seed than the corpus),
each with another person's proportions (overall size 0.85-1.15, and every
segment group, left and right alike, by its own factor 0.95-1.05; directions
kept). Each is projected by a random perspective phone
camera: 1920 x 1080 px, focal length 0.8 x 1920 px (about 26 mm equivalent),
3 to 5 m away, azimuth 0-90 deg from frontal (either side), elevation -10 to
+30 deg (positive: the camera above the hips, looking down); Gaussian 2D noise
of 0, 2 and 5 % of the body's 2D height per coordinate.

Reported per method, view band and noise: PA-MPJPE and scale+translation MPJPE
[mm] (body frame, z up), the oracle PA-MPJPE of the best listed candidate, how
often a limb's chosen depth direction is the wrong one (over parts that are not
level in the truth), and the time per lift. ``flat`` is the baseline with every
keypoint at depth 0; ``kinematic+noise`` is the kinematic fit told the noise
level (``lift(..., noise=...)``), the others are not.

Run:  python benchmarks/bench_lifting.py [--quick] [--seed N] [--methods M,..] [--noises 0,..]

A subset of the noise levels sees the same cameras and noise as the full run.
"""

from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from humanoid_pose import lifting  # noqa: E402
from humanoid_pose.catalog import CATALOG, posture_keypoints  # noqa: E402
from humanoid_pose.lifting.corpus import sample_configurations  # noqa: E402
from humanoid_pose.model import load_humanoid  # noqa: E402
from humanoid_pose.skeleton import KEYPOINT_INDEX as K  # noqa: E402

IMAGE_SIZE = (1920, 1080)
FOCAL = lifting.TYPICAL_FOCAL_RATIO * max(IMAGE_SIZE)
BANDS = ((0.0, 30.0), (30.0, 60.0), (60.0, 90.0))
NOISES = (0.0, 0.02, 0.05)
METHODS = ("flat", "pmp", "kinematic", "kinematic+noise")
# Kinematic tree of the keypoints for proportion changes: child -> parent.
_TREE = {
    "left_hip": None,
    "right_hip": None,
    "neck": "mid_hip",
    "head": "neck",
    "left_shoulder": "neck",
    "right_shoulder": "neck",
    "left_elbow": "left_shoulder",
    "right_elbow": "right_shoulder",
    "left_wrist": "left_elbow",
    "right_wrist": "right_elbow",
    "left_knee": "left_hip",
    "right_knee": "right_hip",
    "left_ankle": "left_knee",
    "right_ankle": "right_knee",
}
# Body frame -> camera frame of a frontal camera (image x = body +y, image y = -z).
_FRONT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def vary_proportions(pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Another person's proportions: overall size 0.85-1.15, each segment 0.95-1.05.

    Left and right segments share a factor and every bone keeps its direction.
    Segment-to-height ratios of adults vary by a few per cent (one to two
    standard deviations are covered); overall size only changes the camera.
    """
    size = rng.uniform(0.85, 1.15)
    factors: dict[str, float] = {}
    mid = 0.5 * (pose[K["left_hip"]] + pose[K["right_hip"]])
    out = pose.copy()

    def factor(child: str) -> float:
        key = child.removeprefix("left_").removeprefix("right_")
        if key not in factors:
            factors[key] = size * rng.uniform(0.95, 1.05)
        return factors[key]

    for side in ("left_hip", "right_hip"):
        out[K[side]] = mid + factor(side) * (pose[K[side]] - mid)
    for child, parent in _TREE.items():
        if parent is None:
            continue
        p_new = mid if parent == "mid_hip" else out[K[parent]]
        p_old = mid if parent == "mid_hip" else pose[K[parent]]
        out[K[child]] = p_new + factor(child) * (pose[K[child]] - p_old)
    return out


def random_camera(band: tuple[float, float], rng: np.random.Generator) -> lifting.ProjectionCamera:
    az = rng.uniform(*band) * rng.choice([-1.0, 1.0])
    el = rng.uniform(-10.0, 30.0)  # Above the body (looking down) when positive.
    body = Rotation.from_euler("zy", [az, -el], degrees=True).as_matrix()
    offset = rng.uniform(-0.15, 0.15, size=2)
    trans = np.array([*offset, rng.uniform(3.0, 5.0)])
    pp = np.asarray(IMAGE_SIZE, dtype=float) / 2.0
    return lifting.ProjectionCamera(_FRONT @ body.T, trans, FOCAL, pp, "perspective")


def ground_truth(quick: bool, seed: int) -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    humanoid = load_humanoid()
    poses = []
    names = list(CATALOG)[::2] if quick else list(CATALOG)
    for mirrored in (False, True) if not quick else (False,):
        for name in names:
            world = posture_keypoints(name, humanoid, mirrored=mirrored)
            poses.append((f"catalog:{name}{' (m)' if mirrored else ''}", world))
    n_random = 2 if quick else 6
    _, random_poses = sample_configurations(humanoid, n=n_random, seed=1000 + seed, cache=False)
    poses += [(f"random:{i}", p) for i, p in enumerate(random_poses)]
    out = []
    for name, world in poses:
        canon = lifting.canonicalize(vary_proportions(world, rng))[0]
        out.append((name, canon))
    return out


def run_method(
    method: str, u: np.ndarray, noise: float
) -> tuple[np.ndarray, lifting.Pose3D | None]:
    if method == "flat":
        return lifting.flat_lift(u), None
    if method == "kinematic+noise":  # The noise level is told to the lifter.
        pose = lifting.lift(u, "kinematic", image_size=IMAGE_SIZE, noise=noise)
    else:
        pose = lifting.lift(u, method, image_size=IMAGE_SIZE)
    return pose.keypoints, pose


def wrong_flips(
    pred: lifting.Pose3D, truth: np.ndarray, camera: lifting.ProjectionCamera
) -> tuple[int, int]:
    t_sig = np.array(lifting.flip_signature(truth, camera))
    p_sig = np.array(pred.flip_signature)
    decided = t_sig != 0
    return int(np.sum(decided & (p_sig == -t_sig))), int(decided.sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few poses, two noise levels")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument(
        "--noises", default=None, help="comma-separated 2D noise levels, e.g. 0,0.02"
    )
    args = parser.parse_args()
    methods = args.methods.split(",")
    noises = (0.0, 0.05) if args.quick else NOISES
    if args.noises is not None:
        noises = tuple(float(x) for x in args.noises.split(","))
    truths = ground_truth(args.quick, args.seed)
    rng = np.random.default_rng(args.seed + 1)
    # Warm the corpus and the PMP dictionary so timings are per lift.
    t0 = time.perf_counter()
    lifting.pmp.default_dictionary()
    sample_configurations(load_humanoid())
    print(f"corpus + dictionary ready in {time.perf_counter() - t0:.1f} s")
    stats: dict[tuple, list] = defaultdict(list)
    for name, truth in truths:
        for b, band in enumerate(BANDS):
            camera = random_camera(band, rng)
            clean = camera.project(truth)
            height = float(np.ptp(clean[:, 1]))
            # Every noise level draws, selected or not, so that a subset of the
            # levels sees the same cameras and noise as the full run.
            for noise in NOISES:
                u = clean + rng.normal(scale=noise * height, size=clean.shape)
                if noise not in noises:
                    continue
                for method in methods:
                    t = time.perf_counter()
                    try:
                        pred, pose = run_method(method, u, noise)
                    except Exception as exc:  # noqa: BLE001 - a failed lift is a result too
                        print(f"  {method} failed on {name}: {exc}")
                        continue
                    dt = time.perf_counter() - t
                    row = {
                        "pa": lifting.pa_mpjpe(pred, truth) * 1000,
                        "st": lifting.scale_translation_mpjpe(pred, truth) * 1000,
                        "time": dt,
                        "kind": name.split(":")[0],
                    }
                    if pose is not None:
                        row["oracle"] = (
                            min(lifting.pa_mpjpe(c.keypoints, truth) for c in pose.candidates)
                            * 1000
                        )
                        row["wrong"], row["decided"] = wrong_flips(pose, truth, camera)
                        row["n_cand"] = len(pose.candidates)
                    stats[(method, b, noise)].append(row)
    print(
        f"\n{len(truths)} ground-truth poses x {len(BANDS)} view bands x {len(noises)} noise "
        f"levels; image {IMAGE_SIZE[0]}x{IMAGE_SIZE[1]} px, f = {FOCAL:.0f} px"
    )
    header = (
        f"{'method':<16} {'azimuth':>8} {'noise':>6} {'PA-MPJPE':>9} {'(median)':>9} "
        f"{'ST-MPJPE':>9} {'oracle':>7} {'flip err':>9} {'cands':>6} {'s/lift':>7}"
    )
    print(header)
    print("-" * len(header))
    for noise in noises:
        for b, band in enumerate(BANDS):
            flat = stats.get(("flat", b, noise))
            for method in methods:
                rows = stats.get((method, b, noise), [])
                if not rows:
                    continue
                pa = np.array([r["pa"] for r in rows])
                st = np.array([r["st"] for r in rows])
                oracle = [r["oracle"] for r in rows if "oracle" in r]
                wrong = sum(r.get("wrong", 0) for r in rows)
                decided = sum(r.get("decided", 0) for r in rows)
                flip = f"{100 * wrong / decided:8.0f}%" if decided else f"{'-':>9}"
                cands = np.mean([r["n_cand"] for r in rows]) if "n_cand" in rows[0] else np.nan
                gain = ""
                if flat and method != "flat":
                    gain = f"  x{np.mean([r['pa'] for r in flat]) / pa.mean():.2f} vs flat"
                print(
                    f"{method:<16} {f'{band[0]:.0f}-{band[1]:.0f}':>8} {noise:>6.0%} "
                    f"{pa.mean():9.1f} {np.median(pa):9.1f} {st.mean():9.1f} "
                    f"{(np.mean(oracle) if oracle else np.nan):7.1f} {flip} "
                    f"{cands:6.1f} {np.mean([r['time'] for r in rows]):7.2f}{gain}"
                )
        print()
    # Catalog vs random poses, frontal band, zero noise.
    for kind in ("catalog", "random"):
        for method in methods:
            rows = [r for r in stats.get((method, 0, 0.0), []) if r["kind"] == kind]
            if rows:
                pa = np.mean([r["pa"] for r in rows])
                print(f"frontal, no noise, {kind:<8} {method:<16} PA-MPJPE {pa:6.1f} mm")


if __name__ == "__main__":
    main()
