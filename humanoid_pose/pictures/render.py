"""Off-screen rendering: stills, orbiting videos and an exact pinhole projection.

Rendering goes through ``mujoco.Renderer`` with the OpenGL backend chosen by
:mod:`humanoid_pose._gl` before mujoco was imported: ``MUJOCO_GL`` as the user set
it, else EGL, else OSMesa with a warning, else a :class:`RenderError` naming what
failed (see :data:`GL_BACKEND` and :data:`GL_PROBE_ERRORS`, the choice's public
face; :mod:`humanoid_pose._gl` makes it).

Cameras are described by :class:`Camera` (MuJoCo's free-camera parameters) and
turn into a :class:`Projection` (intrinsics and extrinsics) that maps world
points to the exact pixel where the renderer draws them; both live in
:mod:`humanoid_pose.pictures.camera` and are importable from here too.

One concept over 300 lines: drawing a humanoid off-screen, as stills and as the
frames of its trajectories (frame times, orbiting cameras, the video encoding).
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
import logging
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from humanoid_pose._deprecated import moved_names
from humanoid_pose._files import write_png
from humanoid_pose._gl import GL_BACKEND, GL_PROBE_ERRORS, configure_gl
from humanoid_pose.errors import RenderError
from humanoid_pose.pictures.camera import DEFAULT_HEIGHT, DEFAULT_WIDTH, Camera
from humanoid_pose.robot.humanoid import MODEL_NAMES
from humanoid_pose.robot.model import load_humanoid

__all__ = [
    # The backend choice made by the private _gl module: its public face is here.
    "GL_BACKEND",
    "GL_PROBE_ERRORS",
    "configure_gl",
    "DEFAULT_FPS",
    "SceneRenderer",
    "default_camera",
    "facing_camera",
    "render_held_still",
    "pose_video_cameras",
    "render_still",
    "render_trajectory",
    "iter_trajectory_frames",
    "write_video",
    "render_video",
    "render_pose_video",
    "read_video",
    "frame_indices",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "Projection": "humanoid_pose.pictures.camera",
    },
)

logger = logging.getLogger(__name__)

DEFAULT_FPS = 30
"""Default video frame rate in [frames/s]."""


def _no_gl_message() -> str:
    reasons = "; ".join(f"{k}: {v}" for k, v in _gl.GL_PROBE_ERRORS.items()) or "not probed"
    if _gl.MUJOCO_IMPORTED_FIRST:
        reasons += (
            "; mujoco was imported before humanoid_pose with MUJOCO_GL unset, so it chose "
            "GLFW, which needs a display"
        )
    return (
        f"No OpenGL backend for off-screen rendering works (MUJOCO_GL="
        f"{os.environ.get('MUJOCO_GL', '')!r}; probes: {reasons}). Install EGL "
        "(apt-get install libegl1 libgl1) or OSMesa (libosmesa6) and set MUJOCO_GL=egl "
        "or MUJOCO_GL=osmesa before Python imports mujoco."
    )


# ---------------------------------------------------------------------------
# Rendering.


def _as_model(humanoid_or_model: Any) -> mujoco.MjModel:
    if isinstance(humanoid_or_model, mujoco.MjModel):
        return humanoid_or_model
    model = getattr(humanoid_or_model, "model", None)
    if isinstance(model, mujoco.MjModel):
        return model
    raise TypeError(
        "Expected a mujoco.MjModel or an object with a .model MjModel (a Humanoid). "
        f"Got {type(humanoid_or_model).__name__}."
    )


def _as_qpos(qpos: npt.ArrayLike, nq: int, name: str = "qpos") -> np.ndarray:
    arr = np.asarray(qpos, dtype=float)
    if arr.shape != (nq,):
        raise ValueError(f"{name} must have shape ({nq},) for this model. Got {arr.shape}.")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values.")
    return arr


_GL_PID: int | None = None  # The process that created this module's first GL context.


def _refuse_forked_gl() -> None:
    """Fail fast in a child forked after its parent rendered: a new context would hang."""
    if _GL_PID is not None and _GL_PID != os.getpid():
        raise RenderError(
            f"This process (pid {os.getpid()}) was forked from pid {_GL_PID} after that one "
            "had rendered; EGL/Mesa state does not survive a fork and a new GL context would "
            "hang. Start worker pools with the 'spawn' or 'forkserver' start method "
            "(multiprocessing.get_context('spawn')), or render only in the workers."
        )


class SceneRenderer:
    """A reusable off-screen renderer for one model (wraps ``mujoco.Renderer``).

    Creating the GL context costs tens of milliseconds, so keep one per model and
    process and call :meth:`render` many times. Sites are hidden (keypoint sites
    are for kinematics, not for pictures).

    Args:
        model: The model; its off-screen buffer is enlarged when smaller than
            the requested image.
        width: Image width in [px].
        height: Image height in [px].
        shadows: Render shadows (about 3x slower on a CPU renderer).
        reflections: Render floor reflections.
        multisample: Anti-alias with the model's off-screen multisampling (about
            half the frame rate on a CPU renderer).
        skybox: Render the skybox (when the model has one).

    Raises:
        RenderError: When no OpenGL backend works or the context cannot be made.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = DEFAULT_WIDTH,
        height: int = DEFAULT_HEIGHT,
        *,
        shadows: bool = False,
        reflections: bool = False,
        skybox: bool = True,
        multisample: bool = True,
    ) -> None:
        if int(width) <= 0 or int(height) <= 0:
            raise ValueError(f"width and height must be positive [px]. Got {width}x{height}.")
        self.model = model
        self.width = int(width)
        self.height = int(height)
        self.data = mujoco.MjData(model)
        if _gl.GL_BACKEND is None:
            raise RenderError(_no_gl_message())
        _refuse_forked_gl()
        # The off-screen framebuffer is sized from the model: grow it when needed.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        samples = model.vis.quality.offsamples
        if not multisample:  # Read once, when the context is made.
            model.vis.quality.offsamples = 0
        try:
            self._renderer = mujoco.Renderer(model, self.height, self.width)
        except Exception as exc:  # EGL/OSMesa raise a zoo of types (ImportError, GLError, ...).
            raise RenderError(f"{_no_gl_message()} Context creation said: {exc}") from exc
        finally:
            model.vis.quality.offsamples = samples
        global _GL_PID
        if _GL_PID is None:
            _GL_PID = os.getpid()
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(reflections)
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = bool(skybox)
        self.option = mujoco.MjvOption()
        self.option.sitegroup[:] = 0

    def render_data(self, data: mujoco.MjData, camera: Camera) -> np.ndarray:
        """Render ``data`` (kinematics already computed) from ``camera``.

        Returns:
            RGB uint8 array of shape (height, width, 3).
        """
        vis = self.model.vis.global_
        saved_fovy = vis.fovy
        vis.fovy = camera.fovy  # The free camera's frustum is read from the model.
        try:
            self._renderer.update_scene(data, camera.to_mjv(), self.option)
        finally:
            vis.fovy = saved_fovy
        return self._renderer.render()

    def render(self, qpos: npt.ArrayLike | None, camera: Camera) -> np.ndarray:
        """Render the model at ``qpos`` (None: the model's reference pose).

        Returns:
            RGB uint8 array of shape (height, width, 3).
        """
        if qpos is None:
            self.data.qpos[:] = self.model.qpos0
        else:
            self.data.qpos[:] = _as_qpos(qpos, self.model.nq)
        mujoco.mj_forward(self.model, self.data)
        return self.render_data(self.data, camera)

    def close(self) -> None:
        """Free the GL context."""
        renderer = getattr(self, "_renderer", None)
        if renderer is not None:
            renderer.close()
            self._renderer = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _root_body(model: mujoco.MjModel) -> int:
    """The first body below the world (the humanoid's root), 0 for an empty world."""
    return 1 if model.nbody > 1 else 0


