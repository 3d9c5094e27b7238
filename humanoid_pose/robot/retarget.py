"""Inverse kinematics: drive a MuJoCo humanoid to a 3D skeleton with mink.

:func:`solve_ik` takes 14 keypoints in any frame and scale (a lifted pose has no
metric scale), retargets them by bone directions onto the robot's own segment
lengths, decides which feet support the body, and solves a differential-IK
problem with mink (solver daqp):

* a position task on every keypoint site (``mink.FrameTask`` without orientation),
* support feet flat on the floor (a ``FrameTask`` on each support foot body with
  an orientation target: the foot's neutral, flat orientation turned by its yaw),
  their ankles at the robot's standing ankle height,
* a ``ComTask`` that pulls the centre of mass inside the support polygon whenever
  it is less than ``com_margin_target`` inside the edge,
* a ``PostureTask`` regulariser towards the neutral stance (it fixes rotations the
  keypoints do not determine, such as an upper arm's twist when the elbow is straight),
* ``ConfigurationLimit`` (joint limits) and ``VelocityLimit`` (step size per iteration).

Up and facing convention: ``up`` gives the input's up direction (default z up,
our body frame). The facing is estimated from the hips and shoulders (the body's
left is the right-to-left hip and shoulder direction), so a skeleton at any yaw,
or in a camera frame with ``up=(0, -1, 0)``, works. The result faces +x with its
left on +y, standing at the world origin.

Size (about 770 lines, over the 300-line guide): two concepts. The pose IK (the mink
problem, its starts, self-collision limit and result) is one; the skeleton geometry
it reads (bone directions, facing, retargeting onto segment lengths, support
detection, about 200 lines) is the other, kept here because the IK's costs are
defined on it; it is the next to move out (the support-polygon geometry, ``signed_margin`` and
the hull, is in :mod:`humanoid_pose.robot.support`).
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import mink
import mujoco
import numpy as np
import numpy.typing as npt

from humanoid_pose.errors import HumanoidPoseError, InvalidKeypointsError, UnknownNameError
from humanoid_pose.robot.floor import (
    contacts_of,
    floor_support_from_keypoints,
    is_floor_support,
    rest_on_floor,
)
from humanoid_pose.robot.humanoid import SUPPORTS, Humanoid
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.robot.support import signed_margin
from humanoid_pose.skeleton import KEYPOINT_INDEX, KEYPOINTS, NUM_KEYPOINTS

__all__ = [
    "BONES",
    "IKResult",
    "IKError",
    "solve_ik",
    "solve_qpos",
    "retarget_keypoints",
    "facing_rotation",
    "detect_support",
    "bone_directions",
    "direction_errors",
    "self_collision_limit",
]

_MID = -1  # Index standing for the mid-hip point in BONES.

BONES: tuple[tuple[int, int], ...] = tuple(
    (KEYPOINT_INDEX[p] if p != "mid_hip" else _MID, KEYPOINT_INDEX[c])
    for p, c in (
        ("mid_hip", "left_hip"),
        ("mid_hip", "right_hip"),
        ("mid_hip", "neck"),
        ("neck", "head"),
        ("neck", "left_shoulder"),
        ("neck", "right_shoulder"),
        ("left_shoulder", "left_elbow"),
        ("right_shoulder", "right_elbow"),
        ("left_elbow", "left_wrist"),
        ("right_elbow", "right_wrist"),
        ("left_hip", "left_knee"),
        ("right_hip", "right_knee"),
        ("left_knee", "left_ankle"),
        ("right_knee", "right_ankle"),
    )
)
"""(parent, child) keypoint indices: one bone ending at each keypoint, parents first
(-1 is the mid-hip point). Bone k ends at keypoint ``BONES[k][1]``."""

_BONE_OF = {child: k for k, (_, child) in enumerate(BONES)}

# Support detection: a foot counts as lifted when its ankle is this much higher
# than the other one [m, in robot units after retargeting].
_LIFTED_FOOT = 0.10
# Seated when the mid-hip is at most this high above the lowest ankle [m].
_SEATED_HIP = 0.25
# Keypoint position task costs: end effectors weigh more than inner joints.
_KEYPOINT_COST = {
    "head": 1.0,
    "neck": 1.0,
    "left_wrist": 2.0,
    "right_wrist": 2.0,
    "left_ankle": 2.0,
    "right_ankle": 2.0,
}
_SUPPORT_ANKLE_COST = 20.0  # Ankles of the support feet: pinned to the floor.
_FOOT_ORIENTATION_COST = 20.0  # Support soles flat.
_VELOCITY_LIMIT = 4.0  # [rad/s] per hinge; with _DT it caps a step at 0.2 rad.
_DT = 0.05  # Integration step of the differential IK [s] (a pseudo time).
# Self-collision pairs closer than the minimum distance plus this are constrained:
# more than one IK step can move a hand (0.2 rad x 0.4 m) [m].
_COLLISION_DETECTION = 0.15


class IKError(HumanoidPoseError):
    """The IK solver failed (the QP had no solution); keeps the last configuration."""

    def __init__(self, message: str, qpos: np.ndarray | None = None) -> None:
        super().__init__(message)
        self.qpos = qpos


@dataclass(frozen=True)
class IKResult:
    """The result of :func:`solve_ik`.

    Attributes:
        qpos: (nq,) solved configuration, support on the floor [m, rad].
        joint_targets: Actuated joint name -> angle [rad] (the actuators' targets).
        direction_error: (14,) angle between each keypoint's bone in the input
            and on the robot [rad] (bones in :data:`BONES`; the bone ending at
            keypoint k).
        support: Feet that carry the body, e.g. ("left", "right"); () when seated.
        support_mode: "both", "left", "right" or "seated".
        com_margin: Signed distance of the CoM (xy) to the support polygon's edge,
            positive inside [m].
        iterations: IK iterations run.
        converged: True when the last step was below ``tol``.
        model_name: Name of the humanoid (see :func:`~humanoid_pose.robot.model.load_humanoid`).
        model_path: Its MJCF path, so physics can reload it.
        target_keypoints: (14, 3) retargeted keypoint targets, world [m].
        keypoints: (14, 3) keypoint sites of the solution, world [m].
        facing: (3, 3) rotation from the input frame to the world (input up -> +z,
            input facing -> +x).
        scale: Robot size over input size (robot metres per input unit).
        com_margin_target: The margin the CoM task aimed for [m].
        info: Solver details: ``starts_tried``, ``total_iterations``, and
            ``sole_height_error`` (support foot -> largest distance of its sole points
            from the floor [m]: 0 when flat on it, no floating, no sinking).
    """

    qpos: np.ndarray
    joint_targets: Mapping[str, float]
    direction_error: np.ndarray
    support: tuple[str, ...]
    support_mode: str
    com_margin: float
    iterations: int
    converged: bool
    model_name: str
    model_path: str
    target_keypoints: np.ndarray
    keypoints: np.ndarray
    facing: np.ndarray
    scale: float
    com_margin_target: float = 0.02
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, shape in (
            ("direction_error", (NUM_KEYPOINTS,)),
            ("target_keypoints", (NUM_KEYPOINTS, 3)),
            ("keypoints", (NUM_KEYPOINTS, 3)),
            ("facing", (3, 3)),
        ):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}. Got {arr.shape}.")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        qpos = np.asarray(self.qpos, dtype=float)
        if qpos.ndim != 1:
            raise ValueError(f"qpos must be a vector of shape (nq,). Got {qpos.shape}.")
        qpos.setflags(write=False)
        object.__setattr__(self, "qpos", qpos)
        if self.support_mode not in SUPPORTS:
            raise UnknownNameError("support", self.support_mode, SUPPORTS)

    @property
    def max_direction_error(self) -> float:
        """Largest bone direction error [rad]."""
        return float(self.direction_error.max())

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary (angles in [rad], lengths in [m])."""
        return {
            "model_name": self.model_name,
            "model_path": self.model_path,
            "qpos": self.qpos.tolist(),
            "joint_targets": dict(self.joint_targets),
            "direction_error": dict(zip(KEYPOINTS, self.direction_error.tolist())),
            "support": list(self.support),
            "support_mode": self.support_mode,
            "com_margin": self.com_margin,
            "com_margin_target": self.com_margin_target,
            "iterations": self.iterations,
            "converged": self.converged,
            "target_keypoints": self.target_keypoints.tolist(),
            "keypoints": self.keypoints.tolist(),
            "facing": self.facing.tolist(),
            "scale": self.scale,
        }


# ----------------------------------------------------------------- geometry
def _check_keypoints(keypoints: npt.ArrayLike, name: str = "keypoints_3d") -> np.ndarray:
    arr = np.array(keypoints, dtype=float)
    if arr.shape != (NUM_KEYPOINTS, 3):
        raise InvalidKeypointsError(f"{name} must have shape (14, 3). Got {arr.shape}.")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        names = [KEYPOINTS[i] for i in np.flatnonzero(bad)]
        raise InvalidKeypointsError(
            f"{name} has missing (NaN or infinite) keypoints {names}; IK needs all 14."
        )
    return arr


def _with_mid_hip(k: np.ndarray) -> np.ndarray:
    """(15, 3): the keypoints plus the mid-hip at index -1."""
    mid = 0.5 * (k[KEYPOINT_INDEX["left_hip"]] + k[KEYPOINT_INDEX["right_hip"]])
    return np.vstack([k, mid])


def bone_directions(keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit direction and length of every bone in :data:`BONES`.

    Args:
        keypoints: (14, 3).

    Returns:
        ``(directions (14, 3), lengths (14,))``; a zero-length bone has direction 0.
    """
    k = _with_mid_hip(keypoints)
    vec = np.array([k[c] - k[p] for p, c in BONES])
    length = np.linalg.norm(vec, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(length[:, None] > 0, vec / length[:, None], 0.0)
    return unit, length


def direction_errors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between corresponding bones of two skeletons, (14,) [rad]."""
    ua, _ = bone_directions(a)
    ub, _ = bone_directions(b)
    cos = np.clip(np.sum(ua * ub, axis=1), -1.0, 1.0)
    return np.arccos(cos)


def facing_rotation(keypoints: np.ndarray, up: npt.ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation taking the input frame to the body frame (up -> +z, facing -> +x).

    The body's left is estimated as the sum of the right-to-left hip and shoulder
    vectors, made perpendicular to ``up``; forward is left x up.

    Args:
        keypoints: (14, 3) in the input frame.
        up: The input frame's up direction (3,).

    Returns:
        (3, 3) rotation matrix R with ``R @ p_input = p_body``.

    Raises:
        InvalidKeypointsError: When hips and shoulders give no left direction (a
            degenerate skeleton, or one lying along ``up``).
    """
    up = np.asarray(up, dtype=float)
    if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) == 0:
        raise ValueError(f"up must be a non-zero vector of shape (3,). Got {up!r}.")
    z = up / np.linalg.norm(up)
    i = KEYPOINT_INDEX
    left = (keypoints[i["left_hip"]] - keypoints[i["right_hip"]]) + (
        keypoints[i["left_shoulder"]] - keypoints[i["right_shoulder"]]
    )
    left = left - (left @ z) * z
    scale = np.ptp(keypoints, axis=0).max()
    if not scale > 0 or np.linalg.norm(left) < 1e-6 * scale:
        raise InvalidKeypointsError(
            "keypoints_3d is degenerate: the hips and shoulders give no left-right "
            "direction (all keypoints at one point, or left and right coincide)."
        )
    y = left / np.linalg.norm(left)
    x = np.cross(y, z)
    return np.stack([x, y, z])


def solve_qpos(
    keypoints_3d: npt.ArrayLike,
    humanoid: Humanoid,
    support: str | Sequence[str] | None = None,
) -> np.ndarray:
    """The configuration (nq,) that :func:`solve_ik` finds for 3D keypoints (14, 3) [m].

    The rendered library's ``pose_solver`` for bodies other than the built-in humanoid
    (:class:`~humanoid_pose.images.sources.library.RenderedLibrary`): it takes the IK as a
    function rather than importing this module.
    """
    return np.array(solve_ik(keypoints_3d, humanoid, support=support).qpos)


def retarget_keypoints(
    keypoints: np.ndarray, humanoid: Humanoid, rotation: np.ndarray
) -> tuple[np.ndarray, float]:
    """Rebuild a skeleton with the robot's segment lengths and the input's bone directions.

    Args:
        keypoints: (14, 3) input keypoints.
        humanoid: The robot; its segment lengths come from its neutral stance.
        rotation: (3, 3) input -> body frame (see :func:`facing_rotation`).

    Returns:
        ``(targets (14, 3), scale)``: targets in the body frame with the mid-hip at
        the origin [m], and robot size over input size.

    Raises:
        InvalidKeypointsError: When a bone has zero length.
    """
    dirs, lengths = bone_directions(keypoints @ rotation.T)
    zero = lengths <= 1e-9 * max(lengths.max(), 1e-300)
    if zero.any():
        names = [
            f"{KEYPOINTS[BONES[k][0]] if BONES[k][0] >= 0 else 'mid_hip'}->{KEYPOINTS[BONES[k][1]]}"
            for k in np.flatnonzero(zero)
        ]
        raise InvalidKeypointsError(f"keypoints_3d is degenerate: bones {names} have zero length.")
    _, robot_len = bone_directions(humanoid.keypoint_positions(humanoid.neutral_qpos()))
    pts = np.zeros((NUM_KEYPOINTS + 1, 3))  # Mid-hip (index -1) at the origin.
    for k, (p, c) in enumerate(BONES):
        pts[c] = pts[p] + robot_len[k] * dirs[k]
    scale = float(robot_len.sum() / lengths.sum())
    return pts[:NUM_KEYPOINTS], scale


def detect_support(targets: np.ndarray) -> str:
    """Which feet carry a (retargeted, z-up, robot-sized) skeleton.

    A floor support when the keypoints resting near the lowest say so
    (:func:`humanoid_pose.robot.floor.floor_support_from_keypoints`: hands and feet,
    knees, knees and hands, the back); else seated when the mid-hip is less than
    0.25 m above the lowest ankle; one foot when the other ankle is more than 0.10 m
    higher; otherwise both.

    Args:
        targets: (14, 3) in the body frame [m].

    Returns:
        "both", "left", "right", "seated" or a floor support.
    """
    i = KEYPOINT_INDEX
    floor = floor_support_from_keypoints(targets)
    if floor is not None:
        return floor
    zl, zr = targets[i["left_ankle"], 2], targets[i["right_ankle"], 2]
    mid = 0.5 * (targets[i["left_hip"], 2] + targets[i["right_hip"], 2])
    if mid - min(zl, zr) < _SEATED_HIP:
        return "seated"
    if zr - zl > _LIFTED_FOOT:
        return "left"
    if zl - zr > _LIFTED_FOOT:
        return "right"
    return "both"


def yaw_rotation(yaw: float) -> np.ndarray:
    """Rotation (3, 3) by ``yaw`` [rad] about the world z axis.

    Written out rather than ``mink.SO3.from_z_radians(yaw).as_matrix()``, which goes
    through a quaternion and differs in the last bit: the motion plans' keyframes are
    built on it, and the landing of a learned warrior II amplifies that bit to 6 deg
    of torso tilt (8.9 -> 14.6 deg, measured). The motion plan uses this one too.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_quat(yaw: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a turn by ``yaw`` [rad] about the world z axis."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _yaw_of(rot: np.ndarray) -> float:
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


# ----------------------------------------------------------------------- IK
def _support_feet(mode: str) -> tuple[str, ...]:
    return {"both": ("left", "right"), "left": ("left",), "right": ("right",)}.get(mode, ())


def _parse_support(support: str | Sequence[str] | None) -> str | None:
    if support is None:
        return None
    if isinstance(support, str):
        if support not in SUPPORTS:
            raise UnknownNameError("support", support, SUPPORTS)
        return support
    feet = tuple(support)
    if not feet:
        return "seated"
    if set(feet) == {"left", "right"}:
        return "both"
    if len(feet) == 1 and feet[0] in ("left", "right"):
        return feet[0]
    raise UnknownNameError("support", str(feet), SUPPORTS)


def solve_ik(
    keypoints_3d: npt.ArrayLike,
    humanoid: Humanoid | None = None,
    *,
    up: npt.ArrayLike = (0.0, 0.0, 1.0),
    support: str | Sequence[str] | None = None,
    max_iters: int = 300,
    tol: float = 1e-4,
    posture_cost: float = 0.02,
    com_cost: float = 10.0,
    com_margin_target: float = 0.02,
    initial_qpos: npt.ArrayLike | None = None,
    balance_feet: Sequence[str] | None = None,
) -> IKResult:
    """Solve for a humanoid configuration whose bones point like the input's.

    Args:
        keypoints_3d: (14, 3) keypoints in any frame and unit, in
            :data:`~humanoid_pose.skeleton.KEYPOINTS` order, none missing.
        humanoid: The robot (default ``load_humanoid()``).
        up: The input frame's up direction; the facing is estimated from the
            hips and shoulders, so any yaw works.
        support: "both", "left", "right", "seated", a sequence of feet, or None
            to decide from the pose (ankle heights; hips near the floor: seated).
        max_iters: Maximum IK iterations.
        tol: Convergence threshold on the largest joint step of an iteration [rad].
        posture_cost: Weight of the regulariser towards the neutral stance.
        com_cost: Weight of the CoM task (raise it to repair balance).
        com_margin_target: The CoM task pulls the CoM this far inside the support
            polygon's edge when it is closer [m].
        initial_qpos: (nq,) warm start; default the neutral stance.
        balance_feet: Feet whose support polygon the CoM task uses (default: the
            support feet). E.g. both feet flat on the floor with the weight over
            the left one: ``support="both", balance_feet=["left"]``.

    Returns:
        The :class:`IKResult`. Deterministic for the same input.

    Raises:
        InvalidKeypointsError: Wrong shape, NaN keypoints, a degenerate skeleton.
        UnknownNameError: An unknown support.
        IKError: When the QP solver finds no solution.
    """
    k_in = _check_keypoints(keypoints_3d)
    if not (isinstance(max_iters, int | np.integer) and max_iters >= 1):
        raise ValueError(f"max_iters must be a positive integer. Got {max_iters!r}.")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive number. Got {tol!r}.")
    h = load_humanoid() if humanoid is None else humanoid
    mode = _parse_support(support)
    rotation = facing_rotation(k_in, up)
    targets, scale = retarget_keypoints(k_in, h, rotation)
    if mode is None:
        mode = detect_support(targets)
    feet = _support_feet(mode)

    neutral = h.neutral_qpos()
    k_neutral = h.keypoint_positions(neutral)
    i = KEYPOINT_INDEX
    if feet:  # Support ankles at the standing ankle height.
        ankle_h = min(k_neutral[i[f"{f}_ankle"], 2] for f in feet)
        lowest = min(targets[i[f"{f}_ankle"], 2] for f in feet)
        targets = targets + [0.0, 0.0, ankle_h - lowest]
        for f in feet:
            targets[i[f"{f}_ankle"], 2] = ankle_h
    else:  # Seated: the height is set by place_on_floor after the solve.
        targets = targets + [0.0, 0.0, 0.1 - targets[:, 2].min()]

    model = h.model
    if initial_qpos is not None:
        q_init = np.array(initial_qpos, dtype=float)
        if q_init.shape != (model.nq,) or not np.isfinite(q_init).all():
            raise ValueError(
                f"initial_qpos must be finite of shape ({model.nq},). Got {q_init.shape}."
            )
        starts = [q_init]
    else:
        starts = [_seed_qpos(h, seed) for seed in _SEEDS] if h.name == "humanoid" else [neutral]
        if h.name != "humanoid":  # A robot map's own further starts.
            starts += [_seed_qpos(h, _with_neutral(h, seed)) for seed in h.ik_seeds]

    com_feet = feet
    if balance_feet is not None:
        com_feet = tuple(balance_feet)
        bad = [f for f in com_feet if f not in ("left", "right")] or (not com_feet and ["()"])
        if bad:
            raise UnknownNameError("foot", str(bad[0]), ("left", "right"))
    problem = _Problem(
        h, targets, feet, neutral, posture_cost, com_cost, com_margin_target, com_feet
    )
    best = None
    total_iterations = 0
    tried = 0
    for q0 in starts:
        tried += 1
        solved, iterations, converged = problem.solve(q0, max_iters, tol)
        total_iterations += iterations
        err = direction_errors(h.keypoint_positions(solved), targets)
        score = float(np.sum(err**2))
        if best is None or score < best[0] - 1e-9:
            best = (score, solved, iterations, converged)
        if err.max() < _GOOD_ENOUGH:
            break
    _, solved, iterations, converged = best
    if is_floor_support(mode):  # On every part its support names, not only the lowest.
        solved = rest_on_floor(h, solved, contacts_of(h, mode).required)
    qpos = h.place_on_floor(solved, support=mode)
    keypoints = h.keypoint_positions(qpos)
    com = h.com(qpos)
    margin = signed_margin(com[:2], h.support_polygon(qpos, feet if feet else "seated"))
    world_targets = targets + [0.0, 0.0, qpos[h.root_qpos_adr + 2] - solved[h.root_qpos_adr + 2]]
    return IKResult(
        qpos=qpos,
        joint_targets=h.joints_from_qpos(qpos),
        direction_error=direction_errors(keypoints, k_in @ rotation.T),
        support=feet,
        support_mode=mode,
        com_margin=float(margin),
        iterations=iterations,
        converged=converged,
        info={
            "starts_tried": tried,
            "total_iterations": total_iterations,
            # Per support foot, the farthest of its sole points from the floor (a flat
            # sole on the floor: 0; floating or sinking otherwise) [m].
            "sole_height_error": {
                f: float(np.abs(h.sole_points(qpos, [f])[:, 2]).max()) for f in feet
            },
        },
        model_name=h.name,
        model_path=str(h.source_path),
        target_keypoints=world_targets,
        keypoints=keypoints,
        facing=rotation,
        scale=scale,
        com_margin_target=float(com_margin_target),
    )


# Starting configurations of models/humanoid.xml tried in turn until one solves
# well: limbs slightly bent away from the straight-down singularity (an arm
# hanging straight cannot be pulled up by a position task), then arms out, then up.
_SEEDS: tuple[dict[str, float], ...] = tuple(
    {k: np.deg2rad(v) for k, v in seed.items()}
    for seed in (
        {
            "left_shoulder_x": 25,
            "right_shoulder_x": 25,
            "left_elbow": 20,
            "right_elbow": 20,
            "left_hip_y": 10,
            "right_hip_y": 10,
            "left_knee": 15,
            "right_knee": 15,
            "left_ankle_y": 5,
            "right_ankle_y": 5,
        },
        {
            "left_shoulder_x": 90,
            "right_shoulder_x": 90,
            "left_elbow": 30,
            "right_elbow": 30,
            "left_hip_y": 30,
            "right_hip_y": 30,
            "left_knee": 45,
            "right_knee": 45,
            "left_hip_x": 10,
            "right_hip_x": 10,
        },
        {
            "left_shoulder_x": 60,
            "right_shoulder_x": 60,
            "left_hip_x": 25,
            "right_hip_x": 25,
            "left_hip_z": 30,
            "right_hip_z": 30,
            "left_knee": 30,
            "right_knee": 30,
            "left_hip_y": 15,
            "right_hip_y": 15,
        },
        {
            "left_shoulder_x": 150,
            "right_shoulder_x": 150,
            "left_elbow": 30,
            "right_elbow": 30,
            "left_hip_y": 60,
            "right_hip_y": 60,
            "left_knee": 90,
            "right_knee": 90,
            "left_hip_z": 20,
            "right_hip_z": 20,
        },
    )
)
_GOOD_ENOUGH = np.deg2rad(8.0)  # A start whose worst bone is within this is kept [rad].


def _seed_qpos(h: Humanoid, seed: Mapping[str, float]) -> np.ndarray:
    return h.place_on_floor(h.qpos_from_joints(seed))


def _with_neutral(h: Humanoid, seed: Mapping[str, float]) -> dict[str, float]:
    """A map's seed over the neutral stance: joints it does not name stay neutral."""
    joints = h.joints_from_qpos(h.neutral_qpos())
    joints.update(seed)
    return joints


def self_collision_limit(
    h: Humanoid, dt: float = _DT, detection: float = _COLLISION_DETECTION, margin: float = 0.0
) -> mink.CollisionAvoidanceLimit | None:
    """mink's collision-avoidance limit on the robot map's self-collision geoms: every
    pair of them MuJoCo would collide, minus pairs the MJCF excludes and pairs already
    closer than the minimum distance in the neutral stance (a limit on those would
    make the QP infeasible from the start).

    Args:
        h: The humanoid; None is returned when its map lists no self-collision geoms.
        dt: The step of the IK the limit is used in [s]: one step closes at most half
            of a pair's remaining gap.
        detection: Pairs closer than the minimum distance plus this are constrained [m].
        margin: Kept on top of the map's minimum distance [m] (a controller whose
            servos lag its commands keeps its commands further apart).
    """
    if h.self_collision is None:
        return None
    names, distance = h.self_collision
    distance += margin
    model = h.model
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]
    excluded = {(int(b1), int(b2)) for b1, b2 in zip(*divmod(model.exclude_signature, 1 << 16))}
    data = mujoco.MjData(model)
    data.qpos[:] = h.neutral_qpos()
    mujoco.mj_kinematics(model, data)
    pairs = []
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            ba, bb = int(model.geom_bodyid[a]), int(model.geom_bodyid[b])
            if ba == bb or (ba, bb) in excluded or (bb, ba) in excluded:
                continue
            if model.body_parentid[ba] == bb or model.body_parentid[bb] == ba:
                continue
            dist = mujoco.mj_geomDistance(model, data, a, b, distance + 1.0, None)
            if dist < distance:
                continue
            pairs.append(([a], [b]))
    if not pairs:
        return None
    return mink.CollisionAvoidanceLimit(
        model,
        geom_pairs=pairs,
        # mink bounds the approach per step by gain x (distance - minimum) / dt, in the
        # units of a velocity, while its QP variable is the step itself: 0.5 dt lets one
        # step close half the remaining gap.
        gain=0.5 * dt,
        minimum_distance_from_collisions=distance,
        collision_detection_distance=distance + detection,
    )


class _Problem:
    """The mink tasks and limits of one retargeted skeleton."""

    def __init__(
        self,
        h: Humanoid,
        targets: np.ndarray,
        feet: tuple[str, ...],
        neutral: np.ndarray,
        posture_cost: float,
        com_cost: float,
        com_margin_target: float,
        com_feet: tuple[str, ...],
    ) -> None:
        model = h.model
        self.h = h
        self.feet = feet
        self.com_feet = com_feet
        self.margin = com_margin_target
        self.tasks: list[mink.Task] = []
        for n, name in enumerate(KEYPOINTS):
            cost = _KEYPOINT_COST.get(name, 1.0)
            if any(name == f"{f}_ankle" for f in feet):
                cost = _SUPPORT_ANKLE_COST
            task = mink.FrameTask(name, "site", position_cost=cost, orientation_cost=0.0)
            task.set_target(mink.SE3.from_translation(targets[n]))
            self.tasks.append(task)
        posture = mink.PostureTask(model, cost=posture_cost)
        posture.set_target(neutral)
        self.tasks.append(posture)
        data0 = mujoco.MjData(model)
        data0.qpos[:] = neutral
        mujoco.mj_kinematics(model, data0)
        self.foot_tasks = {}
        self.foot_rest = {}
        for f in feet:
            body = h.feet[f].body
            self.foot_rest[f] = data0.body(body).xmat.reshape(3, 3).copy()
            task = mink.FrameTask(
                body, "body", position_cost=0.0, orientation_cost=_FOOT_ORIENTATION_COST
            )
            self.foot_tasks[f] = task
            self.tasks.append(task)
        self.com_task = None
        if com_feet:
            self.com_task = mink.ComTask(cost=np.array([com_cost, com_cost, 0.0]))
            self.tasks.append(self.com_task)
        self.limits = [
            mink.ConfigurationLimit(model),
            mink.VelocityLimit(model, {n: _VELOCITY_LIMIT for n in h.joint_names}),
        ]
        collision = self_collision_limit(h)
        if collision is not None:
            self.limits.append(collision)

    def solve(self, q0: np.ndarray, max_iters: int, tol: float) -> tuple[np.ndarray, int, bool]:
        h = self.h
        configuration = mink.Configuration(h.model, q0.copy())
        iterations = 0
        for iterations in range(1, max_iters + 1):  # noqa: B007 - the count is reported.
            for f, task in self.foot_tasks.items():
                rot = configuration.data.body(h.feet[f].body).xmat.reshape(3, 3)
                rest = self.foot_rest[f]
                flat = yaw_rotation(_yaw_of(rot @ rest.T)) @ rest
                task.set_target(
                    mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(flat), np.zeros(3))
                )
            if self.com_task is not None:
                self.com_task.set_target(_com_target(h, configuration, self.com_feet, self.margin))
            try:
                vel = mink.solve_ik(
                    configuration, self.tasks, _DT, "daqp", damping=1e-3, limits=self.limits
                )
            except mink.NoSolutionFound as exc:
                raise IKError(
                    f"IK QP found no solution at iteration {iterations}: {exc}",
                    configuration.q.copy(),
                ) from exc
            configuration.integrate_inplace(vel, _DT)
            if np.abs(vel * _DT).max() < tol:
                return configuration.q.copy(), iterations, True
        return configuration.q.copy(), iterations, False


def _com_target(
    h: Humanoid, configuration: mink.Configuration, feet: tuple[str, ...], margin: float
) -> np.ndarray:
    """Where the CoM task pulls: nowhere (the CoM itself) when the CoM is ``margin``
    inside the support polygon, else towards the polygon's centroid until it is."""
    data = configuration.data
    mujoco.mj_comPos(h.model, data)
    com = data.subtree_com[h.root_body_id].copy()
    poly = h.support_polygon(configuration.q, feet)
    d = signed_margin(com[:2], poly)
    if d >= margin or len(poly) == 0:
        return com
    centre = poly.mean(axis=0)
    towards = centre - com[:2]
    dist = np.linalg.norm(towards)
    if dist < 1e-9:
        return com
    target = com.copy()
    target[:2] += towards / dist * min(margin - d, dist)
    return target
