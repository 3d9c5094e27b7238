"""The humanoid skeleton fit of the views' lift (humanoid_pose.lifting.skeleton_fit), alone.

Known answers: fitted in 3D to a catalog posture's own keypoints, the skeleton finds
them again; the upright-photo prior is zero for a level camera in front of the body at
its height and grows with roll, elevation and azimuth as documented; its Jacobian is
the derivative of its residuals (central differences). (The keypoint Jacobian against
differences and the bundle adjustment against scipy are in test_lifting_views.py.)
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from humanoid_pose.lifting.metrics import pa_mpjpe
from humanoid_pose.lifting.skeleton_fit import (
    HumanoidViewsFit,
    nearest_corpus_joints,
    upright_prior,
)
from humanoid_pose.robot.catalog import posture_keypoints
from humanoid_pose.robot.model import load_humanoid

# Body -> camera of a camera in front of the body (body +x towards it), level, at its
# height: camera x = body -y (image right is the body's right), camera y = -z (down),
# camera z (the optical axis) = -x.
_FRONT = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


@pytest.mark.parametrize("posture", ["warrior ii", "tree pose"])
def test_fit_3d_finds_a_catalog_posture_again(posture):
    """From the neutral stance and the motion corpus's nearest configurations, as the
    views' lift starts it (from neutral alone the tree pose's bent leg is a local
    minimum 122 mm away)."""
    h = load_humanoid()
    fit = HumanoidViewsFit(h, 0.01)
    target = posture_keypoints(posture)
    starts = [fit.q0, *nearest_corpus_joints(h, target, 4)]
    params, cost = min(
        (fit.fit_3d(target, fit.start(q, target)) for q in starts), key=lambda f: f[1]
    )
    # Measured 0.8 mm (warrior II) and 1.2 mm (tree pose); 10 mm bound.
    error = pa_mpjpe(fit.keypoints(params), target)
    assert error < 0.010, error
    assert np.isfinite(cost)


def test_upright_prior_is_zero_for_a_level_frontal_camera_and_grows_off_it():
    rot = np.stack([_FRONT] * 4)
    turns = [
        Rotation.identity(),
        Rotation.from_euler("z", 10, degrees=True),  # roll about the optical axis
        Rotation.from_euler("x", 20, degrees=True),  # pitch: seen from above or below
        Rotation.from_euler("y", 40, degrees=True),  # yaw: seen from the side
    ]
    rot = np.stack([t.as_matrix() @ _FRONT for t in turns])
    res, _ = upright_prior(rot, np.ones(4))
    np.testing.assert_allclose(res[0], 0.0, atol=1e-12)
    assert abs(res[1, 0]) > 0 and np.allclose(res[1, 1:], 0.0, atol=1e-12)  # roll only
    assert abs(res[2, 1]) > 0  # elevation
    assert abs(res[3, 2]) > 0 and abs(res[3, 0]) < 1e-12  # azimuth, no roll
    res_off, jac_off = upright_prior(rot, np.zeros(4))
    assert not res_off.any() and not jac_off.any()  # Inactive members: no prior.


def test_upright_prior_jacobian_is_its_derivative():
    """Columns 0-2: a rotation increment w applied as R exp([w]x), as the bundle
    adjustment steps; columns 3-5 (scale and offset) do not move it."""
    rng = np.random.default_rng(0)
    rot = np.stack([Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ _FRONT])
    res, jac = upright_prior(rot, np.ones(1))
    eps = 1e-6
    for k in range(3):
        w = np.zeros(3)
        w[k] = eps
        plus = upright_prior(rot @ Rotation.from_rotvec(w).as_matrix(), np.ones(1))[0]
        minus = upright_prior(rot @ Rotation.from_rotvec(-w).as_matrix(), np.ones(1))[0]
        np.testing.assert_allclose(jac[0, :, k], (plus - minus)[0] / (2 * eps), atol=1e-6)
    assert not jac[0, :, 3:].any()
