"""The joint targets as a table: each joint's target, its limits and the margin to them.

What the Python API exists to return (``LearnedPose.joint_targets``), laid out as
robot people read it: the robot's joint name, the target in radians and degrees,
the joint's range, the margin to the nearer limit, and a flag where that margin is
under :data:`NEAR_LIMIT` (a target a servo can barely hold, or a sign that the IK
pressed the pose against the joint's stop). Pure: dicts and floats in, rows out;
the report (:mod:`humanoid_pose.run.report`) and the exports
(:mod:`humanoid_pose.run.exports`) share it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

__all__ = ["NEAR_LIMIT", "JointRow", "joint_rows"]

NEAR_LIMIT = math.radians(5.0)
"""A target nearer than this to a limit is flagged [rad]."""


@dataclass(frozen=True)
class JointRow:
    """One joint of the table; angles [rad].

    Attributes:
        name: The robot's joint name.
        target: The target angle [rad].
        lower: The joint's lower limit [rad]; None where the run did not save limits.
        upper: The joint's upper limit [rad]; None as ``lower``.
        margin: Distance from the target to the nearer limit [rad], negative when
            the target is outside the range; None without limits.
        near_limit: ``margin`` < :data:`NEAR_LIMIT`.
    """

    name: str
    target: float
    lower: float | None
    upper: float | None
    margin: float | None
    near_limit: bool

    @property
    def target_deg(self) -> float:
        """The target [deg]."""
        return math.degrees(self.target)


def joint_rows(
    joint_targets: Mapping[str, float],
    joint_limits: Mapping[str, Sequence[float]] | None = None,
    *,
    near: float = NEAR_LIMIT,
) -> list[JointRow]:
    """The table's rows, in the order of ``joint_targets`` (the robot's joint order).

    Args:
        joint_targets: Joint name -> target [rad].
        joint_limits: Joint name -> (lower, upper) [rad]; a joint missing from it
            (or None) gets no limits, margin or flag.
        near: Margin under which a row is flagged [rad].

    Returns:
        One :class:`JointRow` per joint.

    Raises:
        ValueError: A non-finite target, or limits that are not two finite
            numbers with lower <= upper.
    """
    rows = []
    limits = joint_limits or {}
    for name, target in joint_targets.items():
        t = float(target)
        if not math.isfinite(t):
            raise ValueError(f"joint {name!r}: target must be finite. Got {target!r}.")
        lo = hi = margin = None
        if name in limits:
            pair = tuple(float(x) for x in limits[name])
            if len(pair) != 2 or not all(map(math.isfinite, pair)) or pair[0] > pair[1]:
                raise ValueError(f"joint {name!r}: limits must be (lower, upper). Got {pair!r}.")
            lo, hi = pair
            margin = min(t - lo, hi - t)
        rows.append(JointRow(name, t, lo, hi, margin, margin is not None and margin < near))
    return rows
