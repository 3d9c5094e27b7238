"""A run's pose and motion in the formats the next tool reads.

``humanoid-pose export RUN --format FORMAT`` and :func:`export` (on a
fresh :class:`~humanoid_pose.run.learned.LearnedPose` or a loaded
:class:`~humanoid_pose.run.learned.SavedRun`) write one of :data:`FORMATS`:

``mjcf-keyframe``
    The robot's MJCF (as the run compiled it: keypoint sites, floor) with the
    learned pose as a named ``<key>``: ``qpos``, and ``ctrl`` for position servos
    (the joint angle each servo must hold). MuJoCo Menagerie models ship poses so;
    ``python -m mujoco.viewer --mjcf FILE`` shows it, ``mj_resetDataKeyframe``
    puts the model in it. Asset folders are written as absolute paths, so the file
    loads from anywhere while the robot's files stay where they are.
``joints-json``, ``joints-csv``
    The joint table (:mod:`humanoid_pose.run.joint_table`): name, target [rad], limits,
    margin to the nearer limit.
``motion-csv``
    The balance trajectory (standing, into the pose, held: the motion the video
    shows) resampled to ``fps``, one row per frame, in the layout of the LAFAN1
    retargeting CSVs that mjlab's and BeyondMimic's ``csv_to_npz`` read: root
    position (x, y, z) [m], root quaternion (x, y, z, w), then the joint angles
    [rad]. For the Unitree G1 the joints are in mjlab's order
    (:data:`G1_CSV_JOINTS`); for any other robot in the model's own ``qpos``
    order. No header row (``np.loadtxt(..., delimiter=",")`` reads it as
    mjlab does); the first lines are ``#`` comments naming the schema and the
    columns, which ``np.loadtxt`` skips.
``motion-npz``
    The same frames as arrays: ``qpos``, ``qvel``, ``fps``, joint and body names,
    body positions and orientations per frame.

Each export names its schema and version (:data:`SCHEMAS`): in the JSON
document, the CSV's first comment line, the NPZ's ``schema`` array and the
keyframe file's ``<key>`` name is the run's query.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from humanoid_pose._files import replace_atomically
from humanoid_pose.errors import HumanoidPoseError, UnknownNameError
from humanoid_pose.run.joint_table import joint_rows

if TYPE_CHECKING:
    from humanoid_pose.robot.humanoid import Humanoid
    from humanoid_pose.run.records import RunResult

__all__ = [
    "FORMATS",
    "SCHEMAS",
    "G1_CSV_JOINTS",
    "DEFAULT_FPS",
    "ExportError",
    "export",
    "keyframe_name",
    "suffix",
    "motion_frames",
    "csv_joint_names",
]

FORMATS = ("mjcf-keyframe", "joints-json", "joints-csv", "motion-csv", "motion-npz")
"""Every format :func:`export` writes."""
SCHEMAS = {f: (f"humanoid-pose.{f}", 1) for f in FORMATS}
"""Format -> (schema name, version) each export carries."""
_SUFFIX = {
    "mjcf-keyframe": ".xml",
    "joints-json": ".json",
    "joints-csv": ".csv",
    "motion-csv": ".csv",
    "motion-npz": ".npz",
}
DEFAULT_FPS = 30.0
"""Frame rate of the motion exports [1/s] (that of the LAFAN1 CSVs, and mjlab's
``csv_to_npz`` default ``input_fps``)."""
_MAX_FPS = 1000.0

G1_CSV_JOINTS = (
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
)
"""The G1's joint columns of a motion CSV, in the order of mjlab 1.6.0's
``scripts/csv_to_npz.py`` (``joint_names`` passed to ``run_sim``)."""


class ExportError(HumanoidPoseError):
    """The run has nothing to export in that format (no pose, no trajectory)."""

    exit_code = 1


def suffix(fmt: str) -> str:
    """The file suffix of a format's export (``".xml"``, ``".csv"``, ...)."""
    if fmt not in FORMATS:
        raise UnknownNameError("export format", fmt, FORMATS)
    return _SUFFIX[fmt]


