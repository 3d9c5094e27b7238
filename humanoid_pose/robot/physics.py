"""Physics check: from standing, into the pose, and held, in one simulation.

:func:`check_balance` plans the motion from the humanoid's neutral stance into
the IK pose (:func:`humanoid_pose.robot.motion.plan_motion`: settle, weight shift,
swing, step, into pose, hold), and simulates all of it once under the
closed-loop balance controller (:class:`humanoid_pose.robot.controller.BalanceController`):
free root, gravity, no welds, no mocap bodies, no forces other than the
actuators'. The :class:`BalanceReport` describes that one run; its
:class:`Trajectory` is what the video is drawn from. A pose that falls gets a
repair, each try re-run from standing, and the report says what changed: first
the motion, not the pose (into a wide stance by the longest step the leg reaches,
then with the other leg leading), then the balance (the IK re-solved with a
stronger CoM task and a wider margin, then with the torso lean reduced), then
the posture (:mod:`humanoid_pose.robot.pose_repair`).

:func:`simulate` is the plain loop (servos tracking a joint-target schedule from
a given state), for tests and experiments.

The report types live in :mod:`humanoid_pose.robot.balance_report` and the actuator
driving and statics in :mod:`humanoid_pose.robot.servos` (both re-exported here). This
module stays one concept, the verdict of a simulated motion, at about 700 lines
(over CONTRIBUTING.md's 300-line guide): the
observer that judges every phase as it runs (height, tilt, stance foot, slip, contacts,
limits) and the repair loop need the plan, the reference and the trajectory together.

Definitions (the constants below): "torso height" is the height of the neck
keypoint (mid-shoulder) [m]; the *reference* torso height and direction at time
t are those of the plan's keyframes around t; "tilt" is the angle between the
torso axis (mid-hip to neck) and the nearest planned torso direction of the
running phase [rad], so a pose that leans by design (a squat) does not count as
tilted. Upright = torso height >= 85 % of the lower of the phase's two keyframe
heights and tilt <= 20 deg, at every instant of every phase.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from humanoid_pose._deprecated import moved_names
from humanoid_pose._json import jsonable as _jsonable
from humanoid_pose.lifting import pa_mpjpe, procrustes_align
from humanoid_pose.robot.balance_report import (
    CONTACT_KEPT,
    MAX_CONTACT_SLIP,
    BalanceReport,
    Trajectory,
)
from humanoid_pose.robot.controller import CONTROL_HZ, BalanceController
from humanoid_pose.robot.floor import (
    FloorContacts,
    contact_point,
    contacts_of,
    is_floor_support,
    part_geoms,
    point_world,
)
from humanoid_pose.robot.floor_motion import plan_floor_motion
from humanoid_pose.robot.humanoid import MODEL_NAMES, Humanoid
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.robot.motion import MotionPlan, plan_motion, slerp, smoothstep
from humanoid_pose.robot.pose_repair import MAX_REPAIR_DISTANCE, less_lean, repair_steps
from humanoid_pose.robot.retarget import IKResult, solve_ik
from humanoid_pose.robot.servos import ServoDriver, actuator_strength, static_torques
from humanoid_pose.robot.support import convex_hull_xy, signed_margin
from humanoid_pose.skeleton import KEYPOINT_INDEX

__all__ = [
    "TargetSchedule",
    "simulate",
    "simulate_motion",
    "check_balance",
    "humanoid_for",
    "UPRIGHT_HEIGHT_RATIO",
    "MAX_TILT",
    "JOINT_LIMIT_TOL",
    "judge_floor_hold",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "VERDICTS": "humanoid_pose.robot.balance_report",
    },
)


UPRIGHT_HEIGHT_RATIO = 0.85  # Torso height must stay above this share of its start.
MAX_TILT = np.deg2rad(20.0)  # Largest torso tilt from its start that counts as upright [rad].
JOINT_LIMIT_TOL = np.deg2rad(2.0)  # Soft-limit penetration tolerated before reporting [rad].
_MIN_STATIC_MARGIN = 0.01  # Below this CoM margin [m] a pose is repaired before simulating.
_REPAIRS = (  # (com_cost, com_margin_target [m], lean kept) per repair attempt.
    (50.0, 0.04, 1.0),
    (200.0, 0.06, 0.5),
)
_REPAIR_CONTROL_COM_COST = (120.0, 120.0, 4.0)  # The controller's CoM weights in a repair.
_STANCE_LIFT = 0.02  # A stance foot lifted by more has not stayed down [m].
_STANCE_TIP = np.deg2rad(10.0)  # A stance foot tipped by more has not stayed down [rad].
_REACHED_ERROR = 0.05  # Held pose within this mean keypoint distance of the IK pose [m].
_CONTACT_HEIGHT = 0.005  # Geometry this close to the floor counts as support [m].
_OBSERVE_EVERY = 5  # Balance metrics are taken every this many physics steps.
_FLOOR_FALL = 0.05  # A floor posture's torso this far below its planned height has fallen [m].
_ON_FLOOR = 0.01  # A part this close to the floor rests on it [m].

TargetSchedule = (
    Mapping[str, float]
    | Callable[[float], Mapping[str, float]]
    | Sequence[tuple[float, Mapping[str, float]]]
)
"""Joint targets [rad]: one mapping held throughout, a function of time [s], or
keyframes ``[(t0, targets0), (t1, targets1), ...]`` interpolated linearly."""


# ------------------------------------------------------------------ control
def _schedule_fn(targets: TargetSchedule, ctl: ServoDriver) -> Callable[[float], np.ndarray]:
    if isinstance(targets, Mapping):
        vec = ctl.vector(targets)
        return lambda t: vec
    if callable(targets):
        return lambda t: ctl.vector(targets(t))
    keys = list(targets)
    if not keys:
        raise ValueError("targets schedule is empty: give at least one (time, targets) pair.")
    times = np.array([float(t) for t, _ in keys])
    if np.any(np.diff(times) < 0):
        raise ValueError(f"targets schedule times must increase. Got {times.tolist()}.")
    vecs = np.array([ctl.vector(v) for _, v in keys])

    def fn(t: float) -> np.ndarray:
        if t <= times[0]:
            return vecs[0]
        if t >= times[-1]:
            return vecs[-1]
        k = int(np.searchsorted(times, t, side="right")) - 1
        w = (t - times[k]) / max(times[k + 1] - times[k], 1e-12)
        return (1 - w) * vecs[k] + w * vecs[k + 1]

    return fn


def _torque_fn(
    feedforward: npt.ArrayLike | Sequence[tuple[float, npt.ArrayLike]] | None, n: int
) -> Callable[[float], np.ndarray | None]:
    if feedforward is None:
        return lambda t: None
    if isinstance(feedforward, np.ndarray) or (
        len(feedforward) and np.isscalar(feedforward[0])  # type: ignore[index, arg-type]
    ):
        vec = np.asarray(feedforward, dtype=float)
        if vec.shape != (n,):
            raise ValueError(f"feedforward must have shape ({n},). Got {vec.shape}.")
        return lambda t: vec
    times = np.array([float(t) for t, _ in feedforward])  # type: ignore[misc, union-attr]
    vecs = np.array([np.asarray(v, dtype=float) for _, v in feedforward])  # type: ignore[misc]
    if vecs.ndim != 2 or vecs.shape[1] != n:
        raise ValueError(f"feedforward keyframes must hold ({n},) vectors. Got {vecs.shape}.")

    def fn(t: float) -> np.ndarray:
        k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1))
        if k >= len(times) - 1:
            return vecs[-1]
        w = (t - times[k]) / max(times[k + 1] - times[k], 1e-12)
        return (1 - w) * vecs[k] + w * vecs[k + 1]

    return fn


# ------------------------------------------------------------------ metrics
class _Probe:
    """Per-step measurements shared by simulate and check_balance."""

    def __init__(self, h: Humanoid) -> None:
        self.h = h
        self.neck = h.keypoint_site_ids[KEYPOINT_INDEX["neck"]]
        self.lhip = h.keypoint_site_ids[KEYPOINT_INDEX["left_hip"]]
        self.rhip = h.keypoint_site_ids[KEYPOINT_INDEX["right_hip"]]
        self.root = h.root_body_id
        sole = set()
        for f in h.feet:
            sole.update(int(g) for g in h.sole_geom_ids(f))
        self.sole = sole
        self.floor = h.floor_geom
        self.sole_ids = np.array(sorted(sole), dtype=int)
        self.other_ids = np.array([g for g in h.body_geom_ids() if g not in sole], dtype=int)

    def torso(self, data: mujoco.MjData) -> tuple[float, np.ndarray]:
        neck = data.site_xpos[self.neck]
        mid = 0.5 * (data.site_xpos[self.lhip] + data.site_xpos[self.rhip])
        axis = neck - mid
        return float(neck[2]), axis / max(np.linalg.norm(axis), 1e-12)

    def touches_floor(self, data: mujoco.MjData, geoms: set[int]) -> bool:
        """Whether any of ``geoms`` is in contact with the floor."""
        for c in data.contact[: data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 == self.floor and g2 in geoms) or (g2 == self.floor and g1 in geoms):
                return True
        return False

    def com_margin(self, data: mujoco.MjData) -> float:
        """CoM margin to the hull of the geometry touching the floor (within 5 mm)."""
        h = self.h
        pts = np.concatenate(
            [h.geom_points(data, self.sole_ids, sole=True), h.geom_points(data, self.other_ids)]
        )
        low = pts[pts[:, 2] < _CONTACT_HEIGHT, :2]
        if len(low) == 0:
            return float("nan")
        return signed_margin(data.subtree_com[self.root][:2], convex_hull_xy(low))


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip(a @ b, -1.0, 1.0)))


def _tilt(axis: np.ndarray, planned: Sequence[np.ndarray], on_floor: bool) -> float:
    """The torso's tilt from the nearest planned direction [rad]; on the floor, only its
    elevation counts (a body lying or on all fours may turn about the vertical)."""
    if not on_floor:
        return min(_angle(axis, a) for a in planned)
    up = float(np.arcsin(np.clip(axis[2], -1.0, 1.0)))
    return min(abs(up - float(np.arcsin(np.clip(a[2], -1.0, 1.0)))) for a in planned)


# --------------------------------------------------------------- simulation
def simulate(
    humanoid: Humanoid,
    start_qpos: npt.ArrayLike,
    targets: TargetSchedule,
    duration: float,
    *,
    sample_hz: float = 30.0,
    ctrl_noise: float = 0.0,
    seed: int = 0,
    feedforward: npt.ArrayLike | Sequence[tuple[float, npt.ArrayLike]] | None = None,
    _observer: Callable[[mujoco.MjData], None] | None = None,
) -> Trajectory:
    """Simulate the humanoid from ``start_qpos`` with actuators tracking ``targets``.

    Args:
        humanoid: The humanoid (its model must have a floor: ``scene=True``).
        start_qpos: (nq,) initial configuration, at rest.
        targets: Joint targets [rad] (see :data:`TargetSchedule`).
        duration: Simulated time [s].
        sample_hz: Recording rate [1/s] (30: one sample per video frame).
        ctrl_noise: Standard deviation of Gaussian noise added to the targets
            every step [rad]; 0 for none.
        seed: Seed of that noise: the same seed gives the same trajectory.
        feedforward: Joint torques added to the servos [N m]: a (J,) vector held
            throughout, or keyframes ``[(t, (J,) vector), ...]`` interpolated
            linearly; see :func:`static_torques` (gravity compensation, so a pose
            does not sag into its servos' error first).

    Returns:
        The :class:`Trajectory`, first sample at t = 0.

    Raises:
        ValueError: Bad arguments (shape, non-positive duration or rate).
    """
    h = humanoid
    m = h.model
    q0 = np.array(start_qpos, dtype=float)
    if q0.shape != (m.nq,) or not np.isfinite(q0).all():
        raise ValueError(f"start_qpos must be finite of shape ({m.nq},). Got {q0.shape}.")
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds. Got {duration!r}.")
    if not (np.isfinite(sample_hz) and sample_hz > 0):
        raise ValueError(f"sample_hz must be positive. Got {sample_hz!r}.")
    if h.floor_geom < 0:
        raise ValueError(
            f"Model {h.name!r} has no floor; load it with load_humanoid(..., scene=True)."
        )
    ctl = ServoDriver(h)
    target_at = _schedule_fn(targets, ctl)
    torque_at = _torque_fn(feedforward, len(h.joint_names))
    probe = _Probe(h)
    rng = np.random.default_rng(seed)

    data = mujoco.MjData(m)
    data.qpos[:] = q0
    data.qvel[:] = 0.0
    mujoco.mj_forward(m, data)
    _, axis0 = probe.torso(data)

    dt = m.opt.timestep
    n_steps = int(round(duration / dt))
    every = max(1, int(round(1.0 / (sample_hz * dt))))
    rec_t, rec_q, rec_h, rec_tilt, rec_m = [], [], [], [], []

    def record() -> None:
        height, axis = probe.torso(data)
        rec_t.append(data.time)
        rec_q.append(data.qpos.copy())
        rec_h.append(height)
        rec_tilt.append(_angle(axis, axis0))
        rec_m.append(probe.com_margin(data))

    record()
    if _observer is not None:
        _observer(data)
    for step in range(1, n_steps + 1):
        vec = target_at(data.time)
        if ctrl_noise > 0:
            vec = vec + rng.normal(0.0, ctrl_noise, vec.shape)
        ctl.apply(data, vec, torque_at(data.time))
        mujoco.mj_step(m, data)
        if _observer is not None and step % _OBSERVE_EVERY == 0:
            _observer(data)
        if step % every == 0:
            mujoco.mj_comPos(m, data)  # subtree_com after the step's positions.
            record()
    return Trajectory(
        time=np.array(rec_t),
        qpos=np.array(rec_q),
        torso_height=np.array(rec_h),
        tilt=np.array(rec_tilt),
        com_margin=np.array(rec_m),
        model_name=h.name,
        model_path=str(h.source_path),
    )


def humanoid_for(ik_result: IKResult) -> Humanoid:
    """The humanoid an IK result was solved for (built-in name, else its MJCF path)."""
    if ik_result.model_name in MODEL_NAMES:
        return load_humanoid(ik_result.model_name)
    return load_humanoid(ik_result.model_path)


# ------------------------------------------------------------------ balance
class _Reference:
    """The planned torso height and direction over time, from the plan's keyframes."""

    def __init__(self, h: Humanoid, plan: MotionPlan, probe: _Probe) -> None:
        self.plan = plan
        data = mujoco.MjData(h.model)
        keys = [plan.start_qpos] + [p.keyframe for p in plan.phases]
        self.height, self.axis = [], []
        for q in keys:
            data.qpos[:] = q
            mujoco.mj_kinematics(h.model, data)
            height, axis = probe.torso(data)
            self.height.append(height)
            self.axis.append(axis)
        # Halfway through a phase the planned joints are halfway between its keyframes
        # (on the floor): a crouch or a sit-down passes lower than either end.
        self.halfway = []
        a = h.root_qpos_adr
        for k, ph in enumerate(plan.phases):
            q = 0.5 * (keys[k] + keys[k + 1])
            q[a + 3 : a + 7] = slerp(keys[k][a + 3 : a + 7], keys[k + 1][a + 3 : a + 7], 0.5)
            q = h.place_on_floor(q, "seated" if ph.seated or ph.floor else "both")
            data.qpos[:] = q
            mujoco.mj_kinematics(h.model, data)
            self.halfway.append(probe.torso(data)[0])
        # A floor phase turns the torso through a large angle (folding forward onto the
        # hands, lying back): its directions along the whole way, so that a body ahead
        # of or behind the plan on that way is not counted as tilted.
        self.path: list[list[np.ndarray]] = []
        for k, ph in enumerate(plan.phases):
            axes = []
            if ph.floor or ph.contacts or ph.touchdown:
                for w in np.linspace(0.0, 1.0, 9):
                    q = (1 - w) * keys[k] + w * keys[k + 1]
                    q[a + 3 : a + 7] = slerp(keys[k][a + 3 : a + 7], keys[k + 1][a + 3 : a + 7], w)
                    data.qpos[:] = q
                    mujoco.mj_kinematics(h.model, data)
                    axes.append(probe.torso(data)[1])
            self.path.append(axes)

    def at(self, t: float) -> tuple[int, float, tuple[np.ndarray, ...]]:
        """(phase index, the lowest planned height [m], (start, interpolated, end) axes,
        and for a phase on the floor the planned axes along its whole way).

        The planned heights of a phase: at its two keyframes and halfway between.
        A seated phase may go as low as the seated pose itself: sitting down ends
        with the seat, not the keyframe's guess of it, on the floor."""
        k = self.plan.phase_index(t)
        ph = self.plan.phases[k]
        s = smoothstep((t - ph.start) / ph.duration) if np.isfinite(ph.duration) else 1.0
        a0, a1 = self.axis[k], self.axis[k + 1]
        mid = (1 - s) * a0 + s * a1
        mid /= max(np.linalg.norm(mid), 1e-12)
        low = min(self.height[k], self.height[k + 1], self.halfway[k])
        if ph.seated:
            low = min(low, self.height[-1])
        return k, low, (a0, mid, a1, *self.path[k])


def simulate_motion(
    humanoid: Humanoid,
    plan: MotionPlan,
    *,
    sample_hz: float = 30.0,
    com_cost: float | npt.ArrayLike | None = None,
    _observer: Callable[[mujoco.MjData, int], None] | None = None,
    _reference: _Reference | None = None,
) -> Trajectory:
    """Simulate a :class:`~humanoid_pose.robot.motion.MotionPlan` under the balance controller.

    Free root, gravity, the servos tracking the controller's commands with its
    feed-forward torques; nothing else acts on the body.

    Args:
        humanoid: The humanoid the plan was made for (with a floor).
        plan: The motion, from its start stance to the end of its hold.
        sample_hz: Recording rate [1/s] (30: one sample per video frame).
        com_cost: CoM task weights of the controller (x, y, z); default its own.

    Returns:
        The :class:`Trajectory` with its phases and reference torso heights.
    """
    h = humanoid
    m = h.model
    if h.floor_geom < 0:
        raise ValueError(
            f"Model {h.name!r} has no floor; load it with load_humanoid(..., scene=True)."
        )
    if not (np.isfinite(sample_hz) and sample_hz > 0):
        raise ValueError(f"sample_hz must be positive. Got {sample_hz!r}.")
    servo = ServoDriver(h)
    probe = _Probe(h)
    reference = _Reference(h, plan, probe) if _reference is None else _reference
    controller = BalanceController(
        h, plan, static_torques, com_cost=None if com_cost is None else np.asarray(com_cost)
    )
    data = mujoco.MjData(m)
    data.qpos[:] = plan.start_qpos
    data.qvel[:] = 0.0
    mujoco.mj_forward(m, data)
    controller.reset(data)

    dt = m.opt.timestep
    n_steps = int(round(plan.duration / dt))
    every = max(1, int(round(1.0 / (sample_hz * dt))))
    control_every = max(1, int(round(1.0 / (CONTROL_HZ * dt))))
    rec: dict[str, list] = {k: [] for k in ("t", "q", "h", "tilt", "m", "phase", "ref")}

    def record() -> None:
        k, height_ref, axes = reference.at(data.time)
        height, axis = probe.torso(data)
        rec["t"].append(data.time)
        rec["q"].append(data.qpos.copy())
        rec["h"].append(height)
        rec["tilt"].append(_tilt(axis, axes, plan.floor_contacts is not None))
        rec["m"].append(probe.com_margin(data))
        rec["phase"].append(k)
        rec["ref"].append(height_ref)

    record()
    if _observer is not None:
        _observer(data, 0)
    for step in range(n_steps):
        if step % control_every == 0:
            target, tau = controller(data)
        servo.apply(data, target, tau)
        mujoco.mj_step(m, data)
        if _observer is not None and (step + 1) % _OBSERVE_EVERY == 0:
            _observer(data, step + 1)
        if (step + 1) % every == 0:
            mujoco.mj_comPos(m, data)  # subtree_com after the step's positions.
            record()
    return Trajectory(
        time=np.array(rec["t"]),
        qpos=np.array(rec["q"]),
        torso_height=np.array(rec["h"]),
        tilt=np.array(rec["tilt"]),
        com_margin=np.array(rec["m"]),
        model_name=h.name,
        model_path=str(h.source_path),
        phase=np.array(rec["phase"], dtype=int),
        phase_names=tuple(p.name for p in plan.phases),
        phase_starts=np.array([p.start for p in plan.phases]),
        reference_height=np.array(rec["ref"]),
    )


def _run_balance(
    h: Humanoid,
    ik: IKResult,
    duration: float,
    limit_tol: float,
    sample_hz: float,
    com_cost: np.ndarray | None = None,
    lead: str | None = None,
    longest_step: bool = False,
) -> tuple[dict[str, Any], Trajectory, str | None]:
    """One run from standing: the report's fields, the trajectory, and the foot the
    plan stepped out with (None: no step)."""
    if is_floor_support(ik.support_mode):
        plan = plan_floor_motion(h, ik, hold=duration)
    else:
        plan = plan_motion(h, ik, hold=duration, lead=lead, longest_step=longest_step)
    probe = _Probe(h)
    reference = _Reference(h, plan, probe)
    m = h.model
    lo, hi = h.joint_ranges.T
    limit_excess = np.zeros(len(h.joint_names))
    non_foot: dict[str, float] = {}
    feet_body = {f: m.body(h.feet[f].body).id for f in ("left", "right")}
    hold_feet = plan.phases[-1].planted
    state: dict[str, Any] = {
        "fell_at": None,
        "fell_phase": None,
        "hold_start": None,
        "slip": dict.fromkeys(hold_feet, 0.0),
        "stance_down": plan.stance is not None,
        "landed": False,
        "stance_slip": 0.0,
        "min_ratio": np.inf,
        "min_height": np.inf,
        "max_tilt": 0.0,
        "margins": [],
    }
    rest = mujoco.MjData(m)
    rest.qpos[:] = plan.start_qpos
    mujoco.mj_kinematics(m, rest)
    # Single support starts with the first phase that has only the stance foot down.
    first_single = next(
        (k for k, p in enumerate(plan.phases) if len(p.planted) == 1), len(plan.phases)
    )
    swing_sole = (
        set(int(g) for g in h.sole_geom_ids(_other_foot(plan.stance))) if plan.stance else set()
    )

    floor = None
    if plan.floor_contacts is not None:
        points = plan.phases[-1].contact_points
        floor = _FloorObserver(h, plan.floor_contacts, points, hold=len(plan.phases) - 1)

    def observe(data: mujoco.MjData, step: int) -> None:
        k, height_ref, axes = reference.at(data.time)
        height, axis = probe.torso(data)
        tilt = _tilt(axis, axes, floor is not None)
        state["min_ratio"] = min(state["min_ratio"], height / height_ref)
        state["min_height"] = min(state["min_height"], height)
        state["max_tilt"] = max(state["max_tilt"], tilt)
        low = UPRIGHT_HEIGHT_RATIO * height_ref
        if floor is not None:  # A body lying low: 15 % of its height is a few cm.
            low = min(low, height_ref - _FLOOR_FALL)
            floor.observe(data, k)
        fallen = height < low or tilt > MAX_TILT
        if fallen and state["fell_at"] is None:
            state["fell_at"] = float(data.time)
            state["fell_phase"] = plan.phases[k].name
        q = data.qpos[h.qpos_adr]
        np.maximum(limit_excess, np.maximum(lo - q, q - hi), out=limit_excess)
        up = state["fell_at"] is None
        if plan.stance is not None and up:
            b = feet_body[plan.stance]
            moved = np.linalg.norm(data.xpos[b][:2] - rest.xpos[b][:2])
            rot = data.xmat[b].reshape(3, 3) @ rest.xmat[b].reshape(3, 3).T
            tipped = np.arccos(np.clip(rot[2, 2], -1.0, 1.0))
            lifted = data.xpos[b][2] - rest.xpos[b][2]
            if k >= first_single and not state["landed"]:
                state["landed"] = probe.touches_floor(data, swing_sole)
            # Once the other foot has landed a stance heel may roll off the floor, as
            # a walker's back foot does.
            single = k >= first_single and not state["landed"]
            if single and (tipped > _STANCE_TIP or lifted > _STANCE_LIFT):
                state["stance_down"] = False
            state["stance_slip"] = max(state["stance_slip"], float(moved))
        if k == len(plan.phases) - 1:
            if state["hold_start"] is None:  # Where the feet are as the hold begins.
                state["hold_start"] = {f: data.xpos[feet_body[f]][:2].copy() for f in hold_feet}
            if up:
                for f in hold_feet:
                    slip = float(
                        np.linalg.norm(data.xpos[feet_body[f]][:2] - state["hold_start"][f])
                    )
                    state["slip"][f] = max(state["slip"][f], slip)
                if step % (_OBSERVE_EVERY * 5) == 0:
                    mujoco.mj_comPos(m, data)
                    state["margins"].append(probe.com_margin(data))
        for c in data.contact[: data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if probe.floor not in (g1, g2) or c.dist > 1e-3:
                continue
            other = g2 if g1 == probe.floor else g1
            if other in probe.sole:
                continue
            name = m.geom(other).name or f"geom{other}"
            non_foot.setdefault(name, float(data.time))

    traj = simulate_motion(
        h, plan, sample_hz=sample_hz, com_cost=com_cost, _observer=observe, _reference=reference
    )
    strength = actuator_strength(h)
    overloaded: dict[str, list[float]] = {}
    for key in (plan.start_qpos, plan.phases[-1].keyframe):
        feet = plan.phases[-1].planted if key is not plan.start_qpos else ("left", "right")
        need = np.abs(static_torques(h, key, feet)) if feet else np.zeros(len(strength))
        for j in np.flatnonzero(need > strength):
            name = h.joint_names[j]
            worst = max(float(need[j]), overloaded.get(name, [0.0])[0])
            overloaded[name] = [worst, float(strength[j])]
    hold = traj.phase == len(plan.phases) - 1
    root = traj.qpos[hold, h.root_qpos_adr : h.root_qpos_adr + 2]
    drift = np.linalg.norm(root - root[0], axis=1) if len(root) else np.zeros(1)
    violations = {n: float(e) for n, e in zip(h.joint_names, limit_excess) if e > limit_tol}
    margins = np.array([v for v in state["margins"] if np.isfinite(v)])
    held = h.keypoint_positions(traj.qpos[-1])
    planned = h.keypoint_positions(plan.phases[-1].keyframe)
    aligned = procrustes_align(held, planned, scale=False)  # Rotation and shift only.
    pose_error = float(np.linalg.norm(aligned - planned, axis=1).mean())
    verdict, verdict_at, verdict_phase = _verdict(
        state, floor, violations, pose_error, hold_start=plan.phases[-1].start
    )
    result = {
        "verdict": verdict,
        "verdict_at": verdict_at,
        "verdict_phase": verdict_phase,
        "floor": None if floor is None else floor.summary(),
        "upright": state["fell_at"] is None,
        "fell_at": state["fell_at"],
        "fell_phase": state["fell_phase"],
        "phases": tuple(plan.timeline()),
        "duration": float(traj.time[-1]),
        "hold_duration": float(duration),
        "reached": bool(pose_error < _REACHED_ERROR and state["fell_at"] is None),
        "pose_error": pose_error,
        "root_drift": float(drift[-1]),
        "max_root_drift": float(drift.max()),
        "min_torso_height": float(state["min_height"]),
        "min_height_ratio": float(state["min_ratio"]),
        "max_tilt": float(state["max_tilt"]),
        "com_margin_min": float(margins.min()) if len(margins) else float("nan"),
        "foot_slip": dict(state["slip"]),
        "stance_foot_down": None if plan.stance is None else bool(state["stance_down"]),
        "stance_foot_slip": None if plan.stance is None else float(state["stance_slip"]),
        "non_foot_contacts": non_foot,
        "actuators_too_weak": overloaded,
        "joint_limit_violations": violations,
    }
    stepped = "step" in [p.name for p in plan.phases]
    return result, traj, _other_foot(plan.stance) if stepped else None


class _FloorObserver:
    """What a floor posture's hold rests on: which parts touch the floor, how far the
    planned ones move, and the first part touching that its support does not name."""

    def __init__(
        self,
        h: Humanoid,
        contacts: FloorContacts,
        points: Mapping[str, tuple[int, np.ndarray]],
        hold: int | None = None,
    ) -> None:
        self.h = h
        self.hold = hold  # The phase index the judgement is made in (None: every sample).
        self.required = tuple(contacts.required)
        self.planned = contacts.planned
        self.geoms = part_geoms(h)
        self.points = dict(points)
        self.samples = 0
        self.touching = dict.fromkeys(self.required, 0)
        self.unplanned: dict[str, float] = {}
        self.off_at: dict[str, float] = {}  # Planned part -> first time it was off the floor.
        self.start: dict[str, np.ndarray] = {}
        self.slip = dict.fromkeys(self.required, 0.0)

    def observe(self, data: mujoco.MjData, k: int | None = None) -> None:
        if self.hold is not None and k != self.hold:
            return
        # On the floor: within a centimetre of it (a contact that flickers on and off
        # at a millimetre is still a part resting there).
        down = {
            p for p, g in self.geoms.items() if self.h.geom_points(data, g)[:, 2].min() < _ON_FLOOR
        }
        self.samples += 1
        for part in self.required:
            self.touching[part] += part in down
            if part not in down:
                self.off_at.setdefault(part, float(data.time))
        for part in sorted(down - self.planned):
            self.unplanned.setdefault(part, float(data.time))
        for part in self.required:
            body, local = self.points[part]
            p = point_world(data, body, local)
            if part not in self.start:
                self.start[part] = p.copy()
            moved = float(np.linalg.norm(p[:2] - self.start[part][:2]))
            self.slip[part] = max(self.slip[part], moved)

    def summary(self) -> dict[str, Any]:
        n = max(self.samples, 1)
        return {
            "required": list(self.required),
            "allowed": sorted(self.planned - set(self.required)),
            "touching_share": {p: self.touching[p] / n for p in self.required},
            "slip": dict(self.slip),
            "unplanned_contacts": dict(self.unplanned),
            "max_slip": max(self.slip.values(), default=0.0),
        }


def judge_floor_hold(
    humanoid: Humanoid,
    trajectory: Trajectory,
    support: str,
    *,
    start: float = 0.0,
    limit_tol: float = JOINT_LIMIT_TOL,
) -> tuple[str, dict[str, Any]]:
    """The floor verdict of a recorded hold: what rested on the floor from ``start``.

    The same judgement :func:`check_balance` makes of a floor posture's hold, on any
    trajectory (one from :func:`simulate` held in the pose, for instance): the parts
    ``support`` names must touch the floor (within 1 cm) for 95 % of the samples, and
    move less than 2 cm; no other part may touch it; no joint may leave its range.

    Args:
        humanoid: The humanoid the trajectory is of.
        trajectory: The recorded motion.
        support: A floor support (:data:`~humanoid_pose.robot.humanoid.FLOOR_SUPPORTS`).
        start: Time the hold starts [s]; earlier samples are not judged.
        limit_tol: Joint-limit excursion tolerated [rad].

    Returns:
        ``(verdict, summary)``: "held", "collapsed" or "not held", and the same
        ``floor`` summary a :class:`BalanceReport` carries.

    Raises:
        ValueError: ``support`` is not a floor support, or nothing is at or after ``start``.
    """
    if not is_floor_support(support):
        raise ValueError(f"support must be a floor support. Got {support!r}.")
    h = humanoid
    keep = np.flatnonzero(np.asarray(trajectory.time) >= start)
    if not len(keep):
        raise ValueError(f"The trajectory has no sample at or after {start} s.")
    contacts = contacts_of(h, support)
    q0 = np.asarray(trajectory.qpos[keep[0]])
    points = {p: contact_point(h, q0, p) for p in contacts.required}
    observer = _FloorObserver(h, contacts, points)
    data = mujoco.MjData(h.model)
    lo, hi = h.joint_ranges.T
    excess = np.zeros(len(h.joint_names))
    for i in keep:
        data.qpos[:] = trajectory.qpos[i]
        data.time = float(trajectory.time[i])
        mujoco.mj_kinematics(h.model, data)
        observer.observe(data)
        q = data.qpos[h.qpos_adr]
        np.maximum(excess, np.maximum(lo - q, q - hi), out=excess)
    violations = {n: float(e) for n, e in zip(h.joint_names, excess) if e > limit_tol}
    state = {"fell_at": None, "fell_phase": None}
    verdict, _, _ = _verdict(state, observer, violations, 0.0, hold_start=float(start))
    return verdict, observer.summary()


def _verdict(
    state: Mapping[str, Any],
    floor: _FloorObserver | None,
    violations: Mapping[str, float],
    pose_error: float,
    hold_start: float,
) -> tuple[str, float | None, str | None]:
    """``(verdict, when [s], phase)`` of a run (:data:`VERDICTS`); the time and phase
    of what failed, None when nothing did."""
    if state["fell_at"] is not None:
        return "fell", state["fell_at"], state["fell_phase"]
    if floor is None:
        return "upright", None, None
    lost = [p for p in floor.required if floor.touching[p] < CONTACT_KEPT * max(floor.samples, 1)]
    if floor.unplanned or lost:
        # When the first unplanned part touched, or a lost one first left the floor.
        times = [*floor.unplanned.values(), *(floor.off_at.get(p, hold_start) for p in lost)]
        return "collapsed", float(min(times)), "hold"
    slipped = max(floor.slip.values(), default=0.0) >= MAX_CONTACT_SLIP
    if slipped or violations or pose_error >= _REACHED_ERROR:
        return "not held", None, "hold"
    return "held", None, None


def _repair_words(attempt: Mapping[str, Any]) -> str:
    """What the kept repair attempt changed, in words."""
    if "motion_change" in attempt:
        return f"motion changed: {attempt['motion_change']}"
    motion = f", moving in by {attempt['motion']}" if "motion" in attempt else ""
    if "posture_change" in attempt:
        return f"posture changed: {attempt['posture_change']}{motion}"
    return (
        f"CoM task cost {attempt['com_cost']}, margin target "
        f"{attempt['com_margin_target']} m, torso lean kept {attempt['lean_kept']:.0%}" + motion
    )


def _other_foot(foot: str) -> str:
    return "right" if foot == "left" else "left"


def _static_margin(h: Humanoid, ik: IKResult) -> float:
    if not ik.support:
        return float(ik.com_margin)
    return signed_margin(h.com(ik.qpos)[:2], h.support_polygon(ik.qpos, ik.support))


def _outcome(h: Humanoid, ik: IKResult, res: Mapping[str, Any]) -> dict[str, Any]:
    """A repair attempt's result, as the report lists it."""
    return {
        "com_margin": float(_static_margin(h, ik)),
        "upright": bool(res["upright"]),
        "fell_at": res["fell_at"],
        "fell_phase": res["fell_phase"],
        "max_direction_error": float(ik.max_direction_error),
    }


def _posture_repair(
    h: Humanoid,
    ik_result: IKResult,
    duration: float,
    limit_tol: float,
    sample_hz: float,
    attempts: list[dict[str, Any]],
) -> tuple[dict[str, Any], Trajectory, IKResult] | None:
    """The first posture change (:func:`~humanoid_pose.robot.pose_repair.repair_steps`)
    within :data:`~humanoid_pose.robot.pose_repair.MAX_REPAIR_DISTANCE` of the lifted
    pose that holds, run from standing; None when none does. Each try is appended
    to ``attempts``."""
    lifted = np.asarray(ik_result.target_keypoints)
    for step in repair_steps():
        targets = step.apply(lifted)
        distance = float(pa_mpjpe(targets, lifted))
        if distance > MAX_REPAIR_DISTANCE:
            break  # The steps only grow: every later one is farther still.
        # The IK and the controller as for the lifted pose: the posture is what
        # changes. (On the development set's warrior II the feet 50 % nearer
        # their hips held so and fell with the CoM-weight repair's stronger CoM
        # tasks; held, that pose is 87 mm from the lifted one, past the bound.)
        fixed = solve_ik(targets, h, support=ik_result.support_mode)
        # What the humanoid would hold, against the lifted pose: the bound is on it.
        held = float(pa_mpjpe(np.asarray(fixed.keypoints), lifted))
        attempt: dict[str, Any] = {
            "posture_change": step.describe(),
            "kept": {"stance": step.stance, "knees": step.knees, "lean": step.lean,
                     "arms": step.arms},
            "target_pa_mpjpe": distance,
            "pa_mpjpe": held,
        }  # fmt: skip
        if held > MAX_REPAIR_DISTANCE:
            attempt["skipped"] = "the IK pose is farther than the bound from the lifted one"
            attempts.append(attempt)
            continue
        found = _first_motion_that_holds(
            h, fixed, (duration, limit_tol, sample_hz), attempts, attempt
        )
        if found is not None:
            return (*found, fixed)
    return None


def _motions(lead: str | None) -> list[tuple[str | None, bool]]:
    """``(lead, longest_step)`` of the motions a repair tries, the plan's own first:
    for a wide stance (``lead`` the foot its plan steps out with) also the longest
    step, then the longest step with the other leg leading."""
    if lead is None:
        return [(None, False)]
    return [(None, False), (lead, True), (_other_foot(lead), True)]


def _motion_words(lead: str | None, foot: str | None) -> str:
    if foot == lead:
        return "the longest quasi-static step before the landing"
    return f"the longest step, the {foot} foot stepping out, not the {lead}"


def _first_motion_that_holds(
    h: Humanoid,
    ik: IKResult,
    run: tuple[float, float, float],
    attempts: list[dict[str, Any]],
    describe: dict[str, Any],
    com_cost: Sequence[float] | None = None,
    *,
    planned: tuple[dict[str, Any], Trajectory, str | None] | None = None,
    motion_key: str = "motion",
) -> tuple[dict[str, Any], Trajectory] | None:
    """``ik`` run from standing by each of :func:`_motions` until one stays upright
    (its result and trajectory) or none does (None); each try appended to
    ``attempts`` as ``describe`` with its outcome (and, past the first, its motion
    under ``motion_key``). ``planned``: the plan's own motion, already run (neither
    run again nor listed)."""
    cost = None if com_cost is None else np.asarray(com_cost, dtype=float)
    if planned is None:
        res, tr, lead = _run_balance(h, ik, *run, com_cost=cost)
        attempts.append({**describe, **_outcome(h, ik, res)})
        if res["upright"]:
            return res, tr
    else:
        lead = planned[2]
    for foot, longest in _motions(lead)[1:]:
        res, tr, _ = _run_balance(h, ik, *run, com_cost=cost, lead=foot, longest_step=longest)
        attempts.append(
            {**describe, motion_key: _motion_words(lead, foot), "lead": foot,
             "longest_step": longest, **_outcome(h, ik, res)}
        )  # fmt: skip
        if res["upright"]:
            return res, tr
    return None


def check_balance(
    ik_result: IKResult,
    humanoid: Humanoid | None = None,
    *,
    duration: float = 5.0,
    repair: bool = True,
    limit_tol: float = JOINT_LIMIT_TOL,
    sample_hz: float = 30.0,
) -> BalanceReport:
    """From the neutral stance into the IK pose and held, in one physics run.

    Args:
        ik_result: From :func:`~humanoid_pose.robot.retarget.solve_ik`.
        humanoid: The humanoid (default: the one the IK was solved for).
        duration: How long the pose is held after the motion into it [s].
        repair: When the humanoid falls (or the pose is not statically stable
            and falls), first change the motion into a wide stance, the pose
            as lifted (the longest step the leg reaches before the landing,
            then also the other leg leading); then re-solve the IK with a
            stronger CoM task (then also a smaller torso lean), each re-run
            from standing with a stronger CoM task in the controller; then
            with the posture changed in order of preference (stance width,
            knee bend, torso lean, arm placement:
            :func:`~humanoid_pose.robot.pose_repair.repair_steps`), each re-run with
            the usual IK and controller. A re-solved pose more than 80 mm
            PA-MPJPE from the lifted one is not tried. Each re-solved pose of a wide stance
            is tried with the plan's motion, then the two changed ones. The
            first version that stays upright is kept and the report says
            what changed; "fell" means none did.
        limit_tol: Joint-limit excursion tolerated before it is reported [rad].
        sample_hz: Recording rate of the trajectory [1/s].

    A pose on the floor (support on hands and feet, knees or the back) moves there by
    :func:`~humanoid_pose.robot.floor_motion.plan_floor_motion` and is judged on its
    contacts (``verdict`` held / fell / collapsed / not held, ``floor``); it gets no
    repair.

    Returns:
        The :class:`BalanceReport` (``to_dict()`` gives JSON); its ``trajectory``
        is the motion the verdict describes.

    Raises:
        ValueError: A non-positive or non-finite ``duration``.
    """
    h = humanoid_for(ik_result) if humanoid is None else humanoid
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds. Got {duration!r}.")
    margin0 = _static_margin(h, ik_result)
    stable = bool(margin0 >= _MIN_STATIC_MARGIN) or not ik_result.support
    planned = _run_balance(h, ik_result, duration, limit_tol, sample_hz)
    result, traj, _ = planned
    chosen, chosen_traj, chosen_ik, chosen_margin = result, traj, ik_result, margin0
    attempts: list[dict[str, Any]] = []
    needs_repair = repair and bool(ik_result.support) and not result["upright"]
    motion_changed = False
    if needs_repair:
        # First the motion, not the pose: into a wide stance by the longest step the
        # leg reaches before the landing, then also with the other leg leading (which
        # one a landing catches best is not known before the run).
        found = _first_motion_that_holds(
            h, ik_result, (duration, limit_tol, sample_hz), attempts, {},
            planned=planned, motion_key="motion_change",
        )  # fmt: skip
        if found is not None:
            (chosen, chosen_traj), motion_changed = found, True
    # Against the lifted pose, as retargeted onto this robot (its IK targets).
    lifted = np.asarray(ik_result.target_keypoints)
    if needs_repair and not motion_changed:
        for com_cost, margin_target, keep in _REPAIRS:
            targets = less_lean(ik_result.target_keypoints, keep)
            fixed = solve_ik(
                targets,
                h,
                support=ik_result.support_mode,
                com_cost=com_cost,
                com_margin_target=margin_target,
            )
            describe = {
                "com_cost": com_cost,
                "com_margin_target": margin_target,
                "lean_kept": keep,
                "controller_com_cost": list(_REPAIR_CONTROL_COM_COST),
            }
            # The bound of every repair: a stronger CoM task may move the feet too (on
            # the development set's warrior II one held 270 mm from the lifted pose).
            held = float(pa_mpjpe(np.asarray(fixed.keypoints), lifted))
            if held > MAX_REPAIR_DISTANCE:
                attempts.append(
                    {**describe, "pa_mpjpe": held,
                     "skipped": "the IK pose is farther than the bound from the lifted one"}
                )  # fmt: skip
                continue
            found = _first_motion_that_holds(
                h,
                fixed,
                (duration, limit_tol, sample_hz),
                attempts,
                {**describe, "pa_mpjpe": held},
                com_cost=_REPAIR_CONTROL_COM_COST,
            )
            if found is not None:
                chosen, chosen_traj = found
                chosen_ik = fixed
                chosen_margin = _static_margin(h, fixed)
                break
        else:
            found = _posture_repair(h, ik_result, duration, limit_tol, sample_hz, attempts)
            if found is not None:
                chosen, chosen_traj, chosen_ik = found
                chosen_margin = _static_margin(h, chosen_ik)
    repaired = chosen_ik is not ik_result or motion_changed
    repair_info: dict[str, Any] = {"attempted": needs_repair, "attempts": attempts}
    if needs_repair:
        repair_info["reason"] = (
            f"fell at {result['fell_at']:.2f} s in phase {result['fell_phase']!r}"
            + ("" if stable else " (statically unstable)")
        )
    if repaired:
        changes = {
            n: float(np.rad2deg(chosen_ik.joint_targets[n] - ik_result.joint_targets[n]))
            for n in h.joint_names
            if abs(chosen_ik.joint_targets[n] - ik_result.joint_targets[n]) > np.deg2rad(1.0)
        }
        pa = float(pa_mpjpe(np.asarray(chosen_ik.keypoints), lifted))
        pa_before = float(pa_mpjpe(np.asarray(ik_result.keypoints), lifted))
        repair_info.update(
            {
                "joint_changes_deg": changes,
                "pa_mpjpe": pa,
                "pa_mpjpe_unrepaired": pa_before,
                "com_margin_before": float(margin0),
                "com_margin_after": float(chosen_margin),
                "description": (
                    _repair_words(attempts[-1]) + f"; {len(changes)} joints changed by > 1 deg; "
                    f"the repaired pose is {pa * 1000:.0f} mm PA-MPJPE from the lifted one "
                    f"(the unrepaired IK pose {pa_before * 1000:.0f} mm)."
                ),
            }
        )
    elif needs_repair:
        repair_info["description"] = (
            "No repair attempt stayed upright (no pose within "
            f"{MAX_REPAIR_DISTANCE * 1000:.0f} mm PA-MPJPE of the lifted one held); "
            "the original is reported."
        )
    original = None
    if needs_repair:
        original = {k: _jsonable(v) for k, v in result.items()}
        original["com_margin_start"] = float(margin0)
    return BalanceReport(
        **chosen,
        com_margin_start=float(chosen_margin),
        limit_tol=float(limit_tol),
        statically_stable=stable,
        repaired=repaired,
        repair=repair_info,
        ik=chosen_ik,
        trajectory=chosen_traj,
        original=original,
    )
