"""Physics check: does the humanoid hold the IK pose on its own feet?

:func:`check_balance` places the humanoid at the IK pose with its support feet
resting on the floor (free root: no weld, no mocap body, no fixed base; gravity
on), lets the actuators track the joint targets and simulates. It reports
whether the body stays upright, when it fell, root drift, the CoM margin over
time, foot slip, non-foot contacts with the floor and joint-limit violations. A
pose that is not statically stable, or falls, gets a balance repair (the IK
re-solved with a stronger CoM task and a wider margin, then with the lean
reduced), and the report says what changed.

:func:`simulate` is the reusable loop; :func:`simulate_transition` moves the
humanoid from its neutral stance into a pose (interpolated targets, in physics)
and holds it, for the video.

Definitions (the constants below): "torso height" is the height of the neck
keypoint (mid-shoulder) [m]; "tilt" is the angle between the torso axis (mid-hip
to neck) and its direction at the start of the simulation [rad], so a pose that
leans by design (a squat) starts at 0; upright = torso height >= 85 % of its
start and tilt <= 20 deg throughout.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.optimize import nnls
from scipy.spatial import ConvexHull, QhullError

from humanoid_pose._json import finite_or_none as _finite_or_none
from humanoid_pose._json import jsonable as _jsonable
from humanoid_pose.model import MODEL_NAMES, Humanoid, load_humanoid
from humanoid_pose.retarget import IKResult, signed_margin, solve_ik
from humanoid_pose.skeleton import KEYPOINT_INDEX, KEYPOINTS, mid_hip

__all__ = [
    "Trajectory",
    "BalanceReport",
    "TargetSchedule",
    "simulate",
    "simulate_transition",
    "check_balance",
    "humanoid_for",
    "UPRIGHT_HEIGHT_RATIO",
    "MAX_TILT",
    "JOINT_LIMIT_TOL",
]

_LOG = logging.getLogger(__name__)

UPRIGHT_HEIGHT_RATIO = 0.85  # Torso height must stay above this share of its start.
MAX_TILT = np.deg2rad(20.0)  # Largest torso tilt from its start that counts as upright [rad].
JOINT_LIMIT_TOL = np.deg2rad(2.0)  # Soft-limit penetration tolerated before reporting [rad].
_MIN_STATIC_MARGIN = 0.01  # Below this CoM margin [m] a pose is repaired before simulating.
_REPAIRS = (  # (com_cost, com_margin_target [m], lean kept) per repair attempt.
    (50.0, 0.04, 1.0),
    (200.0, 0.06, 0.5),
)
_CONTACT_HEIGHT = 0.005  # Geometry this close to the floor counts as support [m].
_OBSERVE_EVERY = 5  # Balance metrics are taken every this many physics steps.
_PD_KP_PER_KG = 60.0  # Software PD for motor-driven models: kp = this x subtree mass [N m/rad/kg].
_PD_DAMPING_RATIO = 0.1  # kd = this x kp [s].

TargetSchedule = (
    Mapping[str, float]
    | Callable[[float], Mapping[str, float]]
    | Sequence[tuple[float, Mapping[str, float]]]
)
"""Joint targets [rad]: one mapping held throughout, a function of time [s], or
keyframes ``[(t0, targets0), (t1, targets1), ...]`` interpolated linearly."""


@dataclass(frozen=True)
class Trajectory:
    """A simulated motion, sampled at a fixed rate.

    Attributes:
        time: (T,) [s].
        qpos: (T, nq).
        torso_height: (T,) neck keypoint height [m].
        tilt: (T,) torso axis angle from its direction at t = 0 [rad].
        com_margin: (T,) signed CoM distance to the edge of the floor contact
            polygon, positive inside [m]; NaN while nothing touches the floor.
        model_name: The humanoid's name.
        model_path: Its MJCF path.
    """

    time: np.ndarray
    qpos: np.ndarray
    torso_height: np.ndarray
    tilt: np.ndarray
    com_margin: np.ndarray
    model_name: str = ""
    model_path: str = ""

    def __post_init__(self) -> None:
        n = np.asarray(self.time).shape
        if len(n) != 1:
            raise ValueError(f"time must have shape (T,). Got {n}.")
        for name in ("time", "qpos", "torso_height", "tilt", "com_margin"):
            arr = np.asarray(getattr(self, name), dtype=float)
            want = (n[0],) if name != "qpos" else (n[0], arr.shape[-1] if arr.ndim == 2 else -1)
            if (
                arr.shape[0] != n[0]
                or (name == "qpos" and arr.ndim != 2)
                or (name != "qpos" and arr.ndim != 1)
            ):
                raise ValueError(f"{name} must have shape {want}. Got {arr.shape}.")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.time)

    @property
    def fps(self) -> float:
        """Sampling rate [1/s]."""
        return float(1.0 / np.median(np.diff(self.time))) if len(self.time) > 1 else 0.0


@dataclass(frozen=True)
class BalanceReport:
    """What happened when the humanoid held a pose in physics.

    Attributes:
        upright: Torso height stayed >= 85 % of its start and tilt <= 20 deg.
        fell_at: First time [s] the body was no longer upright, or None.
        duration: Simulated time [s].
        root_drift: Horizontal distance of the root from start to end [m].
        max_root_drift: Largest horizontal root distance from its start [m].
        min_height_ratio: Smallest torso height over its start.
        max_tilt: Largest tilt [rad].
        com_margin_start: Static CoM margin of the pose that was simulated [m].
        com_margin_min: Smallest CoM margin while upright [m] (NaN if never in contact).
        foot_slip: Support foot -> largest horizontal displacement while upright [m].
        non_foot_contacts: Geom name -> first time [s] it touched the floor.
        joint_limit_violations: Joint -> largest excursion beyond its range [rad],
            for excursions over ``limit_tol``.
        limit_tol: The tolerance used [rad].
        statically_stable: The pose's CoM was inside its support polygon by at
            least 1 cm before any repair.
        repaired: A balance repair was applied (see ``repair``).
        repair: What the repair changed: attempts, joint changes [deg], CoM margins.
        ik: The IK result that was simulated (the repaired one when repaired).
        trajectory: The simulated motion.
        original: Summary of the unrepaired run when a repair was tried.
    """

    upright: bool
    fell_at: float | None
    duration: float
    root_drift: float
    max_root_drift: float
    min_height_ratio: float
    max_tilt: float
    com_margin_start: float
    com_margin_min: float
    foot_slip: Mapping[str, float]
    non_foot_contacts: Mapping[str, float]
    joint_limit_violations: Mapping[str, float]
    limit_tol: float
    statically_stable: bool
    repaired: bool
    repair: Mapping[str, Any]
    ik: IKResult
    trajectory: Trajectory
    original: Mapping[str, Any] | None = None

    def summary(self) -> dict[str, Any]:
        """The scalar findings as plain Python values."""
        return {
            "upright": bool(self.upright),
            "fell_at": None if self.fell_at is None else float(self.fell_at),
            "duration": float(self.duration),
            "root_drift": float(self.root_drift),
            "max_root_drift": float(self.max_root_drift),
            "min_height_ratio": float(self.min_height_ratio),
            "max_tilt": float(self.max_tilt),
            "com_margin_start": float(self.com_margin_start),
            "com_margin_min": _finite_or_none(self.com_margin_min),
            "foot_slip": {k: float(v) for k, v in self.foot_slip.items()},
            "non_foot_contacts": {k: float(v) for k, v in self.non_foot_contacts.items()},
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
        out["com_margin_series"] = {
            "time": self.trajectory.time.tolist(),
            "margin": [_finite_or_none(v) for v in self.trajectory.com_margin],
        }
        out["definitions"] = {
            "upright": "torso (neck keypoint) height >= 85 % of start and tilt <= 20 deg",
            "tilt": "angle of the mid-hip->neck axis from its direction at t = 0",
            "com_margin": "signed distance of CoM xy to the floor-contact polygon edge",
        }
        return out


# ------------------------------------------------------------------ control
class _Controller:
    """Maps joint targets to ``ctrl``: position servos directly, motors through a PD."""

    def __init__(self, h: Humanoid) -> None:
        m = h.model
        self.h = h
        self.act_joint = np.full(m.nu, -1)
        self.position = np.zeros(m.nu, dtype=bool)
        for a in range(m.nu):
            if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
                continue
            j = int(m.actuator_trnid[a, 0])
            if j not in h.joint_ids:
                continue
            self.act_joint[a] = list(h.joint_ids).index(j)
            kp = m.actuator_gainprm[a, 0]
            self.position[a] = (
                m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
                and kp > 0
                and np.isclose(m.actuator_biasprm[a, 1], -kp)
            )
        used = self.act_joint >= 0
        self.used = used
        joint_of = self.act_joint[used]
        self.qadr = h.qpos_adr[joint_of]
        self.vadr = h.dof_adr[joint_of]
        gear = m.actuator_gear[used, 0]
        self.gear = np.where(gear == 0, 1.0, gear)
        bodies = m.jnt_bodyid[h.joint_ids[joint_of]]
        self.kp = _PD_KP_PER_KG * m.body_subtreemass[bodies]
        self.kd = _PD_DAMPING_RATIO * self.kp
        self.lo, self.hi = m.actuator_ctrlrange[used].T
        self.limited = m.actuator_ctrllimited[used].astype(bool)

    def vector(self, targets: Mapping[str, float] | np.ndarray) -> np.ndarray:
        """(J,) joint targets from a mapping (missing joints: their neutral value)."""
        if isinstance(targets, np.ndarray):
            if targets.shape != (len(self.h.joint_names),):
                raise ValueError(
                    f"targets must have shape ({len(self.h.joint_names)},). Got {targets.shape}."
                )
            return targets
        vec = self.h.joint_vector(self.h.model.qpos0).copy()
        for name, value in targets.items():
            vec[self.h.joint_index(name)] = float(value)
        return vec

    def apply(
        self, data: mujoco.MjData, target_vec: np.ndarray, torque_vec: np.ndarray | None = None
    ) -> None:
        """Set ``ctrl`` for joint targets (J,) [rad] plus feed-forward torques (J,) [N m]."""
        idx = self.act_joint[self.used]
        t = target_vec[idx]
        q = data.qpos[self.qadr]
        v = data.qvel[self.vadr]
        tau = np.zeros_like(t) if torque_vec is None else torque_vec[idx]
        pd = (self.kp * (t - q) - self.kd * v + tau) / self.gear
        pos = self.position[self.used]
        servo_kp = self.h.model.actuator_gainprm[self.used, 0]
        # A position servo's torque is kp (ctrl - q): a torque offset is a target offset.
        ctrl = np.where(pos, t + tau / np.where(pos, servo_kp, 1.0), pd)
        ctrl = np.where(self.limited, np.clip(ctrl, self.lo, self.hi), ctrl)
        data.ctrl[self.used] = ctrl


def _schedule_fn(targets: TargetSchedule, ctl: _Controller) -> Callable[[float], np.ndarray]:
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


def _level_root(h: Humanoid, qpos: np.ndarray, foot: str) -> np.ndarray:
    """Turn the root so that ``foot`` is flat (its neutral orientation up to yaw)."""
    m = h.model
    data = mujoco.MjData(m)
    rest = mujoco.MjData(m)
    rest.qpos[:] = h.neutral_qpos()
    mujoco.mj_kinematics(m, rest)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(m, data)
    body = m.body(h.feet[foot].body).id
    r_foot = data.xmat[body].reshape(3, 3)
    r_rest = rest.xmat[body].reshape(3, 3)
    rel = r_foot @ r_rest.T
    yaw = np.arctan2(rel[1, 0], rel[0, 0])
    c, sn = np.cos(yaw), np.sin(yaw)
    r_want = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]]) @ r_rest
    a = h.root_qpos_adr
    r_root = np.empty(9)
    mujoco.mju_quat2Mat(r_root, qpos[a + 3 : a + 7])
    r_new = r_want @ r_foot.T @ r_root.reshape(3, 3)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, r_new.ravel())
    out = qpos.copy()
    out[a + 3 : a + 7] = quat
    return out


def static_torques(h: Humanoid, qpos: npt.ArrayLike, feet: Sequence[str]) -> np.ndarray:
    """Joint torques that hold ``qpos`` still on the support ``feet`` (gravity feed-forward).

    Statics with vertical ground forces at the sole corners of the support feet:
    non-negative forces that carry the weight with no moment about the CoM
    (non-negative least squares), then ``tau = bias - J^T f`` on the joints.

    Args:
        h: The humanoid.
        qpos: (nq,) configuration at rest on the floor.
        feet: Support feet; empty for none (then no feed-forward).

    Returns:
        (J,) torques for :attr:`~humanoid_pose.model.Humanoid.joint_names` [N m].
    """
    m = h.model
    q = np.asarray(qpos, dtype=float)
    if not feet:
        return np.zeros(len(h.joint_names))
    data = mujoco.MjData(m)
    data.qpos[:] = q
    data.qvel[:] = 0.0
    mujoco.mj_forward(m, data)
    bias = data.qfrc_bias.copy()
    com = data.subtree_com[h._root_body_id][:2]
    weight = h.total_mass * float(np.linalg.norm(m.opt.gravity))
    points, bodies = [], []
    for f in feet:
        pts = h.sole_points(q, [f])
        low = pts[pts[:, 2] <= pts[:, 2].min() + 0.01]
        points.append(low)
        bodies += [m.body(h.feet[f].body).id] * len(low)
    pts = np.concatenate(points)
    rows = np.vstack([np.ones(len(pts)), pts[:, 0] - com[0], pts[:, 1] - com[1]])
    # With two feet down the split between them is statically indeterminate;
    # non-negative least squares picks one pushing-only split.
    force, _ = nnls(rows, np.array([weight, 0.0, 0.0]))
    tau = bias.copy()
    jac = np.zeros((3, m.nv))
    for p, body, fz in zip(pts, bodies, force):
        if fz <= 0:
            continue
        mujoco.mj_jac(m, data, jac, None, p, body)
        tau -= jac[2] * fz
    return tau[h.dof_adr]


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
        m = h.model
        self.h = h
        self.neck = h.keypoint_site_ids[KEYPOINT_INDEX["neck"]]
        self.lhip = h.keypoint_site_ids[KEYPOINT_INDEX["left_hip"]]
        self.rhip = h.keypoint_site_ids[KEYPOINT_INDEX["right_hip"]]
        self.root = h._root_body_id
        sole = set()
        for f in h.feet:
            sole.update(int(g) for g in h._sole_ids[f])
        self.sole = sole
        self.floor = h.floor_geom
        self.sole_ids = np.array(sorted(sole), dtype=int)
        self.other_ids = np.array([g for g in h._body_geoms() if g not in sole], dtype=int)
        self.body_geom = np.array([m.geom_bodyid[g] != 0 for g in range(m.ngeom)], dtype=bool)

    def torso(self, data: mujoco.MjData) -> tuple[float, np.ndarray]:
        neck = data.site_xpos[self.neck]
        mid = 0.5 * (data.site_xpos[self.lhip] + data.site_xpos[self.rhip])
        axis = neck - mid
        return float(neck[2]), axis / max(np.linalg.norm(axis), 1e-12)

    def floor_contacts(self, data: mujoco.MjData) -> tuple[np.ndarray, list[int]]:
        pts, geoms = [], []
        for c in data.contact[: data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if self.floor not in (g1, g2):
                continue
            other = g2 if g1 == self.floor else g1
            if c.dist > 1e-3:
                continue
            pts.append(c.pos[:2].copy())
            geoms.append(other)
        return (np.array(pts) if pts else np.empty((0, 2))), geoms

    def com_margin(self, data: mujoco.MjData) -> float:
        """CoM margin to the hull of the geometry touching the floor (within 5 mm)."""
        h = self.h
        pts = np.concatenate(
            [h._points(data, self.sole_ids, sole=True), h._points(data, self.other_ids)]
        )
        low = pts[pts[:, 2] < _CONTACT_HEIGHT, :2]
        if len(low) == 0:
            return float("nan")
        return signed_margin(data.subtree_com[self.root][:2], _hull(low))


def _hull(points: np.ndarray) -> np.ndarray:
    uniq = np.unique(np.round(points, 6), axis=0)
    if len(uniq) < 3:
        return uniq
    try:
        return uniq[ConvexHull(uniq).vertices]
    except QhullError:
        d = uniq - uniq.mean(0)
        t = d @ np.linalg.svd(d)[2][0]
        return uniq[[np.argmin(t), np.argmax(t)]]


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip(a @ b, -1.0, 1.0)))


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
    ctl = _Controller(h)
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
        model_path=str(h.path),
    )


def humanoid_for(ik_result: IKResult) -> Humanoid:
    """The humanoid an IK result was solved for (built-in name, else its MJCF path)."""
    if ik_result.model_name in MODEL_NAMES:
        return load_humanoid(ik_result.model_name)
    return load_humanoid(ik_result.model_path)


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def simulate_transition(
    humanoid: Humanoid | None,
    ik_result: IKResult,
    transition: float = 1.5,
    hold: float = 3.0,
    *,
    sample_hz: float = 30.0,
    settle: float = 0.3,
) -> Trajectory:
    """From a neutral stance into the IK pose (interpolated targets, in physics), then hold it.

    The joint targets move through keyframes with smooth steps, with gravity
    feed-forward torques (:func:`static_torques`) at each keyframe:

    * one-foot poses (tree pose): from the neutral stance shift the weight over
      the support foot (an IK pose of the neutral stance with both feet flat and
      the CoM over that foot), lift the other foot straight up, move into the pose;
    * two-foot poses with the feet further apart than in the neutral stance
      (warrior II, lunge, star): stepping is not simulated; the motion starts
      from an upright stance, arms down, with the feet already where the pose
      puts them, and moves straight into the pose;
    * otherwise (and seated poses, which sit down rather than balance): straight
      from the neutral stance into the pose.

    Args:
        humanoid: The humanoid (default: the one ``ik_result`` was solved for).
        ik_result: The pose to move into.
        transition: Duration of each phase of the motion [s] (one phase, or three
            for a one-foot pose).
        hold: How long the pose is held afterwards [s].
        sample_hz: Recording rate [1/s].
        settle: Time standing still before the motion starts [s].

    Returns:
        The :class:`Trajectory` (the renderer draws it); its first sample is the
        starting stance.
    """
    h = humanoid_for(ik_result) if humanoid is None else humanoid
    if not (np.isfinite(transition) and transition > 0 and np.isfinite(hold) and hold >= 0):
        raise ValueError(f"transition must be > 0 and hold >= 0 [s]. Got {transition}, {hold}.")
    start = h.neutral_qpos()
    if len(ik_result.support) == 2 and _feet_apart(h, ik_result, start):
        start = _wide_stance(h, ik_result)
    plan = _transition_plan(h, ik_result, start)
    torques = [_keyframe_torques(h, vec, feet) for _, vec, feet in plan]
    keyframes: list[tuple[float, np.ndarray]] = [(0.0, plan[0][1]), (settle, plan[0][1])]
    feedforward = [(0.0, torques[0]), (settle, torques[0])]
    t = settle
    n = 16  # Samples per smooth step between keyframes.
    for k_plan in range(1, len(plan)):
        prev, (phases, vec, _) = plan[k_plan - 1][1], plan[k_plan]
        span = phases * transition
        for k in range(1, n + 1):
            w = _smoothstep(k / n)
            keyframes.append((t + span * k / n, (1 - w) * prev + w * vec))
            tau = (1 - w) * torques[k_plan - 1] + w * torques[k_plan]
            feedforward.append((t + span * k / n, tau))
        t += span
    return simulate(h, start, keyframes, t + hold, sample_hz=sample_hz, feedforward=feedforward)


_STEP_DISTANCE = 0.08  # Feet further apart than neutral by this start from a wide stance [m].
_SHIFT_COM_COST = 200.0  # CoM task weight of the weight-shift keyframe.
_SHIFT_MARGIN = 0.035  # CoM margin inside the stance foot after the shift [m].


def _keyframe_torques(h: Humanoid, vec: np.ndarray, feet: tuple[str, ...]) -> np.ndarray:
    """Gravity feed-forward of a keyframe, its first support foot flat on the floor."""
    if not feet:
        return np.zeros(len(h.joint_names))
    qpos = h.qpos_from_joints(dict(zip(h.joint_names, vec)))
    qpos = h.place_on_floor(_level_root(h, qpos, feet[0]))
    return static_torques(h, qpos, feet)


def _lifted(h: Humanoid, vec: np.ndarray, swing: str) -> np.ndarray:
    """``vec`` with the swing leg's hip and knee flexed so its foot clears the floor."""
    out = vec.copy()
    names = {n: j for j, n in enumerate(h.joint_names)}
    joints = (f"{swing}_hip_y", f"{swing}_knee", f"{swing}_ankle_y")
    if all(j in names for j in joints):  # models/humanoid.xml names.
        # Hip and knee flexion lift the foot; dorsiflexion by the knee-minus-hip
        # angle keeps the sole level so the toes do not catch the floor.
        for j, delta in zip(joints, (0.45, 0.9, 0.45)):
            out[names[j]] += delta
        out = np.clip(out, *h.joint_ranges.T)
    return out


