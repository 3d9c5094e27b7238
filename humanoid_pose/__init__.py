"""humanoid-pose: teach a simulated humanoid what a posture word means.

Pipeline (one module per stage): keyword -> images (:mod:`~humanoid_pose.sources`)
-> 2D skeletons (:mod:`~humanoid_pose.estimation`) -> plausibility filter and
features (:mod:`~humanoid_pose.skeleton`) -> hierarchical binary clustering and
approximate pose (:mod:`~humanoid_pose.clustering`) -> 3D skeleton
(:mod:`~humanoid_pose.lifting`) -> mink IK (:mod:`~humanoid_pose.retarget`) ->
the motion from standing into the pose (:mod:`~humanoid_pose.motion`) under a
balance controller (:mod:`~humanoid_pose.controller`), simulated once and judged
(:mod:`~humanoid_pose.physics`) -> that trajectory drawn off-screen as the video
(:mod:`~humanoid_pose.render`).
"""

from __future__ import annotations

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
