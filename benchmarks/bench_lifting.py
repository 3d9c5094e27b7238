"""Measured accuracy and speed of lifting 2D poses to 3D.

Single view (:func:`single_view`): one 2D pose -> ``lifting.lift``.

Ground truth, by source:

* ``deepmimic``, ``cmu``, ``hand``: bodies that are *not* our humanoid, from
  ``bodies.other_body_set(n, seed)`` (DeepMimic motion-capture frames, random
  configurations of dm_control's CMU humanoid, hand-made postures of a typical
  adult), every segment group varied by its own factor within +-20 % and the
  overall size within 0.85-1.15;
* ``humanoid``: our humanoid's catalog postures and random feasible
  configurations (another seed than the corpus), proportions varied within
  +-5 %, for comparison with the body the fit was made for.

Each pose is projected by a random perspective phone camera: 1920 x 1080 px,
focal length 0.8 x 1920 px (about 26 mm equivalent), 3 to 5 m away, azimuth
0-90 deg from frontal (either side), elevation -10 to +30 deg (positive: the
camera above the hips, looking down); Gaussian 2D noise of 0, 2 and 5 % of the
body's 2D height per coordinate.

Reported per noise level, view band, source and method: PA-MPJPE [mm] (mean and
median) with the flat guess's beside it (``flat``: every keypoint at depth 0),
the worst pose's excess over flat and how many poses are worse than flat by
more than 10 mm, the oracle PA-MPJPE of the best listed candidate, how often a
limb's depth direction is wrong (over parts not level in the truth), the share
of lifts that fell back to the flat pose, and the time per lift (CPU seconds of
this process, pinned to one core). ``kinematic`` is the default lift, which
assumes ``lifting.DEFAULT_NOISE`` (1 % of the body's height); ``kinematic+noise``
is the kinematic fit told the true noise level (``lift(..., noise=...)``; at 0 %:
told the 2D is exact, the default before 2026-12). The targets of
the single-view fit on other bodies (exact 2D, azimuth 0-30 deg) are printed
with PASS / FAIL.

Run:  python benchmarks/bench_lifting.py [--quick] [--seed N] [--poses N]
      [--methods M,..] [--noises 0,..] [--sources S,..]

A subset of the noise levels sees the same cameras and noise as the full run.
"""

from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict

os.environ.setdefault("MUJOCO_GL", "egl")

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # The repository: tests' helpers.

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from humanoid_pose import lifting  # noqa: E402
from humanoid_pose.lifting.corpus import sample_configurations  # noqa: E402
from humanoid_pose.robot.catalog import CATALOG, posture_keypoints  # noqa: E402
from humanoid_pose.robot.model import load_humanoid  # noqa: E402
from tests import bodies  # noqa: E402

IMAGE_SIZE = (1920, 1080)
FOCAL = lifting.TYPICAL_FOCAL_RATIO * max(IMAGE_SIZE)
BANDS = ((0.0, 30.0), (30.0, 60.0), (60.0, 90.0))
NOISES = (0.0, 0.02, 0.05)
METHODS = ("flat", "pmp", "kinematic", "kinematic+noise")
SOURCES = ("deepmimic", "cmu", "hand", "humanoid")
OTHER = ("deepmimic", "cmu", "hand")  # The sources the targets are for.
TARGET_MEAN = 40.0  # [mm] mean PA-MPJPE of the default lift, other bodies, exact 2D, 0-30 deg.
TARGET_VS_FLAT = 10.0  # [mm] no pose worse than the flat guess by more than this.
TARGET_TIME = 0.5  # [s] per single-view lift on one core.
# Body frame -> camera frame of a frontal camera (image x = body +y, image y = -z).
_FRONT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def random_camera(band: tuple[float, float], rng: np.random.Generator) -> lifting.ProjectionCamera:
    az = rng.uniform(*band) * rng.choice([-1.0, 1.0])
    el = rng.uniform(-10.0, 30.0)  # Above the body (looking down) when positive.
    body = Rotation.from_euler("zy", [az, -el], degrees=True).as_matrix()
    offset = rng.uniform(-0.15, 0.15, size=2)
    trans = np.array([*offset, rng.uniform(3.0, 5.0)])
    pp = np.asarray(IMAGE_SIZE, dtype=float) / 2.0
    return lifting.ProjectionCamera(_FRONT @ body.T, trans, FOCAL, pp, "perspective")