def _transition_plan(
    h: Humanoid, ik: IKResult, start: np.ndarray
) -> list[tuple[float, np.ndarray, tuple[str, ...]]]:
    """Keyframes ``[(duration in phases, joint targets, feet carrying), ...]``."""
    both = ("left", "right")
    start_vec = h.joint_vector(start)
    final_vec = np.array([ik.joint_targets[n] for n in h.joint_names])
    if len(ik.support) != 1:
        return [(0.0, start_vec, both), (1.0, final_vec, ik.support)]
    stance = ik.support[0]
    shift = solve_ik(
        h.keypoint_positions(start),
        h,
        support="both",
        balance_feet=[stance],
        com_cost=_SHIFT_COM_COST,
        com_margin_target=_SHIFT_MARGIN,
    )
    shift_vec = h.joint_vector(shift.qpos)
    # Lift the free foot straight up before it moves sideways: a leg swung out
    # while its foot still touches the floor pushes the body off its stance.
    lift_vec = _lifted(h, shift_vec, "right" if stance == "left" else "left")
    return [
        (0.0, start_vec, both),
        (1.0, shift_vec, both),
        (1.0, lift_vec, (stance,)),
        (1.0, final_vec, ik.support),
    ]


def _feet_apart(h: Humanoid, ik: IKResult, start: np.ndarray) -> bool:
    """Whether the pose's feet are further from each other than in ``start``'s stance."""
    i = KEYPOINT_INDEX
    k0, kf = h.keypoint_positions(start), np.asarray(ik.keypoints)
    gap0 = k0[i["left_ankle"], :2] - k0[i["right_ankle"], :2]
    gap1 = kf[i["left_ankle"], :2] - kf[i["right_ankle"], :2]
    return bool(np.linalg.norm(gap1 - gap0) >= _STEP_DISTANCE)


