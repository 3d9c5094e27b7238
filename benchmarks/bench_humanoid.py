"""Benchmark of the humanoid stages: IK, physics, rendering, video encoding.

Prints:
  * IK: time per solve_ik and iterations to converge, per catalog posture (clean
    and with 4 deg of bone noise), with the bone direction error reached;
  * physics: real-time factor of check_balance (5 s of simulated time) and of a
    bare mj_step loop over the same steps, and our overhead as their ratio;
  * rendering (humanoid_pose.render): frames/s at 640x480, with and without shadows,
    and the time to encode the frames as H.264 MP4.

Run: ``python benchmarks/bench_humanoid.py [--quick]`` (MUJOCO_GL defaults to egl).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from humanoid_pose.catalog import CATALOG, posture_keypoints  # noqa: E402
from humanoid_pose.model import load_humanoid  # noqa: E402
from humanoid_pose.physics import check_balance, simulate_transition  # noqa: E402
from humanoid_pose.retarget import BONES, bone_directions, solve_ik  # noqa: E402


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


def bench_physics(h, results: list, quick: bool) -> None:
    print("\n== Physics (check_balance, 5 s simulated, free root) ==")
    m = h.model
    steps = int(round(5.0 / m.opt.timestep))
    walls = []
    for name, r in results[: 3 if quick else None]:
        if not r.support:
            continue
        t0 = time.perf_counter()
        rep = check_balance(r, h, duration=5.0, repair=False)
        walls.append(time.perf_counter() - t0)
        print(f"{name:<14} upright={rep.upright!s:<5} wall {walls[-1]:.2f} s")
    data = mujoco.MjData(m)
    data.qpos[:] = results[0][1].qpos
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, data)
    bare = time.perf_counter() - t0
    ours = float(np.median(walls))
    print(
        f"real-time factor: check_balance {5.0 / ours:.1f}x, bare mj_step {5.0 / bare:.1f}x "
        f"({steps} steps of {1e3 * m.opt.timestep:.0f} ms); overhead {ours / bare:.1f}x "
        "(metrics, contacts, feed-forward, trajectory recording)"
    )
    t0 = time.perf_counter()
    traj = simulate_transition(h, dict(results)["tree pose"], transition=1.5, hold=3.0)
    print(
        f"simulate_transition (tree pose, {traj.time[-1]:.1f} s simulated): "
        f"{time.perf_counter() - t0:.2f} s wall"
    )


def bench_render(h, results: list, quick: bool) -> None:
    print("\n== Rendering (humanoid_pose.render, 640x480) ==")
    try:
        from humanoid_pose import render
    except ImportError as exc:  # The render module is another stage's.
        print(f"skipped: {exc}")
        return
    traj = simulate_transition(h, dict(results)["t-pose"], transition=1.0, hold=1.0)
    n = 30 if quick else 60
    for shadows in (False, True):
        t0 = time.perf_counter()
        frames = render.render_trajectory(h, traj.qpos[:n], shadows=shadows)
        dt = time.perf_counter() - t0
        print(f"shadows={shadows!s:<5} {len(frames) / dt:6.1f} frames/s ({len(frames)} frames)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mp4"
        t0 = time.perf_counter()
        render.write_video(frames, path, fps=30)
        dt = time.perf_counter() - t0
        print(
            f"H.264 encode: {dt:.2f} s for {len(frames)} frames "
            f"({len(frames) / dt:.0f} frames/s, {path.stat().st_size / 1e3:.0f} kB)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer solves and frames")
    args = parser.parse_args()
    h = load_humanoid()
    print(f"{h!r}; timestep {h.model.opt.timestep * 1e3:.0f} ms, integrator implicitfast")
    results = bench_ik(h, args.quick)
    bench_physics(h, results, args.quick)
    bench_render(h, results, args.quick)


if __name__ == "__main__":
    main()
