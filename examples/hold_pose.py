"""3D keypoints from a JSON file -> mink IK -> physics balance check -> MP4 video.

Input JSON: ``{"keypoints": [[x, y, z], ...]}`` with the 14 keypoints in
``humanoid_pose.skeleton.KEYPOINTS`` order, or ``{"keypoints": {"head": [x, y, z],
...}}`` by name; any frame and unit (the IK retargets bone directions). Optional
``"up": [0, 0, 1]`` names the input's up direction (default z up).

Saves ``VIDEO`` (the balance check's own simulation: the humanoid moving from a
neutral stance into the pose and holding it, while the camera orbits), ``VIDEO``
with ``.png`` (its last frame) and ``<VIDEO stem>_report.json`` (IK and balance
report, phases included).

    python examples/hold_pose.py pose.json out/pose.mp4
    python examples/hold_pose.py --write-example "tree pose" tree.json  # a sample input
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # Before mujoco is imported.

import numpy as np  # noqa: E402

from humanoid_pose.pictures import camera as hp_camera
from humanoid_pose.pictures import render
from humanoid_pose.skeleton import KEYPOINTS  # noqa: E402


def read_keypoints(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(14, 3) keypoints and (3,) up direction from a JSON file."""
    doc = json.loads(path.read_text(encoding="utf-8"))
    raw = doc["keypoints"] if isinstance(doc, dict) and "keypoints" in doc else doc
    if isinstance(raw, dict):
        missing = [k for k in KEYPOINTS if k not in raw]
        if missing:
            raise SystemExit(f"{path}: keypoints lack {missing}; need all of {list(KEYPOINTS)}.")
        raw = [raw[k] for k in KEYPOINTS]
    keypoints = np.asarray(raw, dtype=float)
    up = np.asarray(doc.get("up", (0.0, 0.0, 1.0)) if isinstance(doc, dict) else (0, 0, 1), float)
    return keypoints, up


def write_example(posture: str, path: Path) -> None:
    """Write the catalog posture's keypoints (world frame, z up) as an input file."""
    from humanoid_pose.robot.catalog import get_posture, posture_keypoints

    kp = posture_keypoints(get_posture(posture))
    doc = {"posture": posture, "up": [0, 0, 1], "keypoints": dict(zip(KEYPOINTS, kp.tolist()))}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    print(f"Wrote {path}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("keypoints", type=Path, nargs="?", help="input JSON")
    parser.add_argument("video", type=Path, nargs="?", help="output .mp4")
    parser.add_argument("--hold", type=float, default=5.0, help="hold time [s]")
    parser.add_argument("--orbit", type=float, default=15.0, help="camera orbit [deg/s]")
    parser.add_argument("--width", type=int, default=hp_camera.DEFAULT_WIDTH)
    parser.add_argument("--height", type=int, default=hp_camera.DEFAULT_HEIGHT)
    parser.add_argument("--write-example", metavar="POSTURE", help="write a sample input JSON")
    args = parser.parse_args(argv)

    if args.write_example:
        if args.keypoints is None:
            parser.error("--write-example needs the output JSON path")
        write_example(args.write_example, args.keypoints)
        return 0
    if args.keypoints is None or args.video is None:
        parser.error("give the input JSON and the output video path")

    from humanoid_pose.robot.physics import check_balance, humanoid_for
    from humanoid_pose.robot.retarget import solve_ik

    keypoints, up = read_keypoints(args.keypoints)
    ik = solve_ik(keypoints, up=up)
    print(
        f"IK: {ik.iterations} iterations, converged={ik.converged}, support={ik.support_mode}, "
        f"max bone direction error {np.rad2deg(ik.max_direction_error):.1f} deg, "
        f"CoM margin {100 * ik.com_margin:.1f} cm"
    )
    report = check_balance(ik, duration=args.hold)
    phases = ", ".join(f"{p['name']} {p['start']:.1f} s" for p in report.phases)
    print(
        f"Physics: upright={report.upright}, fell_at={report.fell_at} ({report.fell_phase}), "
        f"phases: {phases}; lowest torso {report.min_torso_height:.2f} m, "
        f"repaired={report.repaired}, "
        f"joint-limit violations {dict(report.joint_limit_violations) or 'none'}"
    )
    trajectory = report.trajectory
    video = render.render_pose_video(
        trajectory,
        args.video,
        humanoid=humanoid_for(report.ik),
        orbit_deg_per_s=args.orbit,
        width=args.width,
        height=args.height,
    )
    still = video.with_suffix(".png")
    render.render_still(
        humanoid_for(report.ik), trajectory.qpos[-1], still, width=args.width, height=args.height
    )
    summary = {"ik": report.ik.to_dict(), "balance": report.to_dict(), "video": str(video)}
    report_path = video.with_name(f"{video.stem}_report.json")  # Never the input's name.
    report_path.write_text(json.dumps(summary, indent=1), encoding="utf-8")
    print(f"Wrote {video} ({len(trajectory)} samples), {still} and {report_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
