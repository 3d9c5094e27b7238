"""Benchmark of the humanoid stages: IK, physics, rendering, video encoding.

Prints:
  * IK: time per solve_ik and iterations to converge, per catalog posture (clean
    and with 4 deg of bone noise), with the bone direction error reached;
  * physics: the full check of every catalog posture and its mirror (settle, the
    motion from standing into the pose under the balance controller, a 5 s hold),
    per posture: verdict, repair, phase start times, lowest torso height, wall
    time and real-time factor; beside it, in the same run, a bare mj_step loop
    over the same number of steps, and the controller's overhead as their ratio;
  * floor postures (hands and feet, knees, back): per posture, from standing, the
    verdict (held / fell / collapsed / not held, with the phase), pose error, contact
    slip, unplanned contacts and real-time factor; beside it, in the same run, the
    no-motion baseline: the posture started in place and held by its servos alone;
  * other humanoids: which postures hold on the dm_control suite and CMU
    humanoids, and why not (actuators too weak to stand still) where they fall;
  * rendering (humanoid_pose.pictures.render): frames/s at 640x480, with and without
    multisampling, the H.264 encode, and the pose video of a whole trajectory.

Run: ``python benchmarks/bench_humanoid.py [--quick]`` (MUJOCO_GL defaults to egl).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import bench_robots  # noqa: E402  (benchmarks/ is the script's folder, on sys.path)
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from humanoid_pose.robot.balance_report import verdict_short  # noqa: E402
from humanoid_pose.robot.catalog import CATALOG, posture_keypoints, posture_qpos  # noqa: E402
from humanoid_pose.robot.floor import is_floor_support  # noqa: E402
from humanoid_pose.robot.model import load_humanoid  # noqa: E402
from humanoid_pose.robot.physics import check_balance, judge_floor_hold, simulate  # noqa: E402
from humanoid_pose.robot.retarget import BONES, bone_directions, solve_ik  # noqa: E402

FLOOR = [n for n, p in CATALOG.items() if is_floor_support(p.support)]
STANDING = [n for n in CATALOG if n not in FLOOR]


def _noisy(keypoints: np.ndarray, rng: np.random.Generator, degrees: float) -> np.ndarray:
    dirs, lengths = bone_directions(keypoints)
    pts = np.zeros((15, 3))
    pts[-1] = 0.5 * (keypoints[8] + keypoints[9])
    a = np.deg2rad(degrees)
    for k, (p, c) in enumerate(BONES):
        axis = np.cross(dirs[k], rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        d = dirs[k] * np.cos(a) + np.cross(axis, dirs[k]) * np.sin(a)
        pts[c] = pts[p] + lengths[k] * d
    return pts[:14]


def bench_ik(h, quick: bool) -> list:
    rng = np.random.default_rng(0)
    print("\n== IK (solve_ik, mink + daqp) ==")
    print(f"{'posture':<14}{'input':<8}{'ms':>8}{'iters':>7}{'starts':>8}{'max err':>9}{'conv':>6}")
    results = []
    times = []
    for name in CATALOG:
        clean = posture_keypoints(name, h)
        for label, k in (("clean", clean), ("noisy", _noisy(clean, rng, 4.0))):
            if quick and label == "noisy":
                continue
            t0 = time.perf_counter()
            r = solve_ik(k, h)
            dt = time.perf_counter() - t0
            times.append(dt)
            starts = r.info.get("starts_tried", 1)
            print(
                f"{name:<14}{label:<8}{1e3 * dt:8.0f}{r.iterations:7d}{starts:8d}"
                f"{np.rad2deg(r.max_direction_error):8.1f}d{str(r.converged):>6}"
            )
            if label == "clean":
                results.append((name, r))
    print(
        f"IK time per solve: median {1e3 * np.median(times):.0f} ms, "
        f"max {1e3 * np.max(times):.0f} ms over {len(times)} solves"
    )
    return results


def bench_physics(h, quick: bool) -> dict:
    print("\n== Physics: from standing into the pose, then a 5 s hold (one simulation) ==")
    m = h.model
    print(
        f"{'posture':<16}{'upright':>8}{'repair':>7}{'lowest':>8}{'sim s':>7}{'wall s':>8}"
        f"{'RTF':>6}  phases (start [s], largest torso tilt in it [deg])"
    )
    rows = []
    for name in STANDING[: 3 if quick else None]:
        for mirrored in (False, True):
            if quick and mirrored:
                continue
            ik = solve_ik(posture_keypoints(name, h, mirrored=mirrored), h)
            t0 = time.perf_counter()
            rep = check_balance(ik, h, duration=5.0)
            wall = time.perf_counter() - t0
            label = name + (" (m)" if mirrored else "")
            tilts = bench_robots.phase_tilts(rep)
            phases = " ".join(
                f"{p['name']}@{p['start']:.1f}({tilts.get(p['name'], 0.0):.1f})" for p in rep.phases
            )
            print(
                f"{label:<16}{rep.upright!s:>8}{rep.repaired!s:>7}{rep.min_torso_height:7.2f}m"
                f"{rep.duration:7.1f}{wall:8.2f}{rep.duration / wall:6.1f}  {phases}"
            )
            rows.append((label, rep, wall))
    # Real-time factor of one controlled run (no repair), beside bare mj_step over
    # the same number of steps, same model, same run.
    ik = solve_ik(posture_keypoints("tree pose", h), h)
    t0 = time.perf_counter()
    rep = check_balance(ik, h, duration=5.0, repair=False)
    ours = time.perf_counter() - t0
    steps = int(round(rep.duration / m.opt.timestep))
    data = mujoco.MjData(m)
    data.qpos[:] = h.neutral_qpos()
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, data)
    bare = time.perf_counter() - t0
    print(
        f"tree pose, full check without repair ({rep.duration:.1f} s simulated): "
        f"real-time factor {rep.duration / ours:.1f}x; bare mj_step {rep.duration / bare:.0f}x "
        f"({steps} steps of {1e3 * m.opt.timestep:.0f} ms); controller overhead "
        f"{ours / bare:.1f}x (target: the check >= 5x real time)"
    )
    held = sum(r.upright for _, r, _ in rows)
    print(f"{held}/{len(rows)} catalog postures on their feet or seat upright from standing")
    return {"tree pose": rep}


def bench_floor(h, quick: bool) -> None:
    """The floor postures: from standing, and the no-motion baseline."""
    print("\n== Floor postures: from standing (the motion), and started in place ==")
    print(
        f"{'posture':<19}{'support':<12}{'from standing':<32}{'error':>7}{'slip':>7}"
        f"{'RTF':>6}  {'in place, servos only':<24}unplanned contacts (from standing)"
    )
    names = FLOOR[:2] if quick else FLOOR
    held = 0
    for name in names:
        posture = CATALOG[name]
        ik = solve_ik(posture_keypoints(name, h), h)
        t0 = time.perf_counter()
        rep = check_balance(ik, h, duration=5.0)
        wall = time.perf_counter() - t0
        floor = rep.floor or {}
        q = posture_qpos(name, h)
        verdict0, summary0 = judge_floor_hold(
            h, simulate(h, q, h.joints_from_qpos(q), 5.0), posture.support
        )
        base = f"{verdict0} (slip {1000 * summary0['max_slip']:.0f} mm)"
        unplanned = ", ".join(sorted(floor.get("unplanned_contacts", {}))) or "none"
        print(
            f"{name:<19}{posture.support:<12}{verdict_short(rep):<32}"
            f"{1000 * rep.pose_error:6.0f}mm{1000 * floor.get('max_slip', np.nan):5.0f}mm"
            f"{rep.duration / wall:6.1f}  {base:<24}{unplanned}"
        )
        held += rep.verdict == "held"
    print(f"{held}/{len(names)} floor postures held from standing (target: all)")


def bench_other_models(quick: bool) -> None:
    print("\n== Other humanoids: which postures hold, and why not ==")
    ref = load_humanoid()
    for model in ("dm_suite", "cmu"):
        h = load_humanoid(model)
        for name in ("standing", "t-pose", "arms raised")[: 1 if quick else None]:
            ik = solve_ik(posture_keypoints(name, ref), h)
            t0 = time.perf_counter()
            rep = check_balance(ik, h, duration=5.0)
            wall = time.perf_counter() - t0
            verdict = "holds" if rep.upright else f"falls at {rep.fell_at:.2f} s ({rep.fell_phase})"
            weak = ", ".join(
                f"{j} needs {need:.0f} of {have:.0f} N m"
                for j, (need, have) in sorted(rep.actuators_too_weak.items())
            )
            print(
                f"{model:<9}{name:<13}{verdict:<30} wall {wall:5.1f} s"
                + (f"; actuators too weak to stand still: {weak}" if weak else "")
            )


def bench_render(h, reports: dict, quick: bool) -> None:
    print("\n== Rendering (humanoid_pose.pictures.render, 640x480) ==")
    from humanoid_pose.pictures import render

    traj = reports["tree pose"].trajectory
    n = 30 if quick else 60
    for multisample in (True, False):
        with render.SceneRenderer(h.model, 640, 480, multisample=multisample) as r:
            cams = render._frame_cameras(h.model, traj.qpos[:n], 30, 15.0, None)
            t0 = time.perf_counter()
            frames = [r.render(q, c) for q, c in zip(traj.qpos[:n], cams)]
            dt = time.perf_counter() - t0
        print(f"multisample={multisample!s:<5} {len(frames) / dt:6.1f} frames/s ({n} frames)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mp4"
        t0 = time.perf_counter()
        render.write_video(frames, path, fps=30, preset="veryfast")
        dt = time.perf_counter() - t0
        print(f"H.264 encode (veryfast): {dt:.2f} s for {len(frames)} frames")
        t0 = time.perf_counter()
        render.render_pose_video(traj, Path(tmp) / "pose.mp4", humanoid=h)
        dt = time.perf_counter() - t0
        frames_n = len(render.frame_indices(traj.time, 30))
        print(
            f"pose video of the whole trajectory ({traj.time[-1]:.1f} s, {frames_n} frames): "
            f"{dt:.2f} s wall (target <= 8 s on 2 cores)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer solves and frames")
    args = parser.parse_args()
    h = load_humanoid()
    print(f"{h!r}; timestep {h.model.opt.timestep * 1e3:.0f} ms, integrator implicitfast")
    bench_ik(h, args.quick)
    reports = bench_physics(h, args.quick)
    bench_floor(h, args.quick)
    bench_other_models(args.quick)
    bench_robots_table(args.quick)
    bench_render(h, reports, args.quick)


def bench_robots_table(quick: bool) -> None:
    """Per model (ours, G1, dm_suite, cmu): ``bench_robots.py``'s table."""

    from humanoid_pose.robot.fetch import robots_cache_dir

    print("\n== Per robot: IK per solve, physics real-time factor, postures held ==")
    models = ["humanoid", "g1", "dm_suite", "cmu"]
    if not (robots_cache_dir() / "g1" / "g1.xml").is_file():
        print("(g1 not fetched: `humanoid-pose robots fetch g1`; left out)")
        models.remove("g1")
    postures = ["standing", "t-pose", "warrior ii"] if quick else STANDING
    bench_robots.print_table(models, postures)


if __name__ == "__main__":
    main()
