"""Lifting 2D poses to a 3D skeleton (section 4.4 of Al-Hami & Lakaemper).

One concept per module:

* :mod:`~humanoid_pose.lifting.lifter`: :func:`lift` (one 2D pose, method
  dispatch) and the :func:`flat_lift` baseline;
* :mod:`~humanoid_pose.lifting.views`: :func:`lift_views`, one 3D pose that
  explains many photographs of the posture, each with its own camera, built on
  :mod:`~humanoid_pose.lifting.affine` (structure from motion of the shape) and
  :mod:`~humanoid_pose.lifting.skeleton_fit` (the humanoid's bundle adjustment);
* :mod:`~humanoid_pose.lifting.kinematic`: the humanoid's joint angles and
  proportions fitted to a 2D pose;
* :mod:`~humanoid_pose.lifting.pmp`: projected matching pursuit (Ramakrishna et
  al. 2012);
* :mod:`~humanoid_pose.lifting.blazepose`: the BlazePose world-keypoint median;
* :mod:`~humanoid_pose.lifting.people`: :func:`depth_from_people`, depth from the
  members' world keypoints where their views do not decide it;
* :mod:`~humanoid_pose.lifting.camera`: weak-perspective and pinhole cameras;
* :mod:`~humanoid_pose.lifting.frames`: the body frame, mirrors, depth flips;
* :mod:`~humanoid_pose.lifting.metrics`: PA-MPJPE and friends;
* :mod:`~humanoid_pose.lifting.results`: :class:`Pose3D`, :class:`LiftCandidate`;
* :mod:`~humanoid_pose.lifting.corpus`: 3D poses sampled from the humanoid.

Body frame of every returned 3D pose: origin at the mid-hip point (midpoint of
the hips), z up, the hip axis (right hip -> left hip) along +y (the body's
left), x = y cross z forward of the body, in [m].
"""

from humanoid_pose.lifting.camera import CAMERA_MODELS, ProjectionCamera, box_lenses, fit_camera
from humanoid_pose.lifting.frames import (
    BONES,
    canonicalize,
    describe_flips,
    flip_signature,
    mirror_3d,
)
from humanoid_pose.lifting.lifter import (
    DEFAULT_METHOD,
    DEFAULT_NOISE,
    TYPICAL_FOCAL_RATIO,
    flat_lift,
    lift,
)
from humanoid_pose.lifting.metrics import pa_mpjpe, procrustes_align, scale_translation_mpjpe
from humanoid_pose.lifting.people import (
    MIN_DECIDING_SPREAD,
    depth_from_people,
    members_world,
    view_spread,
)
from humanoid_pose.lifting.pmp import PoseDictionary, build_dictionary
from humanoid_pose.lifting.results import (
    DEPTH_SOURCES,
    METHODS,
    LiftCandidate,
    MemberViews,
    Pose3D,
)
from humanoid_pose.lifting.views import lift_views

__all__ = [
    "BONES",
    "CAMERA_MODELS",
    "DEFAULT_METHOD",
    "DEFAULT_NOISE",
    "DEPTH_SOURCES",
    "METHODS",
    "MIN_DECIDING_SPREAD",
    "TYPICAL_FOCAL_RATIO",
    "LiftCandidate",
    "MemberViews",
    "Pose3D",
    "PoseDictionary",
    "ProjectionCamera",
    "build_dictionary",
    "canonicalize",
    "depth_from_people",
    "describe_flips",
    "box_lenses",
    "fit_camera",
    "flat_lift",
    "flip_signature",
    "lift",
    "lift_views",
    "members_world",
    "mirror_3d",
    "pa_mpjpe",
    "procrustes_align",
    "scale_translation_mpjpe",
    "view_spread",
]