def default_camera(model: mujoco.MjModel, data: mujoco.MjData, azimuth: float = 160.0) -> Camera:
    """A camera that frames a standing humanoid at its current place.

    Looks at the root subtree's centre of mass (x, y) at 0.9 m height, 10 deg from
    above, from 4 m: a 2 m tall person fits a 45 deg field of view.
    """
    root = _root_body(model)
    com = np.array(data.subtree_com[root])
    return Camera(azimuth=azimuth, elevation=-10.0, distance=4.0, lookat=(com[0], com[1], 0.9))


_FRONT_LEFT = 160.0  # The default view's azimuth [deg]: 20 deg off the front of a body facing +x.


def _chest_yaw(humanoid: Any, qpos: np.ndarray) -> float:
    """Which way the chest of ``humanoid`` in ``qpos`` faces [deg about z from +x]; 0
    for a bare model (no keypoint sites to read the shoulders from)."""
    if not hasattr(humanoid, "keypoint_positions"):
        return 0.0
    from humanoid_pose.skeleton import KEYPOINT_INDEX as K

    k = humanoid.keypoint_positions(qpos)
    across = k[K["left_shoulder"]] - k[K["right_shoulder"]]
    # Left shoulder towards +y for a body facing +x: facing = across rotated -90 deg.
    return float(np.degrees(np.arctan2(-across[0], across[1])))


