"""Cameras and the exact pinhole projection of the off-screen renderer.

:class:`Camera` holds MuJoCo's free-camera parameters (azimuth, elevation,
distance, look-at point, vertical field of view) and turns into a
:class:`Projection` (intrinsics and extrinsics) that maps world points to the
exact pixel where :class:`~humanoid_pose.pictures.render.SceneRenderer` draws them.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

__all__ = ["DEFAULT_WIDTH", "DEFAULT_HEIGHT", "Camera", "Projection"]

DEFAULT_WIDTH = 640
"""Default image width in [px]."""
DEFAULT_HEIGHT = 480
"""Default image height in [px]."""


def _vec3(value: npt.ArrayLike, name: str) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,). Got {arr.shape}.")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite. Got {arr.tolist()}.")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Projection:
    """A pinhole camera: world points in [m] to pixels in [px].

    Pixel coordinates follow OpenCV: x to the right, y down, the *centre* of the
    top-left pixel at (0, 0). The camera frame is OpenCV's too: x right, y down,
    z along the viewing direction.

    Attributes:
        fx: Focal length along x in [px].
        fy: Focal length along y in [px].
        cx: Principal point x in [px].
        cy: Principal point y in [px].
        rotation_world_to_camera: (3, 3) rotation R with p_cam = R p_world + t.
        translation_world_to_camera: (3,) translation t in [m].
        width: Image width in [px].
        height: Image height in [px].
    """

    fx: float
    fy: float
    cx: float
    cy: float
    rotation_world_to_camera: np.ndarray
    translation_world_to_camera: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        rot = np.array(self.rotation_world_to_camera, dtype=float)
        if rot.shape != (3, 3):
            raise ValueError(f"rotation_world_to_camera must have shape (3, 3). Got {rot.shape}.")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
            raise ValueError("rotation_world_to_camera must be a rotation matrix.")
        rot.setflags(write=False)
        object.__setattr__(self, "rotation_world_to_camera", rot)
        trans = _vec3(self.translation_world_to_camera, "translation_world_to_camera")
        object.__setattr__(self, "translation_world_to_camera", trans)
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"Focal lengths must be positive. Got fx={self.fx}, fy={self.fy}.")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"Image size must be positive. Got {self.width}x{self.height}.")

    @property
    def intrinsics(self) -> np.ndarray:
        """The (3, 3) camera matrix K in [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def extrinsics(self) -> np.ndarray:
        """The (3, 4) matrix [R | t] mapping homogeneous world points to the camera frame."""
        return np.hstack([self.rotation_world_to_camera, self.translation_world_to_camera[:, None]])

    def to_camera(self, points_world: npt.ArrayLike) -> np.ndarray:
        """World points (..., 3) in [m] to the camera frame (..., 3) in [m]."""
        pts = np.asarray(points_world, dtype=float)
        if pts.shape[-1:] != (3,):
            raise ValueError(f"points_world must have shape (..., 3). Got {pts.shape}.")
        return pts @ self.rotation_world_to_camera.T + self.translation_world_to_camera

    def project(self, points_world: npt.ArrayLike) -> np.ndarray:
        """Project world points to pixels.

        Args:
            points_world: (..., 3) in [m].

        Returns:
            (..., 2) in [px]; NaN for points on or behind the camera plane.
        """
        pc = self.to_camera(points_world)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * pc[..., 0] / z + self.cx
            v = self.fy * pc[..., 1] / z + self.cy
        out = np.stack([u, v], axis=-1)
        out[~(z > 1e-9)] = np.nan
        return out

    def in_frame(self, pixels: npt.ArrayLike) -> np.ndarray:
        """Whether pixel coordinates (..., 2) fall inside the image (NaN -> False)."""
        px = np.asarray(pixels, dtype=float)
        with np.errstate(invalid="ignore"):
            return (
                (px[..., 0] >= -0.5)
                & (px[..., 0] <= self.width - 0.5)
                & (px[..., 1] >= -0.5)
                & (px[..., 1] <= self.height - 0.5)
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (lists, floats)."""
        return {
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "rotation_world_to_camera": self.rotation_world_to_camera.tolist(),
            "translation_world_to_camera": self.translation_world_to_camera.tolist(),
            "width": int(self.width),
            "height": int(self.height),
        }


@dataclass(frozen=True)
class Camera:
    """A look-at camera with MuJoCo's free-camera parameters.

    The camera sits ``distance`` from ``lookat`` and looks at it along the
    direction (cos(el) cos(az), cos(el) sin(az), sin(el)): ``azimuth=180`` looks
    along -x, so it sees the front of a humanoid at identity orientation (which
    faces +x); ``elevation < 0`` puts the camera above ``lookat``, looking down.

    Attributes:
        azimuth: Horizontal viewing direction in [deg], MuJoCo convention.
        elevation: Vertical viewing angle in [deg]; negative looks down.
        distance: Distance from the camera to ``lookat`` in [m].
        lookat: (3,) point the camera looks at, world frame, in [m].
        fovy: Vertical field of view in [deg].
    """

    azimuth: float = 160.0
    elevation: float = -10.0
    distance: float = 4.0
    lookat: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.9]))
    fovy: float = 45.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "lookat", _vec3(self.lookat, "lookat"))
        for name in ("azimuth", "elevation", "distance", "fovy"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite. Got {value!r}.")
            object.__setattr__(self, name, value)
        if not self.distance > 0:
            raise ValueError(f"distance must be positive [m]. Got {self.distance}.")
        if not 0 < self.fovy < 180:
            raise ValueError(f"fovy must be in (0, 180) [deg]. Got {self.fovy}.")
        if not -90 < self.elevation < 90:
            raise ValueError(f"elevation must be in (-90, 90) [deg]. Got {self.elevation}.")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(
            tuple(self.lookat.tolist()) + (self.azimuth, self.elevation, self.distance, self.fovy)
        )

    def _axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        az, el = np.deg2rad(self.azimuth), np.deg2rad(self.elevation)
        forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        up = np.array([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), np.cos(el)])
        right = np.cross(forward, up)
        return forward, up, right

    @property
    def position(self) -> np.ndarray:
        """(3,) camera position in the world frame in [m]."""
        forward, _, _ = self._axes()
        return self.lookat - self.distance * forward

    @property
    def rotation_camera_to_world(self) -> np.ndarray:
        """(3, 3) rotation whose columns are the OpenCV camera axes (right, down, forward)."""
        forward, up, right = self._axes()
        return np.stack([right, -up, forward], axis=1)

    def projection(self, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT) -> Projection:
        """The pinhole model of this camera for a ``width`` x ``height`` image.

        MuJoCo's free camera has square pixels and a symmetric frustum set by
        the vertical field of view, so fy = fx = (height / 2) / tan(fovy / 2).
        """
        focal = 0.5 * height / np.tan(np.deg2rad(self.fovy) / 2.0)
        rot = self.rotation_camera_to_world.T
        return Projection(
            fx=focal,
            fy=focal,
            cx=0.5 * width - 0.5,
            cy=0.5 * height - 0.5,
            rotation_world_to_camera=rot,
            translation_world_to_camera=-rot @ self.position,
            width=int(width),
            height=int(height),
        )

    def to_mjv(self) -> mujoco.MjvCamera:
        """The equivalent ``mujoco.MjvCamera`` (free camera). ``fovy`` is not part of it."""
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.azimuth = self.azimuth
        cam.elevation = self.elevation
        cam.distance = self.distance
        cam.lookat[:] = self.lookat
        return cam

    def replace(self, **changes: Any) -> Camera:
        """A copy with some fields changed, e.g. ``cam.replace(azimuth=90)``."""
        values = {
            "azimuth": self.azimuth,
            "elevation": self.elevation,
            "distance": self.distance,
            "lookat": self.lookat,
            "fovy": self.fovy,
        }
        unknown = set(changes) - set(values)
        if unknown:
            raise TypeError(f"Unknown Camera fields {sorted(unknown)}. Fields: {sorted(values)}.")
        values.update(changes)
        return Camera(**values)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (lists, floats)."""
        return {
            "azimuth": self.azimuth,
            "elevation": self.elevation,
            "distance": self.distance,
            "lookat": self.lookat.tolist(),
            "fovy": self.fovy,
        }