def _wide_stance(h: Humanoid, ik: IKResult) -> np.ndarray:
    """An upright stance, arms down, straight legs, with the pelvis turned and the feet
    placed as in the two-foot pose ``ik``."""
    i = KEYPOINT_INDEX
    kf = np.asarray(ik.keypoints)
    k = h.keypoint_positions(h.neutral_qpos())
    mid_f = 0.5 * (kf[i["left_hip"]] + kf[i["right_hip"]])
    mid_0 = 0.5 * (k[i["left_hip"]] + k[i["right_hip"]])
    k = k + [mid_f[0] - mid_0[0], mid_f[1] - mid_0[1], 0.0]
    for side in ("left", "right"):
        hip = kf[i[f"{side}_hip"]] + [0.0, 0.0, k[i[f"{side}_hip"], 2] - kf[i[f"{side}_hip"], 2]]
        ankle = kf[i[f"{side}_ankle"]]
        k[i[f"{side}_hip"]] = hip
        k[i[f"{side}_ankle"]] = ankle
        k[i[f"{side}_knee"]] = 0.5 * (hip + ankle)
    return solve_ik(k, h, support="both").qpos


# ------------------------------------------------------------------ balance
def _run_balance(
    h: Humanoid, ik: IKResult, duration: float, limit_tol: float, sample_hz: float
) -> tuple[dict[str, Any], Trajectory]:
    probe = _Probe(h)
    m = h.model
    lo, hi = h.joint_ranges.T
    limit_excess = np.zeros(len(h.joint_names))
    non_foot: dict[str, float] = {}
    feet_body = {f: m.body(h.feet[f].body).id for f in ik.support}
    state: dict[str, Any] = {"start": None, "fell_at": None, "slip": dict.fromkeys(ik.support, 0.0)}
    height0: list[float] = []
    axis0: list[np.ndarray] = []

    def observe(data: mujoco.MjData) -> None:
        if state["start"] is None:
            state["start"] = {f: data.xpos[b][:2].copy() for f, b in feet_body.items()}
            height, axis = probe.torso(data)
            height0.append(height)
            axis0.append(axis)
        height, axis = probe.torso(data)
        fallen = height < UPRIGHT_HEIGHT_RATIO * height0[0] or _angle(axis, axis0[0]) > MAX_TILT
        if fallen and state["fell_at"] is None:
            state["fell_at"] = float(data.time)
        q = data.qpos[h.qpos_adr]
        np.maximum(limit_excess, np.maximum(lo - q, q - hi), out=limit_excess)
        if state["fell_at"] is None:
            for f, b in feet_body.items():
                slip = float(np.linalg.norm(data.xpos[b][:2] - state["start"][f]))
                state["slip"][f] = max(state["slip"][f], slip)
        for c in data.contact[: data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if probe.floor not in (g1, g2) or c.dist > 1e-3:
                continue
            other = g2 if g1 == probe.floor else g1
            if other in probe.sole:
                continue
            name = m.geom(other).name or f"geom{other}"
            non_foot.setdefault(name, float(data.time))

    # The start must already rest on the floor: the IK placed the support on it.
    start = h.place_on_floor(np.asarray(ik.qpos), support=ik.support_mode)
    tau = static_torques(h, start, ik.support)
    traj = simulate(
        h,
        start,
        dict(ik.joint_targets),
        duration,
        sample_hz=sample_hz,
        feedforward=tau,
        _observer=observe,
    )
    ratio = traj.torso_height / traj.torso_height[0]
    fell_at = state["fell_at"]
    upright_mask = traj.time < (fell_at if fell_at is not None else np.inf)
    margins = traj.com_margin[upright_mask]
    margins = margins[np.isfinite(margins)]
    root = traj.qpos[:, h.root_qpos_adr : h.root_qpos_adr + 2]
    drift = np.linalg.norm(root - root[0], axis=1)
    violations = {n: float(e) for n, e in zip(h.joint_names, limit_excess) if e > limit_tol}
    result = {
        "upright": fell_at is None,
        "fell_at": fell_at,
        "duration": float(traj.time[-1]),
        "root_drift": float(drift[-1]),
        "max_root_drift": float(drift.max()),
        "min_height_ratio": float(ratio.min()),
        "max_tilt": float(traj.tilt.max()),
        "com_margin_min": float(margins.min()) if len(margins) else float("nan"),
        "foot_slip": dict(state["slip"]),
        "non_foot_contacts": non_foot,
        "joint_limit_violations": violations,
    }
    return result, traj


def _static_margin(h: Humanoid, ik: IKResult) -> float:
    if not ik.support:
        return float(ik.com_margin)
    return signed_margin(h.com(ik.qpos)[:2], h.support_polygon(ik.qpos, ik.support))


def _lean_reduced(h: Humanoid, ik: IKResult, keep: float) -> np.ndarray:
    """Target keypoints with the torso lean (mid-hip -> neck -> head) towards vertical."""
    k = np.array(ik.target_keypoints, dtype=float)
    if keep >= 1.0:
        return k
    i = KEYPOINT_INDEX
    mid = mid_hip(k)
    axis = k[i["neck"]] - mid
    length = np.linalg.norm(axis)
    if length < 1e-9:
        return k
    up = np.array([0.0, 0.0, 1.0])
    new_axis = keep * axis / length + (1 - keep) * up
    new_axis *= length / np.linalg.norm(new_axis)
    shift = mid + new_axis - k[i["neck"]]
    # Everything above the hips leans back with the torso: head, neck and arms.
    upper = [i[n] for n in KEYPOINTS if not n.endswith(("_hip", "_knee", "_ankle"))]
    k[upper] += shift
    return k


def check_balance(
    ik_result: IKResult,
    humanoid: Humanoid | None = None,
    *,
    duration: float = 5.0,
    repair: bool = True,
    limit_tol: float = JOINT_LIMIT_TOL,
    sample_hz: float = 30.0,
) -> BalanceReport:
    """Hold the IK pose in physics with a free root and report whether it stays up.

    Args:
        ik_result: From :func:`~humanoid_pose.retarget.solve_ik`.
        humanoid: The humanoid (default: the one the IK was solved for).
        duration: Simulated time [s].
        repair: When the pose is not statically stable (CoM less than 1 cm inside
            the support polygon) or falls, re-solve the IK with a stronger CoM task
            (then also a smaller torso lean) and keep the first version that stays
            upright; the report says what changed.
        limit_tol: Joint-limit excursion tolerated before it is reported [rad].
        sample_hz: Recording rate of the trajectory [1/s].

    Returns:
        The :class:`BalanceReport` (``to_dict()`` gives JSON).
    """
    h = humanoid_for(ik_result) if humanoid is None else humanoid
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds. Got {duration!r}.")
    margin0 = _static_margin(h, ik_result)
    stable = bool(margin0 >= _MIN_STATIC_MARGIN) or not ik_result.support
    result, traj = _run_balance(h, ik_result, duration, limit_tol, sample_hz)
    chosen, chosen_traj, chosen_ik, chosen_margin = result, traj, ik_result, margin0
    attempts: list[dict[str, Any]] = []
    needs_repair = repair and bool(ik_result.support) and (not stable or not result["upright"])
    if needs_repair:
        for com_cost, margin_target, keep in _REPAIRS:
            targets = _lean_reduced(h, ik_result, keep)
            fixed = solve_ik(
                targets,
                h,
                support=ik_result.support_mode,
                com_cost=com_cost,
                com_margin_target=margin_target,
            )
            res, tr = _run_balance(h, fixed, duration, limit_tol, sample_hz)
            attempts.append(
                {
                    "com_cost": com_cost,
                    "com_margin_target": margin_target,
                    "lean_kept": keep,
                    "com_margin": float(_static_margin(h, fixed)),
                    "upright": bool(res["upright"]),
                    "fell_at": res["fell_at"],
                    "max_direction_error": float(fixed.max_direction_error),
                }
            )
            if res["upright"]:
                chosen, chosen_traj, chosen_ik = res, tr, fixed
                chosen_margin = _static_margin(h, fixed)
                break
    repaired = chosen_ik is not ik_result
    repair_info: dict[str, Any] = {"attempted": needs_repair, "attempts": attempts}
    if needs_repair:
        reason = "statically unstable" if not stable else "fell in simulation"
        repair_info["reason"] = reason
    if repaired:
        changes = {
            n: float(np.rad2deg(chosen_ik.joint_targets[n] - ik_result.joint_targets[n]))
            for n in h.joint_names
            if abs(chosen_ik.joint_targets[n] - ik_result.joint_targets[n]) > np.deg2rad(1.0)
        }
        repair_info.update(
            {
                "joint_changes_deg": changes,
                "com_margin_before": float(margin0),
                "com_margin_after": float(chosen_margin),
                "description": (
                    f"CoM task cost {attempts[-1]['com_cost']}, margin target "
                    f"{attempts[-1]['com_margin_target']} m, torso lean kept "
                    f"{attempts[-1]['lean_kept']:.0%}; {len(changes)} joints changed by > 1 deg."
                ),
            }
        )
    elif needs_repair:
        repair_info["description"] = "No repair attempt stayed upright; the original is reported."
    original = None
    if needs_repair:
        original = {k: _jsonable(v) for k, v in result.items()}
        original["com_margin_start"] = float(margin0)
    return BalanceReport(
        upright=bool(chosen["upright"]),
        fell_at=chosen["fell_at"],
        duration=chosen["duration"],
        root_drift=chosen["root_drift"],
        max_root_drift=chosen["max_root_drift"],
        min_height_ratio=chosen["min_height_ratio"],
        max_tilt=chosen["max_tilt"],
        com_margin_start=float(chosen_margin),
        com_margin_min=chosen["com_margin_min"],
        foot_slip=chosen["foot_slip"],
        non_foot_contacts=chosen["non_foot_contacts"],
        joint_limit_violations=chosen["joint_limit_violations"],
        limit_tol=float(limit_tol),
        statically_stable=stable,
        repaired=repaired,
        repair=repair_info,
        ik=chosen_ik,
        trajectory=chosen_traj,
        original=original,
    )
