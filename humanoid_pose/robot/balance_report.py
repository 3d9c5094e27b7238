"""What a physics check reports: the simulated :class:`Trajectory` and the
:class:`BalanceReport` of :func:`humanoid_pose.robot.physics.check_balance` (verdict,
measurements, repair, and their JSON form)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from humanoid_pose._json import finite_or_none as _finite_or_none
from humanoid_pose._json import jsonable as _jsonable
from humanoid_pose.robot.retarget import IKResult

__all__ = [
    "Trajectory",
    "BalanceReport",
    "VERDICTS",
    "MAX_CONTACT_SLIP",
    "CONTACT_KEPT",
    "verdict_of",
    "verdict_short",
]

MAX_CONTACT_SLIP = 0.02  # A held floor posture's contacts move less than this in the hold [m].
CONTACT_KEPT = 0.95  # Share of the hold each planned contact must touch the floor for.

VERDICTS = ("upright", "held", "fell", "collapsed", "not held")
"""What :attr:`BalanceReport.verdict` can say: a standing posture is ``upright`` or
``fell``; a floor posture is ``held``, ``fell`` (its torso dropped or tilted past
the limits), ``collapsed`` (a part its support does not name touched the floor in
the hold, or a planned contact left it) or ``not held`` (its contacts slipped, a
joint left its range, or the pose was not reached)."""


@dataclass(frozen=True)
class Trajectory:
    """A simulated motion, sampled at a fixed rate.

    Attributes:
        time: (T,) [s].
        qpos: (T, nq).
        torso_height: (T,) neck keypoint height [m].
        tilt: (T,) torso axis angle from its reference direction [rad] (for
            :func:`simulate`, from its direction at t = 0).
        com_margin: (T,) signed CoM distance to the edge of the floor contact
            polygon, positive inside [m]; NaN while nothing touches the floor.
        model_name: The humanoid's name.
        model_path: Its MJCF path.
        phase: (T,) index into ``phase_names`` of the phase each sample is in.
        phase_names: Names of the phases, in order (empty for a plain simulation).
        phase_starts: (P,) start time of each phase [s].
        reference_height: (T,) the torso height below 85 % of which the body
            counts as fallen, over 0.85 [m]; NaN where no plan gives one.
    """

    time: np.ndarray
    qpos: np.ndarray
    torso_height: np.ndarray
    tilt: np.ndarray
    com_margin: np.ndarray
    model_name: str = ""
    model_path: str = ""
    phase: np.ndarray | None = None
    phase_names: tuple[str, ...] = ()
    phase_starts: np.ndarray | None = None
    reference_height: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = np.asarray(self.time).shape
        if len(n) != 1:
            raise ValueError(f"time must have shape (T,). Got {n}.")
        t = n[0]
        if self.phase is None:
            object.__setattr__(self, "phase", np.zeros(t, dtype=int))
        if self.phase_starts is None:
            object.__setattr__(self, "phase_starts", np.zeros(len(self.phase_names)))
        if self.reference_height is None:
            object.__setattr__(self, "reference_height", np.full(t, np.nan))
        for name in ("time", "qpos", "torso_height", "tilt", "com_margin", "reference_height"):
            arr = np.asarray(getattr(self, name), dtype=float)
            want = (t,) if name != "qpos" else (t, arr.shape[-1] if arr.ndim == 2 else -1)
            if (
                arr.shape[0] != t
                or (name == "qpos" and arr.ndim != 2)
                or (name != "qpos" and arr.ndim != 1)
            ):
                raise ValueError(f"{name} must have shape {want}. Got {arr.shape}.")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        phase = np.asarray(self.phase, dtype=int)
        if phase.shape != (t,):
            raise ValueError(f"phase must have shape ({t},). Got {phase.shape}.")
        starts = np.asarray(self.phase_starts, dtype=float)
        if starts.shape != (len(self.phase_names),):
            raise ValueError(
                f"phase_starts must have shape ({len(self.phase_names)},). Got {starts.shape}."
            )
        for arr in (phase, starts):
            arr.setflags(write=False)
        object.__setattr__(self, "phase", phase)
        object.__setattr__(self, "phase_starts", starts)
        object.__setattr__(self, "phase_names", tuple(self.phase_names))

    def __len__(self) -> int:
        return len(self.time)

    @property
    def fps(self) -> float:
        """Sampling rate [1/s]."""
        return float(1.0 / np.median(np.diff(self.time))) if len(self.time) > 1 else 0.0

    def phase_at(self, t: float) -> str | None:
        """Name of the phase running at time ``t`` [s] (None without phases)."""
        if not self.phase_names:
            return None
        k = int(np.searchsorted(self.phase_starts, t, side="right")) - 1
        return self.phase_names[max(k, 0)]


@dataclass(frozen=True)
class BalanceReport:
    """What happened when the humanoid went from standing into a pose and held it.

    Attributes:
        upright: The body never fell in any phase (torso height and tilt within
            the limits of the module docstring at every instant; for a floor
            posture, its torso within 5 cm of its planned height as well).
        fell_at: First time [s] the body was no longer upright, or None.
        fell_phase: The phase it fell in, or None.
        phases: ``({"name", "start", "end"}, ...)`` of the simulated motion [s].
        duration: Simulated time, whole motion [s].
        hold_duration: Length of the final hold [s].
        reached: The held pose matches the IK pose: mean keypoint distance at the
            end of the hold, after a rigid alignment, below 5 cm.
        pose_error: That distance [m].
        root_drift: Horizontal distance of the root from the start of the hold
            to its end [m].
        max_root_drift: Largest horizontal root distance from the hold's start [m].
        min_torso_height: Lowest torso height over the whole motion [m].
        min_height_ratio: Smallest torso height over its reference height.
        max_tilt: Largest tilt over the whole motion [rad].
        com_margin_start: Static CoM margin of the pose that was simulated [m].
        com_margin_min: Smallest CoM margin during the hold (NaN if never in contact).
        foot_slip: Foot -> largest horizontal displacement during the hold [m],
            for the feet that carry the pose.
        stance_foot_down: For a motion with a stance foot (one foot lifts or
            steps), whether that foot stayed flat on the floor (lifted by at most
            2 cm, tipped by at most 10 deg) while it alone carried the body, until
            the body fell or the other foot landed; None otherwise.
        stance_foot_slip: That foot's largest horizontal displacement from where
            it started, until the body fell or the motion ended [m]; None
            without a stance foot.
        non_foot_contacts: Geom name -> first time [s] it touched the floor
            (a seated pose's own seat included).
        actuators_too_weak: Joint -> ``[needed, available]`` torque [N m] where
            merely standing still in the start stance or in the pose (gravity,
            on the support feet) needs more than the joint's actuator can give:
            why a model falls that the controller cannot help.
        joint_limit_violations: Joint -> largest excursion beyond its range [rad],
            for excursions over ``limit_tol``.
        limit_tol: The tolerance used [rad].
        statically_stable: The pose's CoM was inside its support polygon by at
            least 1 cm before any repair.
        repaired: A balance repair was applied (see ``repair``).
        repair: What the repair changed: attempts, joint changes [deg], CoM
            margins, PA-MPJPE of the repaired pose against the lifted one (the
            IK targets) [m], and of the unrepaired IK pose for comparison.
        ik: The IK result that was simulated (the repaired one when repaired).
        trajectory: The simulated motion: the video is drawn from it.
        original: Summary of the unrepaired run when a repair was tried.
        verdict: What the run says in one word (:data:`VERDICTS`):
            ``upright`` / ``fell`` for a standing posture; ``held`` / ``fell`` /
            ``collapsed`` / ``not held`` for a floor posture. ``held``: reached
            (``pose_error`` below 5 cm), the planned parts on the floor through the
            hold (each touching it for at least 95 % of it), their slip below 2 cm,
            no other part touching, no joint past its range, never fallen.
        verdict_at: When what the verdict reports happened [s] (the fall, the first
            unplanned contact), or None.
        verdict_phase: The phase it happened in, or None.
        floor: For a floor posture, what its hold rested on: ``required`` and
            ``allowed`` parts, ``touching_share`` (part -> share of the hold it
            touched the floor), ``slip`` (part -> largest horizontal displacement of
            its contact point in the hold [m]), ``max_slip`` [m],
            ``unplanned_contacts`` (part -> first time [s] it touched in the hold);
            None for a standing posture.
    """

    upright: bool
    fell_at: float | None
    fell_phase: str | None
    phases: tuple[Mapping[str, Any], ...]
    duration: float
    hold_duration: float
    reached: bool
    pose_error: float
    root_drift: float
    max_root_drift: float
    min_torso_height: float
    min_height_ratio: float
    max_tilt: float
    com_margin_start: float
    com_margin_min: float
    foot_slip: Mapping[str, float]
    stance_foot_down: bool | None
    stance_foot_slip: float | None
    non_foot_contacts: Mapping[str, float]
    actuators_too_weak: Mapping[str, Sequence[float]]
    joint_limit_violations: Mapping[str, float]
    limit_tol: float
    statically_stable: bool
    repaired: bool
    repair: Mapping[str, Any]
    ik: IKResult
    trajectory: Trajectory
    original: Mapping[str, Any] | None = None
    verdict: str = ""
    verdict_at: float | None = None
    verdict_phase: str | None = None
    floor: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if not self.verdict:  # Built by hand (or read from an older file): from upright.
            object.__setattr__(self, "verdict", "upright" if self.upright else "fell")

    @property
    def ok(self) -> bool:
        """The verdict is a success: ``upright`` (standing) or ``held`` (on the floor)."""
        return self.verdict in ("upright", "held")

    def summary(self) -> dict[str, Any]:
        """The scalar findings as plain Python values."""
        return {
            "verdict": self.verdict,
            "verdict_at": None if self.verdict_at is None else float(self.verdict_at),
            "verdict_phase": self.verdict_phase,
            "floor": _jsonable(self.floor),
            "upright": bool(self.upright),
            "fell_at": None if self.fell_at is None else float(self.fell_at),
            "fell_phase": self.fell_phase,
            "phases": [dict(p) for p in self.phases],
            "duration": float(self.duration),
            "hold_duration": float(self.hold_duration),
            "reached": bool(self.reached),
            "pose_error": float(self.pose_error),
            "root_drift": float(self.root_drift),
            "max_root_drift": float(self.max_root_drift),
            "min_torso_height": float(self.min_torso_height),
            "min_height_ratio": float(self.min_height_ratio),
            "max_tilt": float(self.max_tilt),
            "com_margin_start": float(self.com_margin_start),
            "com_margin_min": _finite_or_none(self.com_margin_min),
            "foot_slip": {k: float(v) for k, v in self.foot_slip.items()},
            "stance_foot_down": self.stance_foot_down,
            "stance_foot_slip": _finite_or_none(self.stance_foot_slip)
            if self.stance_foot_slip is not None
            else None,
            "non_foot_contacts": {k: float(v) for k, v in self.non_foot_contacts.items()},
            "actuators_too_weak": {
                k: [float(x) for x in v] for k, v in self.actuators_too_weak.items()
            },
            "joint_limit_violations": {k: float(v) for k, v in self.joint_limit_violations.items()},
            "limit_tol": float(self.limit_tol),
            "statically_stable": bool(self.statically_stable),
            "repaired": bool(self.repaired),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable report (angles [rad], lengths [m], times [s])."""
        out = self.summary()
        out["repair"] = _jsonable(self.repair)
        out["original"] = _jsonable(self.original)
        out["support"] = list(self.ik.support)
        out["support_mode"] = self.ik.support_mode
        out["joint_targets"] = {k: float(v) for k, v in self.ik.joint_targets.items()}
        out["model_name"] = self.ik.model_name
        out["model_path"] = self.ik.model_path
        out["sole_height_error"] = {
            k: float(v) for k, v in (self.ik.info or {}).get("sole_height_error", {}).items()
        }
        out["com_margin_series"] = {
            "time": self.trajectory.time.tolist(),
            "margin": [_finite_or_none(v) for v in self.trajectory.com_margin],
        }
        out["definitions"] = {
            "upright": (
                "torso (neck keypoint) height >= 85 % of the lower of the running phase's "
                "two keyframe heights, and tilt <= 20 deg, throughout the motion"
            ),
            "tilt": "angle of the mid-hip->neck axis from the nearest planned direction",
            "com_margin": "signed distance of CoM xy to the floor-contact polygon edge",
            "foot_slip": "largest horizontal displacement of a support foot during the hold",
            "reached": "mean keypoint distance to the IK pose at the end, rigidly aligned, < 5 cm",
        }
        return out


def verdict_of(balance: Any) -> tuple[str, float | None, str | None]:
    """``(verdict, when [s], phase)`` of a :class:`BalanceReport` or of one read back
    from a run folder; a report written before floor postures has only ``upright``
    and ``fell_at``: "upright" or "fell" then."""
    verdict = getattr(balance, "verdict", "") or ("upright" if balance.upright else "fell")
    when = getattr(balance, "verdict_at", None)
    phase = getattr(balance, "verdict_phase", None)
    if verdict == "fell":
        when = balance.fell_at if when is None else when
        phase = balance.fell_phase if phase is None else phase
    return verdict, when, phase


def verdict_short(balance: Any) -> str:
    """The verdict in a few words: "upright", "held" ("... after repair"), "fell at
    5.0 s (land)", "collapsed at 20.1 s (hold)", "not held" (why: the report's
    ``floor``)."""
    verdict, when, phase = verdict_of(balance)
    if verdict in ("upright", "held"):
        return verdict + (" after repair" if getattr(balance, "repaired", False) else "")
    if when is not None:
        return f"{verdict} at {float(when):.1f} s ({phase})"
    return verdict