def keyframe_name(query: str) -> str:
    """The ``<key>`` name for a query: lower case, runs of other characters as ``_``."""
    name = re.sub(r"[^a-z0-9]+", "_", query.lower()).strip("_")[:64]
    return name or "learned_pose"


def export(
    result: RunResult,
    fmt: str,
    out: str | Path | None = None,
    *,
    fps: float = DEFAULT_FPS,
    humanoid: Humanoid | None = None,
) -> Path:
    """Write ``result``'s pose or motion in ``fmt``.

    Args:
        result: A run, fresh from :func:`~humanoid_pose.learn_pose` or loaded
            (:meth:`~humanoid_pose.run.learned.LearnedPose.load`).
        fmt: One of :data:`FORMATS`.
        out: The file to write; default ``<format><suffix>`` in the working folder
            (e.g. ``mjcf-keyframe.xml``). Written through a temporary file.
        fps: Frame rate of the motion formats [1/s].
        humanoid: The run's humanoid (default: loaded from ``result.model``).

    Returns:
        The path written.

    Raises:
        UnknownNameError: An unknown format.
        ExportError: A run without the pose (not converged) or without the
            trajectory a motion format needs.
        ValueError: ``fps`` not in (0, 1000].
    """
    if fmt not in FORMATS:
        raise UnknownNameError("export format", fmt, FORMATS)
    if not (isinstance(fps, int | float) and math.isfinite(fps) and 0 < fps <= _MAX_FPS):
        raise ValueError(f"fps must be a number in (0, {_MAX_FPS:g}]. Got {fps!r}.")
    if not result.converged or result.qpos is None or result.joint_targets is None:
        raise ExportError(
            f"the run of {result.query!r} has no learned pose to export ({result.reason})."
        )
    path = Path(out) if out is not None else Path(fmt + suffix(fmt))
    if fmt in ("joints-json", "joints-csv"):
        _write_joints(result, fmt, path)
        return path
    if humanoid is None:
        from humanoid_pose.robot.model import load_humanoid

        humanoid = load_humanoid(result.model)
    qpos = np.asarray(result.qpos, dtype=float)
    if qpos.shape != (humanoid.model.nq,):
        raise ExportError(
            f"the run's qpos has {qpos.size} values; {humanoid.name} has nq = {humanoid.model.nq}."
        )
    if fmt == "mjcf-keyframe":
        _write_keyframe(result, humanoid, path)
        return path
    frames = motion_frames(result, fps, humanoid)
    if fmt == "motion-csv":
        _write_motion_csv(humanoid, frames, fps, path)
    else:
        _write_motion_npz(humanoid, frames, fps, path)
    return path


# --------------------------------------------------------------- joints
def _write_joints(result: RunResult, fmt: str, path: Path) -> None:
    rows = joint_rows(result.joint_targets or {}, result.joint_limits)
    schema, version = SCHEMAS[fmt]
    if fmt == "joints-json":
        doc = {
            "schema": schema,
            "schema_version": version,
            "query": result.query,
            "robot": result.model,
            "units": "rad",
            "joints": [
                {
                    "name": r.name,
                    "target": r.target,
                    "lower": r.lower,
                    "upper": r.upper,
                    "margin": r.margin,
                    "near_limit": r.near_limit,
                }
                for r in rows
            ],
        }
        text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    else:
        buf = io.StringIO()
        buf.write(f"# schema: {schema} {version}; query: {_one_line(result.query)}; "
                  f"robot: {_one_line(result.model)}\n")  # fmt: skip
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["name", "target_rad", "target_deg", "lower_rad", "upper_rad",
                    "margin_deg", "near_limit"])  # fmt: skip
        for r in rows:
            w.writerow([
                r.name, repr(r.target), f"{r.target_deg:.3f}",
                "" if r.lower is None else repr(r.lower),
                "" if r.upper is None else repr(r.upper),
                "" if r.margin is None else f"{math.degrees(r.margin):.3f}",
                int(r.near_limit),
            ])  # fmt: skip
        text = buf.getvalue()
    _write_text(path, text)


