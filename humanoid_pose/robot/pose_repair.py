"""Balance repair by posture: the nearest version of a pose that the humanoid can hold.

A pose lifted from real photos can be one the controller cannot hold: the
development set's warrior II stands 1.2 m wide (the catalog's 0.9 m), and the
humanoid falls stepping out into it. Raising the IK's CoM weight does not help a
stance that is simply too wide. :func:`repair_steps` lists changes of the
pose's keypoint targets in the order a person would accept them (the issue's
order of preference): a narrower stance, less knee bend, less torso lean, the
arms nearer the body, each in growing amounts and each applied on top of the
previous kinds at their largest; the physics check tries them in turn (after
its CoM-weight repairs) and keeps
the first that holds, as long as it stays within ``max_distance`` PA-MPJPE of
the lifted pose (80 mm: beyond it, the pose is another posture, and the run
says "fell").

Every function is pure: (14, 3) world keypoints [m], z up, in
:data:`~humanoid_pose.skeleton.KEYPOINTS` order, in and out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from humanoid_pose.skeleton import KEYPOINT_INDEX, KEYPOINTS, mid_hip

__all__ = [
    "MAX_REPAIR_DISTANCE",
    "RepairStep",
    "narrower_stance",
    "straighter_knees",
    "less_lean",
    "arms_nearer",
    "repair_steps",
]

MAX_REPAIR_DISTANCE = 0.08
"""The farthest a repaired pose may be from the lifted one [m, PA-MPJPE]."""

_I = KEYPOINT_INDEX
_UP = np.array([0.0, 0.0, 1.0])
_SIDES = ("left", "right")


def _check(keypoints: npt.ArrayLike) -> np.ndarray:
    k = np.array(keypoints, dtype=float)
    if k.shape != (len(KEYPOINTS), 3) or not np.isfinite(k).all():
        raise ValueError(f"keypoints must be (14, 3) and finite. Got {k.shape}.")
    return k


def narrower_stance(keypoints: npt.ArrayLike, keep: float) -> np.ndarray:
    """Feet drawn in towards the body: each leg's horizontal reach scaled by ``keep``.

    The ankle's horizontal offset from its hip is scaled by ``keep`` in [0, 1]
    and the knee's by the same amount along the leg, heights unchanged, so both
    feet stay on the floor where they were on it.
    """
    k = _check(keypoints)
    for side in _SIDES:
        hip, knee, ankle = (_I[f"{side}_{n}"] for n in ("hip", "knee", "ankle"))
        reach = k[ankle, :2] - k[hip, :2]
        k[ankle, :2] = k[hip, :2] + keep * reach
        k[knee, :2] += (keep - 1.0) * 0.5 * reach
    return k


def straighter_knees(keypoints: npt.ArrayLike, keep: float) -> np.ndarray:
    """Each knee moved towards the hip-ankle line: its offset from it scaled by ``keep``."""
    k = _check(keypoints)
    for side in _SIDES:
        hip, knee, ankle = (_I[f"{side}_{n}"] for n in ("hip", "knee", "ankle"))
        axis = k[ankle] - k[hip]
        length2 = float(axis @ axis)
        if length2 < 1e-12:
            continue
        t = float(np.clip((k[knee] - k[hip]) @ axis / length2, 0.0, 1.0))
        on_line = k[hip] + t * axis
        k[knee] = on_line + keep * (k[knee] - on_line)
    return k


def less_lean(keypoints: npt.ArrayLike, keep: float) -> np.ndarray:
    """The torso (mid-hip -> neck) turned towards vertical, ``keep`` of its lean kept.

    Everything above the hips (head, neck, arms) moves with the neck.
    """
    k = _check(keypoints)
    if keep >= 1.0:
        return k
    mid = mid_hip(k)
    axis = k[_I["neck"]] - mid
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return k
    new_axis = keep * axis / length + (1.0 - keep) * _UP
    new_axis *= length / np.linalg.norm(new_axis)
    shift = mid + new_axis - k[_I["neck"]]
    upper = [_I[n] for n in KEYPOINTS if not n.endswith(("_hip", "_knee", "_ankle"))]
    k[upper] += shift
    return k


def arms_nearer(keypoints: npt.ArrayLike, keep: float) -> np.ndarray:
    """Each arm's bones turned towards hanging down, ``keep`` of their direction kept."""
    k = _check(keypoints)
    for side in _SIDES:
        chain = [_I[f"{side}_{n}"] for n in ("shoulder", "elbow", "wrist")]
        bones = [k[b] - k[a] for a, b in zip(chain[:-1], chain[1:])]
        base = k[chain[0]].copy()
        for b, bone in zip(chain[1:], bones):
            length = float(np.linalg.norm(bone))
            if length < 1e-9:
                continue
            d = keep * bone / length - (1.0 - keep) * _UP
            norm = float(np.linalg.norm(d))
            d = d / norm if norm > 1e-9 else -_UP
            k[b] = base + d * length
            base = k[b].copy()
    return k


@dataclass(frozen=True)
class RepairStep:
    """One candidate change: the share of each kind of the pose that is kept (1: unchanged)."""

    stance: float = 1.0
    knees: float = 1.0
    lean: float = 1.0
    arms: float = 1.0

    def apply(self, keypoints: npt.ArrayLike) -> np.ndarray:
        """The keypoints with this step's changes, (14, 3) [m]."""
        k = narrower_stance(keypoints, self.stance)
        k = straighter_knees(k, self.knees)
        k = less_lean(k, self.lean)
        return arms_nearer(k, self.arms)

    def describe(self) -> str:
        parts = [
            f"{name} {100 * (1 - v):.0f} % less"
            for name, v in (
                ("stance (feet to hips)", self.stance),
                ("knee bend", self.knees),
                ("torso lean", self.lean),
                ("arm reach", self.arms),
            )
            if v < 1.0
        ]
        return ", ".join(parts) or "unchanged"


# Shares kept per kind, the smaller change first. Each physics try is a full run
# from standing (about 6 s for a wide stance on 2 cores), so few: on the
# development set's warrior II (feet 1.14 m apart), feet 30 % nearer their hips
# still fell in the landing of the step out (torso tilt 23 deg for a moment),
# 50 % nearer held (0.89 m apart, 73 mm PA-MPJPE from the lifted pose).
_AMOUNTS = {"stance": (0.7, 0.5), "knees": (0.7,), "lean": (0.7,), "arms": (0.7,)}


def repair_steps() -> tuple[RepairStep, ...]:
    """Candidate changes in order of preference: stance width, knee bend, torso lean, arms.

    Each kind is tried in growing amounts on top of the earlier kinds at their
    largest (so the knee bend is reduced only once a narrower stance alone did
    not hold): the feet 30 % then 50 % nearer their hips, then also 30 % less
    knee bend, then also 30 % less torso lean, then also the arms 30 % nearer
    hanging down.
    """
    steps: list[RepairStep] = []
    done: dict[str, float] = {}
    for kind, amounts in _AMOUNTS.items():
        for keep in amounts:
            steps.append(RepairStep(**{**done, kind: keep}))
        done[kind] = amounts[-1]
    return tuple(steps)