def facing_camera(humanoid: Any, qpos: npt.ArrayLike) -> Camera:
    """The default view turned with the body: front-left of where its chest faces.

    A pose that turns the body (warrior II opens the hips and chest to the side of
    the stance) is then seen from the front, not edge-on; a pose facing +x gets
    :func:`default_camera` itself.

    Args:
        humanoid: A Humanoid (its keypoint sites give the shoulders) or a model.
        qpos: (nq,) the configuration to frame.
    """
    model = _as_model(humanoid)
    q = _as_qpos(qpos, model.nq)
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    return default_camera(model, data, azimuth=_FRONT_LEFT + _chest_yaw(humanoid, q))


def pose_video_cameras(
    humanoid: Any,
    trajectory: Any,
    fps: float = DEFAULT_FPS,
    orbit_deg_per_s: float = 15.0,
    camera: Camera | None = None,
) -> list[Camera]:
    """The camera of every frame of :func:`render_pose_video`: tracking the body and
    orbiting about it, so that by default the middle of the hold is seen from the
    front-left of the held pose's chest (:func:`facing_camera`); without a hold
    phase, the last frame is.

    Args:
        humanoid: A Humanoid or model.
        trajectory: As :func:`render_pose_video` takes it (``phase`` and
            ``phase_names`` are read when present).
        fps: Frame rate [frames/s].
        orbit_deg_per_s: Orbit speed [deg/s].
        camera: Start view; None for the one above.

    Returns:
        One :class:`Camera` per frame.
    """
    model = _as_model(humanoid)
    return _pose_video_cameras(
        humanoid, trajectory, _trajectory_frames(trajectory, model.nq, fps), fps,
        orbit_deg_per_s, camera,
    )  # fmt: skip


