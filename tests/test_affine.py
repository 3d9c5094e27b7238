"""The affine (Tomasi-Kanade) factorization of the views' lift (humanoid_pose.lifting.affine).

Known answers: a non-planar 3D pose seen by scaled orthographic cameras from many
directions is recovered up to a similarity (and the depth reflection no affine view
can tell), exactly from exact views and within the noise from noisy ones; a planar
pose and fewer than 3 whole members are refused, not answered with noise.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from humanoid_pose.lifting.affine import affine_factorization, typical_residual
from humanoid_pose.lifting.metrics import pa_mpjpe
from humanoid_pose.robot.catalog import posture_keypoints


def _views(shape: np.ndarray, n: int, rng: np.random.Generator, noise: float = 0.0):
    """Scaled orthographic views (N, 14, 2) of ``shape`` (14, 3): azimuths over +-60 deg,
    elevations +-20 deg, scales 0.8-1.2, image offsets, y down."""
    out = []
    for _ in range(n):
        rot = Rotation.from_euler(
            "zx", [rng.uniform(-60, 60), rng.uniform(-20, 20)], degrees=True
        ).as_matrix()
        cam = (shape @ rot.T)[:, [1, 2]] * np.array([1.0, -1.0])  # x right, y down
        cam = cam * rng.uniform(0.8, 1.2) + rng.uniform(-0.1, 0.1, 2)
        out.append(cam + rng.normal(0.0, noise, cam.shape))
    return np.asarray(out)


def _error(found: np.ndarray, truth: np.ndarray) -> float:
    mirror = found * np.array([1.0, 1.0, -1.0])  # The depth reflection.
    return min(pa_mpjpe(found, truth), pa_mpjpe(mirror, truth))


def test_exact_views_give_the_shape_back():
    truth = posture_keypoints("warrior ii")
    views = _views(truth, 12, np.random.default_rng(0))
    shape = affine_factorization(views, np.ones(views.shape[:2], bool), floor=1e-3)
    assert shape is not None and shape.shape == (14, 3)
    assert _error(shape, truth) < 1e-9  # [m] after the similarity; measured 5e-16.


def test_noisy_views_give_the_shape_within_the_noise():
    truth = posture_keypoints("tree pose")
    rng = np.random.default_rng(1)
    views = _views(truth, 30, rng, noise=0.01)  # 1 cm per coordinate, a 1.7 m body.
    shape = affine_factorization(views, np.ones(views.shape[:2], bool), floor=0.01)
    # Measured 4.8 mm for this seed; 15 mm bound (three times).
    assert shape is not None and _error(shape, truth) < 0.015


def test_a_planar_pose_or_too_few_whole_members_is_refused():
    flat = posture_keypoints("t-pose") * np.array([0.0, 1.0, 1.0])  # Every keypoint at x = 0.
    views = _views(flat, 12, np.random.default_rng(2))
    assert affine_factorization(views, np.ones(views.shape[:2], bool), floor=1e-3) is None
    truth = posture_keypoints("warrior ii")
    views = _views(truth, 12, np.random.default_rng(3))
    mask = np.ones(views.shape[:2], bool)
    mask[2:, 0] = False  # Only two members show every keypoint.
    assert affine_factorization(views, mask, floor=1e-3) is None


def test_typical_residual_is_the_median_of_the_members_in_play_with_a_floor():
    residual = np.array([0.01, 0.02, 0.03, 0.5, np.nan, 9.0])
    prior = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])  # The last one is left out.
    assert typical_residual(residual, prior, floor=0.001) == 0.025
    assert typical_residual(residual, prior, floor=0.2) == 0.2
