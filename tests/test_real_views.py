"""Lifting real photos of a real person, against cameras the lift is not shown.

Data: ``tests/data/pose2sim_views.npz`` (``tests/real_views.py``, made by
``benchmarks/make_real_views.py`` from the Pose2Sim demo, BSD-3-Clause, licence
beside it): BlazePose 2D of one person seen at the same instant by four
calibrated cameras, 18 frames. The truth of a lift is the triangulation of the
cameras it is not given. Figures of every method and camera pair:
``benchmarks/bench_real_views.py`` and ``docs/lifting_views.md``.
"""

from __future__ import annotations

import numpy as np
import pytest

from humanoid_pose import lifting
from tests import real_views as rv


@pytest.fixture(scope="module")
def real():
    return rv.RealViews.load()


def test_the_calibration_triangulates_the_detections(real):
    data, cams, und = real.data, real.cameras, real.undistorted
    # Known answer: points projected through the calibrated cameras come back exactly.
    rng = np.random.default_rng(0)
    X = rng.normal([0.0, 0.0, 1.0], 0.4, (14, 3))
    projected = {}
    for c, cam in enumerate(cams):
        x = np.c_[X, np.ones(14)] @ cam.projection.T
        assert (x[:, 2] > 0).all()  # The room is in front of every camera.
        projected[c] = x[:, :2] / x[:, 2:]
    got, err = rv.triangulate(projected, cams)
    assert np.abs(got - X).max() < 1e-6 and err < 1e-6
    # The shipped frames: the four cameras agree within BlazePose's error (15 px, about
    # 2 % of the person's 550-780 px keypoint height), as recorded when they were kept.
    for k in range(und.shape[1]):
        _, err = rv.triangulate({c: und[c, k] for c in range(len(cams))}, cams)
        assert err == pytest.approx(data["triangulation_error"][k], abs=1e-6)
        assert err < 15.0


@pytest.mark.slow
def test_two_real_photos_lift_better_than_one(real):
    """cam01 and cam02, about 48 deg apart seen from the body (like a cluster's photos),
    against the triangulation of cam03 and cam04. Measured: 51.9 mm mean (median 41,
    worst 148: frame 13, the photos' azimuths mirrored), each photo's single-view lift 86.5, the
    flat guess 94.7; azimuth of each photo within 5 deg (median), the angle between
    the two within 6 deg."""
    pair, rest = [0, 1], (2, 3)
    uv, sizes = real.keypoints, real.data["image_size"][pair]
    views, flat, az_err, angle_err = [], [], [], []
    for k in range(uv.shape[1]):
        gt = real.truth(k, rest)
        res = lifting.lift_views(uv[pair, k], noise=0.01, image_size=sizes)
        views.append(rv.pa_mpjpe_mm(res.keypoints, gt))
        flat.append(np.mean([rv.pa_mpjpe_mm(lifting.flat_lift(uv[c, k]), gt) for c in pair]))
        true_az = real.azimuth[pair, k]
        az_err += [abs(rv.angle_difference(a, t)) for a, t in zip(res.members.azimuth, true_az)]
        est_angle = res.members.azimuth[1] - res.members.azimuth[0]
        angle_err.append(abs(rv.angle_difference(est_angle, true_az[1] - true_az[0])))
    assert np.mean(views) <= 60.0, np.round(views)
    assert np.mean(views) <= np.mean(flat) - 30.0, (np.mean(views), np.mean(flat))
    assert np.median(az_err) <= 15.0 and np.median(angle_err) <= 15.0, (az_err, angle_err)


def test_blazepose_labels_seen_from_behind_are_swapped_back(real):
    # The cameras' agreement swaps cam02's labels in some frames (as the hand-checked
    # real_people photo pose2sim_cam02_1 shows BlazePose doing), never the anchor's.
    data = real.data
    assert not data["swapped"][0].any() and data["swapped"].any()
    # With the labels as detected, those frames triangulate worse.
    cams, keypoints = real.cameras, data["keypoints"]
    for k in np.flatnonzero(data["swapped"].any(axis=0)):
        as_detected = {c: rv.undistort(keypoints[c, k], cams[c]) for c in range(len(cams))}
        assert rv.triangulate(as_detected, cams)[1] > data["triangulation_error"][k]


def test_shipped_data_carries_its_licence():
    text = rv.REAL_VIEWS.with_name("pose2sim_views_LICENSE.txt").read_text()
    assert "Redistribution and use in source and binary forms" in text
