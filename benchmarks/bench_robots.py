"""Per robot (ours, G1, dm_suite, cmu): IK time per solve, the physics check's
real-time factor, and which catalog postures hold from standing.

Run: ``python benchmarks/bench_robots.py [--postures standing,t-pose] [--models g1]``.
Prints one table; saves nothing. The G1 needs ``humanoid-pose robots fetch g1``.
IK time is the mean over the catalog postures of one ``solve_ik``; the real-time
factor is simulated seconds over wall seconds of ``check_balance`` (with its balance
repair, as the pipeline runs it), summed over the postures; "CPU RTF" is the same over
this process's CPU seconds, which other work on a shared machine disturbs less.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from humanoid_pose.robot.catalog import CATALOG, posture_keypoints  # noqa: E402
from humanoid_pose.robot.floor import is_floor_support  # noqa: E402
from humanoid_pose.robot.model import load_humanoid  # noqa: E402
from humanoid_pose.robot.physics import check_balance  # noqa: E402
from humanoid_pose.robot.retarget import solve_ik  # noqa: E402

_MODELS = ("humanoid", "g1", "dm_suite", "cmu")


def phase_tilts(report) -> dict[str, float]:
    """The largest torso tilt [deg] in each phase of a balance report's trajectory."""
    traj = report.trajectory
    out: dict[str, float] = {}
    for k, name in enumerate(traj.phase_names):
        seen = traj.tilt[traj.phase == k]
        if len(seen):
            out[name] = max(out.get(name, 0.0), float(np.degrees(seen.max())))
    return out


def bench(model: str, postures: list[str]) -> dict:
    h = load_humanoid(model)
    ik_times, sim, wall, cpu, held = [], 0.0, 0.0, 0.0, {}
    for name in postures:
        keypoints = posture_keypoints(name)
        t0 = time.perf_counter()
        ik = solve_ik(keypoints, h, support=CATALOG[name].support)
        ik_times.append(time.perf_counter() - t0)
        t0, c0 = time.perf_counter(), time.process_time()
        report = check_balance(ik, h)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        sim += report.duration
        tilts = phase_tilts(report)
        worst = max(tilts, key=tilts.get)
        held[name] = (
            "held" + (" (repaired)" if report.repaired else "")
            if report.upright
            else f"fell {report.fell_at:.1f}s {report.fell_phase}"
        ) + f", tilt {tilts[worst]:.1f} deg ({worst}), hold {tilts.get('hold', 0.0):.1f}"
    return {
        "ik_ms": 1000 * float(np.mean(ik_times)),
        "rtf": sim / wall,
        "cpu_rtf": sim / cpu,
        "held": held,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=",".join(_MODELS))
    # The postures on feet or seat; the floor postures have bench_humanoid.py's table.
    standing = [n for n, p in CATALOG.items() if not is_floor_support(p.support)]
    parser.add_argument("--postures", default=",".join(standing))
    args = parser.parse_args()
    print_table(args.models.split(","), args.postures.split(","))


def print_table(models: list[str], postures: list[str]) -> None:
    """The per-robot table: IK time, real-time factors and postures held."""
    print(f"{'model':9s} {'IK [ms]':>8s} {'RTF':>5s} {'CPU RTF':>7s}  postures")
    for model in models:
        r = bench(model, postures)
        held = "; ".join(f"{k}: {v}" for k, v in r["held"].items())
        rates = f"{r['rtf']:5.2f} {r['cpu_rtf']:7.2f}"
        print(f"{model:9s} {r['ik_ms']:8.0f} {rates}  {held}", flush=True)


if __name__ == "__main__":
    main()
