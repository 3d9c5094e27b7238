"""Learn "tree pose" end to end with the Python API and save the run folder.

Renders 300 images of the built-in library (offline), estimates their 2D
skeletons with BlazePose, clusters them, lifts the approximate pose to 3D,
drives the MuJoCo humanoid into it with mink and checks its balance in physics.

Saves ``examples/out/tree_pose/``: ``video.mp4`` (the humanoid moving into the
pose and holding it), ``still.png``, ``pose.json`` (joint targets in radians and
the balance report), ``pose.npz`` and ``report.html``.

    python examples/learn_tree_pose.py
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # Read once, when mujoco is imported.

from humanoid_pose import learn_pose  # noqa: E402

OUT = Path(__file__).parent / "out" / "tree_pose"


def main() -> None:
    result = learn_pose("tree pose", n_images=300, seed=0)
    paths = result.save(OUT)
    print(result.summary_table(paths))
    if result.converged:
        print("\nJoint targets [rad]:")
        for name, angle in result.joint_targets.items():
            print(f"  {name:<22} {angle:+.3f}")


if __name__ == "__main__":  # Worker processes are spawned: keep the work under this guard.
    main()
