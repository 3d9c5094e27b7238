"""Measured accuracy of lifting a cluster of member photos (``lifting.lift_views``).

Ground truth: catalog postures of the humanoid, random configurations of it (a
corpus seed the lifting never sees), and other bodies (``bodies.py``: DeepMimic
motion capture, the CMU humanoid, hand-made poses; every segment varied +-20 %).
Each is seen by N members: upright scaled orthographic cameras, azimuth uniform
within +-spread of the front, elevation -10 to +20 deg, each view normalized to
the unit box as the clustering does; Gaussian 2D noise of a share of the body's
2D height per coordinate; a share of the members replaced by another posture
(outliers); optionally every member's joints jittered (another person holding
the posture a little otherwise).

Printed per condition, in one run: PA-MPJPE [mm] of ``lift_views``, of the
paper's route (the single-view lift of the approximate pose, the per-part
circular median of the members) and of the flat guess (the approximate pose at
depth 0), mean and worst over the poses; time per call [s]; how many poses
``lift_views`` called undecided (``Pose3D.ambiguity``: another pose at least
50 mm away explains the members within 3 % of the cost) and the error of the
rest. The row marked "target" is the issue's: 30 members, +-45 deg, 2 % noise,
10 % outliers, every catalog posture and random pose <= 25 mm. Other rows vary
one factor.

Run:  python benchmarks/bench_views.py [--quick] [--seed N]
The single-view lift has its own benchmark, ``bench_lifting.py``; figures of both
are in ``docs/lifting.md`` and ``docs/lifting_views.md``.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # The repository: tests' helpers.

import numpy as np  # noqa: E402

from humanoid_pose import lifting  # noqa: E402
from humanoid_pose.consensus.approximate import approximate_pose
from humanoid_pose.lifting.camera import upright_rotation  # noqa: E402
from humanoid_pose.lifting.corpus import sample_configurations  # noqa: E402
from humanoid_pose.robot.catalog import CATALOG, posture_qpos  # noqa: E402
from humanoid_pose.robot.model import load_humanoid  # noqa: E402
from humanoid_pose.skeleton import normalize  # noqa: E402
from tests import bodies  # noqa: E402

TARGET = {"members": 30, "spread": 45.0, "noise": 0.02, "outliers": 0.1}
VARIATIONS = {
    "members": (5, 10, 30, 150),
    "spread": (15.0, 45.0, 90.0),
    "noise": (0.0, 0.02, 0.05),
    "outliers": (0.0, 0.1, 0.2),
}
TARGET_MM = 25.0
TARGET_SECONDS = 2.0  # [s] CPU per lift_views call on 150 members, one core.
PHONE = (2.5, 4.5)  # [m] distances of the pinhole rows' phone photos.
_IMAGE = (640, 480)  # [px] their image size...
_FOCAL = 0.8 * 640  # ...and focal length [px] (about 26 mm equivalent).
_SITTING = "sitting"  # Not a standing posture the clustering converges on (section 5).


def members(
    poses: list[np.ndarray],
    others: np.ndarray,
    n: int,
    spread: float,
    noise: float,
    outliers: float,
    rng: np.random.Generator,
    distance: tuple[float, float] | None = None,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """(n, 14, 2) box-normalized member views; ``poses`` cycled (one, or jittered copies).

    With ``distance`` (metres, a range), pinhole phone photos (640 x 480 px,
    focal length 0.8 x 640 px, the person off-centre by up to 0.5 m) instead of
    scaled orthographic views, and their lenses in box units
    (:func:`~humanoid_pose.lifting.box_lenses`).
    """
    out = []
    for i in range(n):
        body = (
            others[rng.integers(len(others))] if rng.random() < outliers else poses[i % len(poses)]
        )
        cam = upright_rotation(rng.uniform(-spread, spread), rng.uniform(-10.0, 20.0))
        if distance is None:
            uv = body @ cam[:2].T
        else:
            where = [rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.2), rng.uniform(*distance)]
            x = body @ cam.T + where
            uv = _FOCAL * x[:, :2] / x[:, 2:] + np.asarray(_IMAGE) / 2.0
        out.append(uv + rng.normal(0.0, noise * np.ptp(uv[:, 1]), uv.shape))
    out = np.array(out)
    lenses = None
    if distance is not None:
        lenses = lifting.box_lenses(out, np.tile(_IMAGE, (n, 1)), _FOCAL)
    return normalize(out), lenses


def run(label: str, truths: dict[str, list[np.ndarray]], others: np.ndarray, cond: dict, seed: int):
    rng = np.random.default_rng(seed)
    errs = {"views": [], "approximate": [], "flat": []}
    times = []
    worst = ("", 0.0, "")
    over: list[str] = []  # Poses over the target, with how near their rival came.
    undecided: list[bool] = []  # Pose3D.ambiguity set: a far rival within 3 % of the cost.
    for name, poses in truths.items():
        gt = poses[0] if len(poses) == 1 else np.mean(poses, axis=0)
        u, lenses = members(
            poses,
            others,
            cond["members"],
            cond["spread"],
            cond["noise"],
            cond["outliers"],
            rng,
            cond.get("distance"),
        )
        noise = max(cond["noise"], 0.005)
        approx = approximate_pose(u, np.arange(len(u))).keypoints
        single = lifting.lift(approx, noise=noise)
        lens = {}
        if lenses is not None and cond.get("lenses", True):
            lens = {"focal_length": lenses[0], "principal_point": lenses[1]}
        t0 = time.perf_counter()
        views = lifting.lift_views(u, noise=noise, initial=single.keypoints, **lens)
        times.append(time.perf_counter() - t0)
        e = 1000.0 * lifting.pa_mpjpe(views.keypoints, gt)
        errs["views"].append(e)
        errs["approximate"].append(1000.0 * lifting.pa_mpjpe(single.keypoints, gt))
        errs["flat"].append(1000.0 * lifting.pa_mpjpe(lifting.flat_lift(approx), gt))
        gap = rival_gap(views)
        undecided.append(views.ambiguity is not None)
        if e > TARGET_MM:
            over.append(f"{name} {e:.0f} mm{gap}")
        if e > worst[1]:
            worst = (name, e, gap)
    row = (
        f"{label:34s} views {np.mean(errs['views']):6.1f} / {np.max(errs['views']):6.1f}"
        f"  approx {np.mean(errs['approximate']):6.1f} / {np.max(errs['approximate']):6.1f}"
        f"  flat {np.mean(errs['flat']):6.1f} / {np.max(errs['flat']):6.1f}"
        f"  {np.mean(times):5.2f} s  worst {worst[0]}{worst[2]}"
    )
    print(row, flush=True)
    if len(over) > 1:  # The worst is on the row already.
        print(f"{'':34s} over {TARGET_MM:g} mm: " + "; ".join(over), flush=True)
    if any(undecided):
        flagged = np.array(undecided)
        e_views = np.array(errs["views"])
        rest = e_views[~flagged]
        print(
            f"{'':34s} undecided (Pose3D.ambiguity): {int(flagged.sum())} of {len(flagged)}, "
            f"{e_views[flagged].mean():.1f} mm mean; the rest "
            + (f"{rest.mean():.1f} / {rest.max():.1f}" if len(rest) else "none"),
            flush=True,
        )
    return errs, times


def rival_gap(pose: lifting.Pose3D) -> str:
    """How near the best fit that is another pose came: its cost over the chosen's.

    ``lift_views`` scores are RMS residuals over the same terms, so the squared
    ratio is the ratio of the costs. Scaled orthographic views cannot tell a shape
    from its reflection (the metric upgrade of an affine factorization is unique
    only up to one): the reflected shape, with every camera reflected too, explains
    every member exactly, and only anatomy and the priors choose. A pose over the
    target whose rival is within a few per cent was such a near tie.
    """
    if len(pose.candidates) < 2:
        return " (no rival)"
    chosen, rival = pose.candidates[:2]
    gap = 100.0 * ((rival.score / chosen.score) ** 2 - 1.0)
    dist = 1000.0 * lifting.pa_mpjpe(rival.keypoints, chosen.keypoints)
    return f" (rival {dist:.0f} mm away, cost {gap:+.1f} %)"


def catalog_truths() -> dict[str, list[np.ndarray]]:
    h = load_humanoid()
    return {
        n: [lifting.canonicalize(h.keypoint_positions(posture_qpos(n, h)))[0]]
        for n in CATALOG
        if n != _SITTING
    }


def jittered_truths(count: int, rng: np.random.Generator, degrees: float = 10.0):
    """Each posture as ``count`` members whose joints differ by up to +-``degrees``."""
    h = load_humanoid()
    out = {}
    for n in CATALOG:
        if n == _SITTING:
            continue
        q0 = posture_qpos(n, h)
        poses = []
        for _ in range(count):
            q = q0.copy()
            q[h.qpos_adr] = np.clip(
                q[h.qpos_adr] + np.radians(rng.uniform(-degrees, degrees, len(h.qpos_adr))),
                h.joint_ranges[:, 0],
                h.joint_ranges[:, 1],
            )
            poses.append(lifting.canonicalize(h.keypoint_positions(q))[0])
        out[n] = poses
    return out


def views_section(quick: bool = False, seed: int = 0) -> dict[str, bool]:
    """Print the views table; returns target name -> met."""
    h = load_humanoid()
    catalog = catalog_truths()
    _, corpus = sample_configurations(h, n=400, seed=1000 + seed)
    corpus = lifting.canonicalize(corpus)[0]
    rng = np.random.default_rng(seed)
    random_poses = {
        f"random/{i}": [corpus[i]]
        for i in rng.choice(len(corpus), 8 if quick else 20, replace=False)
    }
    names, other = bodies.load_other_bodies()
    other = lifting.canonicalize(other)[0]
    pick = rng.choice(len(other), 10 if quick else len(other), replace=False)
    other_bodies = {names[i]: [other[i]] for i in pick}
    outliers = np.concatenate([np.array([p[0] for p in catalog.values()]), corpus[:50]])

    print("lift_views: PA-MPJPE [mm] mean / worst over the poses; time per call")
    print(f"target: {TARGET}, every pose <= {TARGET_MM:g} mm\n")
    met = {}
    for label, truths in (("catalog", catalog), ("random poses", random_poses)):
        errs, _ = run(f"{label}, target", truths, outliers, TARGET, seed)
        met[label] = max(errs["views"]) <= TARGET_MM
    run("other bodies +-20 %, target", other_bodies, outliers, TARGET, seed)
    for label, truths in (("catalog", catalog), ("random poses", random_poses)):
        phone = dict(TARGET, distance=PHONE)
        run(f"{label}, phone 2.5-4.5 m, lenses", truths, outliers, phone, seed)
        run(f"{label}, phone 2.5-4.5 m, as weak", truths, outliers, dict(phone, lenses=False), seed)
    run(
        "catalog, joints jittered +-10 deg",
        jittered_truths(TARGET["members"], rng),
        outliers,
        TARGET,
        seed,
    )
    if not quick:
        for factor, values in VARIATIONS.items():
            for value in values:
                if value == TARGET[factor]:
                    continue
                cond = dict(TARGET, **{factor: value})
                run(f"catalog, {factor} = {value:g}", catalog, outliers, cond, seed)
    print()
    for label, ok in met.items():
        print(f"target {label}: every pose <= {TARGET_MM:g} mm: {'met' if ok else 'NOT met'}")
    return met


def speed_section(seed: int = 0, members_n: int = 150) -> bool:
    """CPU seconds of ``lift_views`` per call on one core, 150 members of every
    catalog posture (target 2 s); returns whether the slowest call met it."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    catalog = catalog_truths()
    others = np.array([p[0] for p in catalog.values()])
    rng = np.random.default_rng(seed)
    cpu = []
    for poses in catalog.values():
        u, _ = members(poses, others, members_n, 45.0, 0.02, 0.1, rng)
        single = lifting.lift(approximate_pose(u, np.arange(len(u))).keypoints, noise=0.02)
        t0 = time.process_time()
        lifting.lift_views(u, noise=0.02, initial=single.keypoints)
        cpu.append(time.process_time() - t0)
    ok = max(cpu) <= TARGET_SECONDS
    print(
        f"\nspeed: lift_views on {members_n} members (the single-view start given, as "
        f"learn_pose gives it), CPU s per call on one core: mean {np.mean(cpu):.2f}, "
        f"max {max(cpu):.2f} (target {TARGET_SECONDS:g} s): {'met' if ok else 'NOT met'}"
    )
    return ok


def main() -> None:
    # Each undecided pose is counted on its row; the lift's own warning would repeat it.
    logging.getLogger("humanoid_pose.lifting.views").setLevel(logging.ERROR)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer poses, no variations")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    views_section(args.quick, args.seed)
    speed_section(args.seed)


if __name__ == "__main__":
    main()
