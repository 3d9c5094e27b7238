"""humanoid-pose: teach a simulated humanoid what a posture word means.

Pipeline (one module per stage): keyword -> images (:mod:`~humanoid_pose.images.sources`)
-> 2D skeletons (:mod:`~humanoid_pose.images.estimation`) -> plausibility filter and
features (:mod:`~humanoid_pose.skeleton`) -> hierarchical binary clustering and
approximate pose (:mod:`~humanoid_pose.consensus.clustering`) -> 3D skeleton
(:mod:`~humanoid_pose.lifting`) -> mink IK (:mod:`~humanoid_pose.robot.retarget`) ->
the motion from standing into the pose (:mod:`~humanoid_pose.robot.motion`) under a
balance controller (:mod:`~humanoid_pose.robot.controller`), simulated once and judged
(:mod:`~humanoid_pose.robot.physics`) -> that trajectory drawn off-screen as the video
(:mod:`~humanoid_pose.pictures.render`).
"""

from __future__ import annotations

from humanoid_pose._deprecated import install_finder
from humanoid_pose.errors import (
    EstimationError,
    HumanoidPoseError,
    InvalidFeaturesError,
    InvalidKeypointsError,
    InvalidModelError,
    RenderError,
    SourceError,
    UnknownNameError,
)
from humanoid_pose.skeleton import KEYPOINTS, PARTS

__version__ = "0.1.0"

# The old one-folder module paths (humanoid_pose.model, ...) resolve for one release,
# with a DeprecationWarning; the finder answers for those names only.
install_finder()

__all__ = [
    "__version__",
    "KEYPOINTS",
    "PARTS",
    "EstimationError",
    "HumanoidPoseError",
    "InvalidFeaturesError",
    "InvalidKeypointsError",
    "InvalidModelError",
    "RenderError",
    "SourceError",
    "UnknownNameError",
    "LearnedPose",
    "NoPoseFoundError",
    "learn_pose",
]

# The whole job pulls in every stage (MuJoCo, MediaPipe, ...): import it on first use.
_LAZY = {"learn_pose", "LearnedPose", "NoPoseFoundError"}


def __getattr__(name: str):
    if name in _LAZY:
        from humanoid_pose import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'humanoid_pose' has no attribute {name!r}")