def ground_truth(
    quick: bool, seed: int, n_other: int, sources: tuple[str, ...]
) -> list[tuple[str, np.ndarray]]:
    """(name, canonical pose) of every ground-truth pose; names start with the source."""
    poses: list[tuple[str, np.ndarray]] = []
    if set(sources) & set(OTHER):
        names, other = bodies.other_body_set(n_other, seed)
        poses += [(n, p) for n, p in zip(names, other) if n.split("/")[0] in sources]
    if "humanoid" in sources:
        rng = np.random.default_rng(seed)
        humanoid = load_humanoid()
        own = []
        names = list(CATALOG)[::2] if quick else list(CATALOG)
        for mirrored in (False, True) if not quick else (False,):
            for name in names:
                world = posture_keypoints(name, humanoid, mirrored=mirrored)
                own.append((f"humanoid/{name}{' (m)' if mirrored else ''}", world))
        n_random = 2 if quick else 6
        _, random_poses = sample_configurations(humanoid, n=n_random, seed=1000 + seed, cache=False)
        own += [(f"humanoid/random {i}", p) for i, p in enumerate(random_poses)]
        varied = bodies.vary_proportions(np.array([p for _, p in own]), rng, spread=0.05)
        poses += [(n, p) for (n, _), p in zip(own, varied)]
    return [(name, lifting.canonicalize(p)[0]) for name, p in poses]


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


def _pin_to_one_core() -> str:
    """Run on one CPU core, as the speed target says; returns which."""
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no sched_setaffinity)"
    core = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    return f"pinned to core {core}"


def single_view(args: argparse.Namespace) -> dict[tuple, list]:
    """The single-view section: lift each ground-truth pose from one camera.

    Returns:
        Rows by (method, band index, noise): dicts with ``pa``, ``flat``, ``time``,
        ``source`` and, for lifts, ``oracle``, ``wrong``, ``decided``, ``fallback``.
    """
    methods = args.methods.split(",")
    noises = (0.0, 0.05) if args.quick else NOISES
    if args.noises is not None:
        noises = tuple(float(x) for x in args.noises.split(","))
    sources = tuple(args.sources.split(","))
    n_other = args.poses or (20 if args.quick else 60)
    truths = ground_truth(args.quick, args.seed, n_other, sources)
    rng = np.random.default_rng(args.seed + 1)
    print(f"single view: {_pin_to_one_core()}")
    # Warm the corpus, the start table and the PMP dictionary so timings are per lift.
    t0 = time.perf_counter()
    if "pmp" in methods:
        lifting.pmp.default_dictionary()
    lifting.lift(random_camera(BANDS[0], np.random.default_rng(0)).project(truths[0][1]))
    print(f"corpus, start table and dictionary ready in {time.perf_counter() - t0:.1f} s")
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
                flat_pa = lifting.pa_mpjpe(lifting.flat_lift(u), truth) * 1000
                for method in methods:
                    t_cpu, t_wall = time.process_time(), time.perf_counter()
                    try:
                        pred, pose = run_method(method, u, noise)
                    except Exception as exc:  # noqa: BLE001 - a failed lift is a result too
                        print(f"  {method} failed on {name}: {exc}")
                        continue
                    row = {
                        "pa": lifting.pa_mpjpe(pred, truth) * 1000,
                        "flat": flat_pa,
                        "time": time.process_time() - t_cpu,
                        "wall": time.perf_counter() - t_wall,
                        "source": name.split("/")[0],
                        "name": name,
                    }
                    if pose is not None:
                        row["oracle"] = (
                            min(lifting.pa_mpjpe(c.keypoints, truth) for c in pose.candidates)
                            * 1000
                        )
                        row["wrong"], row["decided"] = wrong_flips(pose, truth, camera)
                        row["fallback"] = pose.fallback is not None
                    stats[(method, b, noise)].append(row)
    print(
        f"\n{len(truths)} ground-truth poses x {len(BANDS)} view bands x {len(noises)} noise "
        f"levels; image {IMAGE_SIZE[0]}x{IMAGE_SIZE[1]} px, f = {FOCAL:.0f} px"
    )
    _print_table(stats, methods, noises, sources)
    _print_targets(stats)
    return stats