def _one_line(text: object) -> str:
    return re.sub(r"[\r\n]+", " ", str(text))


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with replace_atomically(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


# -------------------------------------------------------------- keyframe
def _servo_ctrl(h: Humanoid, qpos: np.ndarray) -> np.ndarray | None:
    """(nu,) what each position servo must be told to hold ``qpos`` (gear x joint
    angle); None when any actuator is not a position servo on a joint, whose
    control would not mean an angle."""
    import mujoco

    m = h.model
    if m.nu == 0:
        return None
    ctrl = np.zeros(m.nu)
    for a in range(m.nu):
        kp = m.actuator_gainprm[a, 0]
        position = (
            m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
            and m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
            and kp > 0
            and np.isclose(m.actuator_biasprm[a, 1], -kp)
        )
        if not position:
            return None
        j = m.actuator_trnid[a, 0]
        ctrl[a] = m.actuator_gear[a, 0] * qpos[m.jnt_qposadr[j]]
    return ctrl


def _write_keyframe(result: RunResult, h: Humanoid, path: Path) -> None:
    spec = h.spec_copy()
    if spec is None:
        raise ExportError(f"{h.name}: the model it was compiled from is not at hand.")
    base = Path(spec.modelfiledir or h.path.parent)
    # Asset folders absolute: the file is written elsewhere than the robot's.
    for attr in ("meshdir", "texturedir"):
        folder = getattr(spec, attr)
        setattr(spec, attr, str((base / folder).resolve()) if folder else str(base.resolve()))
    root = ET.fromstring(spec.to_xml())
    # Written here, not through MjSpec: its XML keeps 6 significant digits, and
    # mj_resetDataKeyframe must give back the run's qpos exactly.
    keyframe = root.find("keyframe")
    if keyframe is None:
        keyframe = ET.SubElement(root, "keyframe")
    name = keyframe_name(result.query)
    taken = {k.get("name") for k in keyframe.findall("key")}
    while name in taken:
        name += "_learned"
    qpos = np.asarray(result.qpos, dtype=float)
    key = ET.SubElement(keyframe, "key", name=name, qpos=_numbers(qpos))
    ctrl = _servo_ctrl(h, qpos)
    if ctrl is not None:
        key.set("ctrl", _numbers(ctrl))
    size = root.find("size")
    if size is not None and size.get("nkey"):
        size.set("nkey", str(max(int(size.get("nkey")), len(keyframe.findall("key")))))
    ET.indent(root)
    _write_text(path, ET.tostring(root, encoding="unicode") + "\n")


def _numbers(a: np.ndarray) -> str:
    return " ".join(repr(float(x)) for x in a)


# ---------------------------------------------------------------- motion
def csv_joint_names(h: Humanoid) -> tuple[str, ...]:
    """The joint columns of ``h``'s motion CSV: :data:`G1_CSV_JOINTS` where the model
    has all of them (the G1), else every hinge and slide joint in ``qpos`` order."""
    import mujoco

    m = h.model
    names = [m.joint(j).name for j in range(m.njnt)]
    if all(n in names for n in G1_CSV_JOINTS):
        return G1_CSV_JOINTS
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    ordered = sorted(
        (j for j in range(m.njnt) if int(m.jnt_type[j]) in kinds), key=lambda j: m.jnt_qposadr[j]
    )
    return tuple(m.joint(j).name for j in ordered)


def motion_frames(result: RunResult, fps: float, h: Humanoid) -> np.ndarray:
    """The balance trajectory resampled to ``fps``: (F, nq) ``qpos``.

    Frames at ``0, 1/fps, ...`` up to the trajectory's last sample; positions and
    joint angles linear between the two samples around each frame, the root
    orientation spherical (the shorter way). At the trajectory's own rate the
    frames are its samples.

    Raises:
        ExportError: A run without a saved trajectory, or one of another model.
    """
    b = result.balance
    traj = None if b is None else b.trajectory
    if traj is None or len(np.asarray(traj.time)) < 1:
        raise ExportError(f"the run of {result.query!r} has no balance trajectory to export.")
    t = np.asarray(traj.time, dtype=float)
    q = np.asarray(traj.qpos, dtype=float)
    if q.ndim != 2 or q.shape[1] != h.model.nq:
        raise ExportError(f"the trajectory's qpos is {q.shape}; {h.name} has nq = {h.model.nq}.")
    times = t[0] + np.arange(int(math.floor((t[-1] - t[0]) * fps + 1e-6)) + 1) / fps
    i1 = np.clip(np.searchsorted(t, times, side="right"), 1, max(len(t) - 1, 1))
    i0 = i1 - 1
    if len(t) == 1:
        return np.repeat(q, len(times), axis=0)
    span = np.maximum(t[i1] - t[i0], 1e-12)
    w = np.clip((times - t[i0]) / span, 0.0, 1.0)[:, None]
    frames = (1 - w) * q[i0] + w * q[i1]
    a = h.root_qpos_adr
    # mink's SO3 interpolation (motion.slerp), the shorter way round, frame by frame.
    from humanoid_pose.robot.motion import slerp

    frames[:, a + 3 : a + 7] = [
        slerp(q0, q1, s) for q0, q1, s in zip(q[i0, a + 3 : a + 7], q[i1, a + 3 : a + 7], w[:, 0])
    ]
    return frames


def _joint_columns(h: Humanoid, names: Sequence[str]) -> np.ndarray:
    m = h.model
    return np.array([m.jnt_qposadr[m.joint(n).id] for n in names], dtype=int)


def _write_motion_csv(h: Humanoid, frames: np.ndarray, fps: float, path: Path) -> None:
    names = csv_joint_names(h)
    a = h.root_qpos_adr
    quat_wxyz = frames[:, a + 3 : a + 7]
    table = np.column_stack(
        [frames[:, a : a + 3], quat_wxyz[:, [1, 2, 3, 0]], frames[:, _joint_columns(h, names)]]
    )
    schema, version = SCHEMAS["motion-csv"]
    head = (
        f"# schema: {schema} {version}; robot: {_one_line(h.name)}; fps: {fps:g}; "
        f"frames: {len(table)}\n"
        "# columns: root_x,root_y,root_z,root_qx,root_qy,root_qz,root_qw," + ",".join(names) + "\n"
    )
    body = "\n".join(",".join(repr(float(x)) for x in row) for row in table)
    _write_text(path, head + body + "\n")


def _write_motion_npz(h: Humanoid, frames: np.ndarray, fps: float, path: Path) -> None:
    import mujoco

    m = h.model
    data = mujoco.MjData(m)
    qvel = np.zeros((len(frames), m.nv))
    for i in range(len(frames) - 1):  # Forward differences; the last frame repeats.
        mujoco.mj_differentiatePos(m, qvel[i], 1.0 / fps, frames[i], frames[i + 1])
    if len(frames) > 1:
        qvel[-1] = qvel[-2]
    body_pos = np.zeros((len(frames), m.nbody, 3))
    body_quat = np.zeros((len(frames), m.nbody, 4))
    for i, q in enumerate(frames):
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        body_pos[i] = data.xpos
        body_quat[i] = data.xquat
    names = csv_joint_names(h)
    schema, version = SCHEMAS["motion-npz"]
    arrays: dict[str, Any] = {
        "schema": np.array(schema),
        "schema_version": np.array(version),
        "fps": np.array(float(fps)),
        "qpos": frames,
        "qvel": qvel,
        "joint_names": np.array(names),
        "joint_pos": frames[:, _joint_columns(h, names)],
        "body_names": np.array([m.body(b).name for b in range(m.nbody)]),
        "body_pos_w": body_pos,
        "body_quat_w": body_quat,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with replace_atomically(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