def _pose_video_cameras(
    humanoid: Any,
    trajectory: Any,
    frames: np.ndarray,
    fps: float,
    orbit_deg_per_s: float,
    camera: Camera | None,
) -> list[Camera]:
    """:func:`pose_video_cameras` for the trajectory's frames (F, nq), already drawn."""
    model = _as_model(humanoid)
    if camera is None:
        shown = len(frames) - 1
        names = tuple(getattr(trajectory, "phase_names", ()) or ())
        phase = getattr(trajectory, "phase", None)
        if "hold" in names and phase is not None and hasattr(trajectory, "time"):
            in_hold = np.flatnonzero(
                np.asarray(phase)[frame_indices(trajectory.time, fps)] == names.index("hold")
            )
            shown = int(in_hold[len(in_hold) // 2]) if len(in_hold) else shown
        # Turned back by the orbit up to that frame; where it looks is tracked per
        # frame (the body's centre of mass), so the held pose's view serves as start.
        view = facing_camera(humanoid, frames[shown])
        camera = view.replace(azimuth=view.azimuth - orbit_deg_per_s * shown / fps)
    return _frame_cameras(model, frames, fps, orbit_deg_per_s, camera)


def render_held_still(
    humanoid: Any, qpos: npt.ArrayLike, path: str | os.PathLike | None = None
) -> np.ndarray:
    """The still of a held pose: :func:`render_still` seen by :func:`facing_camera`
    (what ``still.png`` and ``humanoid-pose render --out *.png`` draw)."""
    return render_still(humanoid, qpos, path, camera=facing_camera(humanoid, qpos))


def render_still(
    humanoid_or_model: Any,
    qpos: npt.ArrayLike | None = None,
    path: str | os.PathLike | None = None,
    *,
    camera: Camera | None = None,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    shadows: bool = True,
) -> np.ndarray:
    """Render one picture, and save it as PNG when ``path`` is given.

    Args:
        humanoid_or_model: A ``mujoco.MjModel`` or a Humanoid (anything with ``.model``).
        qpos: (nq,) configuration; None renders the model's reference pose.
        path: Where to write a PNG (parent folders are created).
        camera: The view; by default a frontal-left camera framing the body.
        width: Image width in [px].
        height: Image height in [px].
        shadows: Render shadows.

    Returns:
        RGB uint8 array of shape (height, width, 3).

    Raises:
        RenderError: When no OpenGL backend works.
        ValueError: On a qpos of the wrong shape or with NaN.
    """
    model = _as_model(humanoid_or_model)
    with SceneRenderer(model, width, height, shadows=shadows) as renderer:
        data = renderer.data
        data.qpos[:] = model.qpos0 if qpos is None else _as_qpos(qpos, model.nq)
        mujoco.mj_forward(model, data)
        cam = camera if camera is not None else default_camera(model, data)
        image = renderer.render_data(data, cam)
    if path is not None:
        _write_png(image, Path(path))
    return image


def _write_png(image: np.ndarray, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not write_png(image, path):
        raise RenderError(f"Could not write PNG to {path}.")


def frame_indices(times: npt.ArrayLike, fps: float) -> np.ndarray:
    """Indices of the samples nearest to each video frame time.

    Args:
        times: (T,) increasing sample times in [s].
        fps: Video frame rate in [frames/s].

    Returns:
        (F,) integer indices into ``times``, one per frame from ``times[0]`` to
        ``times[-1]`` inclusive, F = floor((t_end - t_start) * fps) + 1.
    """
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"times must have shape (T,) with T >= 1. Got {t.shape}.")
    if np.any(np.diff(t) < 0):
        raise ValueError("times must be non-decreasing.")
    if not fps > 0:
        raise ValueError(f"fps must be positive. Got {fps}.")
    n = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
    wanted = t[0] + np.arange(n) / fps
    idx = np.clip(np.searchsorted(t, wanted), 1, len(t) - 1) if len(t) > 1 else np.zeros(n, int)
    if len(t) > 1:
        left_closer = (wanted - t[idx - 1]) <= (t[idx] - wanted)
        idx = np.where(left_closer, idx - 1, idx)
    return idx.astype(int)


def _trajectory_frames(trajectory: Any, nq: int, fps: float) -> np.ndarray:
    """qpos per video frame (F, nq) from a Trajectory (time, qpos) or a qpos sequence."""
    if hasattr(trajectory, "qpos") and hasattr(trajectory, "time"):
        qpos = np.asarray(trajectory.qpos, dtype=float)
        if qpos.ndim != 2 or qpos.shape[1] != nq:
            raise ValueError(f"trajectory.qpos must have shape (T, {nq}). Got {qpos.shape}.")
        qpos = qpos[frame_indices(trajectory.time, fps)]
    else:
        qpos = np.asarray(trajectory, dtype=float)
        if qpos.ndim != 2 or qpos.shape[1] != nq or len(qpos) == 0:
            raise ValueError(
                f"trajectory_or_qpos_seq must be a Trajectory or have shape (F, {nq}) with "
                f"F >= 1 (one row per frame). Got {qpos.shape}."
            )
    if not np.isfinite(qpos).all():
        raise ValueError("The trajectory contains NaN or infinite qpos values.")
    return qpos


def iter_trajectory_frames(
    humanoid: Any,
    trajectory_or_qpos_seq: Any,
    *,
    fps: float = DEFAULT_FPS,
    orbit_deg_per_s: float = 12.0,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    shadows: bool = True,
    camera: Camera | None = None,
    track: bool = True,
) -> Iterator[np.ndarray]:
    """Yield video frames one by one (bounded memory); see :func:`render_trajectory`."""
    model = _as_model(humanoid)
    frames = _trajectory_frames(trajectory_or_qpos_seq, model.nq, fps)
    cameras = _frame_cameras(model, frames, fps, orbit_deg_per_s, camera, track=track)
    yield from _iter_frames(model, frames, cameras, width, height, shadows)


def render_trajectory(
    humanoid: Any,
    trajectory_or_qpos_seq: Any,
    *,
    fps: float = DEFAULT_FPS,
    orbit_deg_per_s: float = 12.0,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    shadows: bool = True,
    camera: Camera | None = None,
    track: bool = True,
) -> np.ndarray:
    """Render a motion as video frames while the camera orbits.

    Args:
        humanoid: A Humanoid (``.model``) or a ``mujoco.MjModel``.
        trajectory_or_qpos_seq: A trajectory with ``time`` (T,) [s] and ``qpos``
            (T, nq), resampled to ``fps`` by nearest sample; or an array (F, nq)
            taken as one configuration per frame.
        fps: Frame rate in [frames/s].
        orbit_deg_per_s: Camera orbit speed about the vertical in [deg/s].
        width: Frame width in [px].
        height: Frame height in [px].
        shadows: Render shadows (about 3x slower on a CPU renderer).
        camera: Start view; by default frontal-left, framing the body.
        track: Keep the body's centre of mass in the middle (horizontally).

    Returns:
        (F, height, width, 3) uint8 frames.

    Raises:
        RenderError: When no OpenGL backend works.
        ValueError: On a trajectory of the wrong shape or with NaN.
    """
    return np.stack(
        list(
            iter_trajectory_frames(
                humanoid,
                trajectory_or_qpos_seq,
                fps=fps,
                orbit_deg_per_s=orbit_deg_per_s,
                width=width,
                height=height,
                shadows=shadows,
                camera=camera,
                track=track,
            )
        )
    )


def _configure_ffmpeg() -> None:
    # The video encoder's packages, imported only by a run that writes a video.
    import imageio_ffmpeg
    import mediapy

    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())


def write_video(
    frames: Iterable[np.ndarray] | np.ndarray,
    path: str | os.PathLike,
    fps: float = DEFAULT_FPS,
    *,
    crf: float = 20.0,
    preset: str = "medium",
) -> Path:
    """Encode frames as an MP4 (H.264, yuv420p) with the ffmpeg of ``imageio-ffmpeg``.

    Frames are streamed to ffmpeg, so a generator keeps memory bounded.

    Args:
        frames: (F, H, W, 3) uint8 array or an iterable of (H, W, 3) uint8 frames
            of one size. H.264 needs even sizes.
        path: Output file (``.mp4``); parent folders are created.
        fps: Frame rate in [frames/s].
        crf: H.264 constant rate factor (lower: better quality, larger file).
        preset: x264 speed preset ("veryfast" encodes about 2x faster than
            "medium" at the same quality, in a somewhat larger file).

    Returns:
        The path written.

    Raises:
        ValueError: No frames, frames of different shapes, or odd sizes.
        RenderError: When ffmpeg fails.
    """
    import mediapy  # Only a run that writes a video imports it (see _configure_ffmpeg).

    if not fps > 0:
        raise ValueError(f"fps must be positive. Got {fps}.")
    _configure_ffmpeg()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iterator = iter(frames)
    first = next(iterator, None)
    if first is None:
        raise ValueError("write_video needs at least one frame.")
    first = np.asarray(first)
    if first.ndim != 3 or first.shape[2] != 3 or first.dtype != np.uint8:
        raise ValueError(
            f"Frames must be uint8 of shape (H, W, 3). Got {first.dtype} {first.shape}."
        )
    shape = first.shape[:2]
    if shape[0] % 2 or shape[1] % 2:
        raise ValueError(f"H.264 needs an even frame size. Got {shape[1]}x{shape[0]}.")
    count = 0
    try:
        with mediapy.VideoWriter(
            path, shape, fps=fps, codec="h264", crf=crf, ffmpeg_args=["-preset", preset]
        ) as writer:
            for frame in _chain(first, iterator):
                frame = np.asarray(frame)
                if frame.shape[:2] != shape or frame.shape[2:] != (3,):
                    raise ValueError(
                        f"Frame {count} has shape {frame.shape}; the first had {first.shape}."
                    )
                writer.add_image(frame)
                count += 1
    except (RuntimeError, OSError, BrokenPipeError) as exc:
        raise RenderError(f"ffmpeg failed writing {path}: {exc}") from exc
    logger.info("Wrote %d frames to %s", count, path)
    return path


def _chain(first: np.ndarray, rest: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
    yield first
    yield from rest


def render_video(
    humanoid: Any,
    trajectory_or_qpos_seq: Any,
    path: str | os.PathLike,
    *,
    fps: float = DEFAULT_FPS,
    orbit_deg_per_s: float = 12.0,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    shadows: bool = True,
    camera: Camera | None = None,
) -> Path:
    """Render a motion straight into an MP4 without holding all frames in memory.

    Arguments as in :func:`render_trajectory`; returns the path written.
    """
    frames = iter_trajectory_frames(
        humanoid,
        trajectory_or_qpos_seq,
        fps=fps,
        orbit_deg_per_s=orbit_deg_per_s,
        width=width,
        height=height,
        shadows=shadows,
        camera=camera,
    )
    return write_video(frames, path, fps)


def _frame_cameras(
    model: mujoco.MjModel,
    frames: np.ndarray,
    fps: float,
    orbit_deg_per_s: float,
    camera: Camera | None,
    *,
    track: bool = True,
) -> list[Camera]:
    """The camera of every frame: orbiting about the vertical, and (``track``) keeping
    the body's centre of mass in the middle horizontally."""
    data = mujoco.MjData(model)
    data.qpos[:] = frames[0]
    mujoco.mj_forward(model, data)
    cam0 = camera if camera is not None else default_camera(model, data)
    root = _root_body(model)
    cams = []
    for i, q in enumerate(frames):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        cam = cam0.replace(azimuth=cam0.azimuth + orbit_deg_per_s * i / fps)
        if track:
            com = data.subtree_com[root]
            cam = cam.replace(lookat=(com[0], com[1], cam0.lookat[2]))
        cams.append(cam)
    return cams


def _iter_frames(
    model: mujoco.MjModel,
    frames: np.ndarray,
    cameras: list[Camera],
    width: int,
    height: int,
    shadows: bool,
    *,
    multisample: bool = True,
) -> Iterator[np.ndarray]:
    """The pictures of ``frames`` (F, nq) seen by ``cameras`` (one per frame)."""
    with SceneRenderer(model, width, height, shadows=shadows, multisample=multisample) as renderer:
        data = renderer.data
        for q, cam in zip(frames, cameras):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            yield renderer.render_data(data, cam)


def render_pose_video(
    trajectory: Any,
    path: str | os.PathLike,
    *,
    humanoid: Any | None = None,
    fps: float = DEFAULT_FPS,
    orbit_deg_per_s: float = 15.0,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    shadows: bool = False,
    camera: Camera | None = None,
) -> Path:
    """Draw a simulated motion (a balance check's trajectory) as the pose video.

    Nothing is simulated here: every frame is the trajectory's sample nearest
    its time, so the video shows exactly the motion the verdict describes. The
    camera tracks the body and orbits slowly about it. Frames are drawn without
    multisampling (twice the frame rate on a CPU renderer) and streamed into the
    encoder, so memory stays bounded.

    Args:
        trajectory: A :class:`~humanoid_pose.robot.physics.Trajectory` (or anything with
            ``time`` (T,) [s], ``qpos`` (T, nq) and ``model_name``/``model_path``).
        path: Output ``.mp4``.
        humanoid: The humanoid it was simulated on (default: loaded from the
            trajectory's model name or path).
        fps: Frame rate [frames/s].
        orbit_deg_per_s: Camera orbit speed [deg/s].
        width: Frame width [px].
        height: Frame height [px].
        shadows: Render shadows (about 3x slower on a CPU renderer).
        camera: Start view; default: the one that shows the middle of the hold from
            the front-left of the held pose (:func:`pose_video_cameras`).

    Returns:
        The MP4 written.

    Raises:
        RenderError: When no OpenGL backend works or ffmpeg fails.
        ValueError: On a trajectory of the wrong shape or with NaN.
    """
    if humanoid is None:
        name = getattr(trajectory, "model_name", "")
        humanoid = load_humanoid(name if name in MODEL_NAMES else trajectory.model_path)
    model = _as_model(humanoid)
    frames = _trajectory_frames(trajectory, model.nq, fps)
    cameras = _pose_video_cameras(humanoid, trajectory, frames, fps, orbit_deg_per_s, camera)
    # Drawn while ffmpeg (a separate process) encodes the frames before them. Mesa's
    # llvmpipe already draws on every core: worker processes made it slower here.
    # Multisampling halves the frame rate of a CPU renderer for slightly softer edges.
    stream = _iter_frames(model, frames, cameras, width, height, shadows, multisample=False)
    return write_video(stream, path, fps, preset="veryfast")


def read_video(path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """Decode a video file (e.g. one :func:`write_video` wrote) with OpenCV.

    ``mediapy.read_video`` 1.2.7 passes ``-vsync`` to ffmpeg, an option that the
    ffmpeg 9 shipped by ``imageio-ffmpeg`` no longer has, so reading goes
    through OpenCV's own decoder instead.

    Args:
        path: Video file.

    Returns:
        ``(frames, fps)``: (F, H, W, 3) uint8 RGB frames and the frame rate in [frames/s].

    Raises:
        RenderError: When the file cannot be opened or holds no frame.
    """
    import cv2  # OpenCV is heavy: imported only where a PNG is written or a video read.

    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise RenderError(f"Cannot open video {path}.")
    try:
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        frames = []
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            frames.append(frame[:, :, ::-1])
    finally:
        capture.release()
    if not frames:
        raise RenderError(f"Video {path} holds no decodable frame.")
    return np.ascontiguousarray(np.stack(frames)), fps