def _print_table(
    stats: dict[tuple, list], methods: list[str], noises: tuple[float, ...], sources: tuple
) -> None:
    header = (
        f"{'source':<10} {'method':<16} {'azimuth':>8} {'noise':>6} {'PA-MPJPE':>9} "
        f"{'median':>7} {'flat':>6} {'worst-flat':>10} {'>flat+10':>8} {'oracle':>7} "
        f"{'flip err':>8} {'fallback':>8} {'s/lift':>7}"
    )
    print(header)
    print("-" * len(header))
    for noise in noises:
        for b, band in enumerate(BANDS):
            for source in (*sources, "other"):
                if source == "other" and not set(sources) & set(OTHER):
                    continue
                for method in methods:
                    rows = [
                        r
                        for r in stats.get((method, b, noise), [])
                        if r["source"] == source or (source == "other" and r["source"] in OTHER)
                    ]
                    if not rows:
                        continue
                    pa = np.array([r["pa"] for r in rows])
                    excess = pa - np.array([r["flat"] for r in rows])
                    oracle = [r["oracle"] for r in rows if "oracle" in r]
                    wrong = sum(r.get("wrong", 0) for r in rows)
                    decided = sum(r.get("decided", 0) for r in rows)
                    flip = f"{100 * wrong / decided:7.0f}%" if decided else f"{'-':>8}"
                    fallback = [r["fallback"] for r in rows if "fallback" in r]
                    fb = f"{100 * np.mean(fallback):7.0f}%" if fallback else f"{'-':>8}"
                    print(
                        f"{source:<10} {method:<16} {f'{band[0]:.0f}-{band[1]:.0f}':>8} "
                        f"{noise:>6.0%} {pa.mean():9.1f} {np.median(pa):7.1f} "
                        f"{np.mean([r['flat'] for r in rows]):6.1f} {excess.max():10.1f} "
                        f"{int(np.sum(excess > TARGET_VS_FLAT)):>8d} "
                        f"{(np.mean(oracle) if oracle else np.nan):7.1f} {flip} {fb} "
                        f"{np.mean([r['time'] for r in rows]):7.2f}"
                    )
            print()


def _print_targets(stats: dict[tuple, list]) -> None:
    rows = [r for r in stats.get(("kinematic", 0, 0.0), []) if r["source"] in OTHER]
    if not rows:
        return
    pa = np.array([r["pa"] for r in rows])
    excess = pa - np.array([r["flat"] for r in rows])
    worst = rows[int(np.argmax(excess))]["name"]
    times = np.array([r["time"] for r in rows])
    flat = np.mean([r["flat"] for r in rows])
    lines = [
        (
            f"mean PA-MPJPE <= {TARGET_MEAN:.0f} mm (flat {flat:.1f} mm)",
            f"{pa.mean():.1f} mm",
            pa.mean() <= TARGET_MEAN,
        ),
        (
            f"no pose worse than flat by > {TARGET_VS_FLAT:.0f} mm",
            f"worst +{excess.max():.1f} mm ({worst}), {int(np.sum(excess > TARGET_VS_FLAT))} "
            f"of {len(rows)} poses over",
            excess.max() <= TARGET_VS_FLAT,
        ),
        (
            f"time per lift <= {TARGET_TIME} s (CPU, one core)",
            f"mean {times.mean():.2f} s, max {times.max():.2f} s",
            times.mean() <= TARGET_TIME,
        ),
    ]
    print(f"Targets: default lift, other bodies ({len(rows)} poses), exact 2D, azimuth 0-30 deg")
    for what, value, ok in lines:
        print(f"  {'PASS' if ok else 'FAIL'}  {what}: {value}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few poses, two noise levels")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--poses", type=int, default=None, help="other-body poses (60, quick 20)")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--sources", default=",".join(SOURCES))
    parser.add_argument(
        "--noises", default=None, help="comma-separated 2D noise levels, e.g. 0,0.02"
    )
    args = parser.parse_args()
    single_view(args)


if __name__ == "__main__":
    main()
