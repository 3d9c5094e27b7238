"""What a 2D pose estimator is: the detections it returns and the images it takes.

Any estimator follows :class:`PoseEstimator` and returns :class:`PoseDetection`
objects, 14 keypoints in image pixels with their confidences
(:mod:`humanoid_pose.images.estimation` has BlazePose's); the extraction stage checks each
image with :func:`validate_image` before it reaches one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from humanoid_pose.errors import EstimationError, InvalidKeypointsError
from humanoid_pose.skeleton import NUM_KEYPOINTS

__all__ = ["PoseDetection", "PoseEstimator", "validate_image", "keypoint_box"]

_MIN_IMAGE_SIDE = 16  # Smaller images hold no person BlazePose could find [px].
_MAX_IMAGE_PIXELS = 40_000_000  # Same cap as sources.base.DEFAULT_MAX_PIXELS [px].


@dataclass(frozen=True, eq=False)
class PoseDetection:
    """One person found in an image.

    Attributes:
        keypoints: (14, 2) keypoints in [px], image coordinates (x right, y down),
            in :data:`~humanoid_pose.skeleton.KEYPOINTS` order; NaN rows for
            keypoints judged missing. May lie outside the image.
        confidence: (14,) per-keypoint confidence in [0, 1].
        image_size: (width, height) of the image in [px].
        world_keypoints: (14, 3) the estimator's own 3D keypoints in [m] in the
            viewer-aligned body frame (z up, x towards the camera, y towards image
            right, origin at mid-hip), NaN where ``keypoints`` is; ``None`` when
            the estimator gives no 3D.
        score: Overall confidence of the detection in [0, 1].
        stage: How it was found: ``"full_frame"``, ``"refined"`` (full frame, then a
            crop around it), ``"tile"`` or ``"annotation"``.
    """

    keypoints: np.ndarray
    confidence: np.ndarray
    image_size: tuple[int, int]
    world_keypoints: np.ndarray | None = None
    score: float = 1.0
    stage: str = field(default="full_frame")

    def __post_init__(self) -> None:
        kp = np.array(self.keypoints, dtype=float)
        if kp.shape != (NUM_KEYPOINTS, 2):
            raise InvalidKeypointsError(
                f"keypoints must have shape ({NUM_KEYPOINTS}, 2). Got {kp.shape}."
            )
        conf = np.array(self.confidence, dtype=float)
        if conf.shape != (NUM_KEYPOINTS,):
            raise InvalidKeypointsError(
                f"confidence must have shape ({NUM_KEYPOINTS},). Got {conf.shape}."
            )
        if not np.all((conf >= 0.0) & (conf <= 1.0)):
            raise InvalidKeypointsError(f"confidence must lie in [0, 1]. Got {conf}.")
        missing = np.isnan(kp)
        if (missing[:, 0] != missing[:, 1]).any() or np.isinf(kp).any():
            raise InvalidKeypointsError(
                "keypoints must be finite, or NaN in both coordinates for a missing keypoint."
            )
        size = tuple(int(v) for v in self.image_size)
        if len(size) != 2 or min(size) <= 0:
            raise InvalidKeypointsError(
                f"image_size must be (width, height) > 0 in [px]. Got {self.image_size}."
            )
        world = self.world_keypoints
        if world is not None:
            world = np.array(world, dtype=float)
            if world.shape != (NUM_KEYPOINTS, 3):
                raise InvalidKeypointsError(
                    f"world_keypoints must have shape ({NUM_KEYPOINTS}, 3) or be None. "
                    f"Got {world.shape}."
                )
            world.setflags(write=False)
        if not 0.0 <= float(self.score) <= 1.0:
            raise InvalidKeypointsError(f"score must lie in [0, 1]. Got {self.score}.")
        kp.setflags(write=False)
        conf.setflags(write=False)
        object.__setattr__(self, "keypoints", kp)
        object.__setattr__(self, "confidence", conf)
        object.__setattr__(self, "image_size", size)
        object.__setattr__(self, "world_keypoints", world)
        object.__setattr__(self, "score", float(self.score))

    @property
    def present(self) -> np.ndarray:
        """(14,) bool: which keypoints were found."""
        return np.isfinite(self.keypoints[:, 0])


@runtime_checkable
class PoseEstimator(Protocol):
    """A 2D pose estimator that can be plugged into the extraction stage.

    ``name`` and ``version`` key the pose database: change ``version`` whenever a
    setting changes the results.
    """

    name: str
    version: str

    def estimate(self, image_rgb: np.ndarray) -> list[PoseDetection]:
        """Find the people in an RGB uint8 image of shape (H, W, 3); [] when none."""
        ...

    def close(self) -> None:
        """Release the estimator's resources."""
        ...


def validate_image(image_rgb: npt.ArrayLike, name: str = "image_rgb") -> np.ndarray:
    """Check that an image is RGB uint8 (H, W, 3) of a sensible size.

    Args:
        image_rgb: The image.
        name: Argument name for error messages.

    Returns:
        The image as a C-contiguous uint8 array (a view when it already was one).

    Raises:
        EstimationError: On a wrong type, dtype, shape or size.
    """
    if not isinstance(image_rgb, np.ndarray):
        raise EstimationError(
            f"{name} must be a numpy array of shape (H, W, 3). Got {type(image_rgb).__name__}."
        )
    if image_rgb.dtype != np.uint8:
        raise EstimationError(f"{name} must have dtype uint8. Got {image_rgb.dtype}.")
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise EstimationError(f"{name} must have shape (H, W, 3) (RGB). Got {image_rgb.shape}.")
    height, width = image_rgb.shape[:2]
    if min(height, width) < _MIN_IMAGE_SIDE:
        raise EstimationError(
            f"{name} is {width}x{height} px; both sides must be at least {_MIN_IMAGE_SIDE} px."
        )
    if height * width > _MAX_IMAGE_PIXELS:
        raise EstimationError(
            f"{name} is {width}x{height} px, over the cap of {_MAX_IMAGE_PIXELS} px."
        )
    return np.ascontiguousarray(image_rgb)


def keypoint_box(keypoints: np.ndarray) -> np.ndarray:
    """Bounding box ``(x0, y0, x1, y1)`` in [px] of a (14, 2) pose's finite keypoints."""
    finite = keypoints[np.isfinite(keypoints[:, 0])]
    return np.concatenate([finite.min(axis=0), finite.max(axis=0)])
