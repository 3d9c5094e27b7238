"""Tests for humanoid_pose.report: every figure is a real, non-blank PNG."""

from __future__ import annotations

import base64
import re

import cv2
import numpy as np
import pytest

from humanoid_pose import report
from humanoid_pose.skeleton import mirror, normalize
from tests.utils import STANDING_2D


def _read(path):
    img = cv2.imread(str(path))
    assert img is not None, f"{path} is not a readable PNG"
    return img


def _assert_not_blank(path):
    img = _read(path)
    assert img.std() > 5.0, f"{path} looks blank"


def test_draw_skeleton_draws_on_a_copy():
    img = np.zeros((200, 120, 3), np.uint8)
    out = report.draw_skeleton(img, STANDING_2D)
    assert img.max() == 0, "input image was modified"
    assert out.shape == img.shape and (out > 0).any(axis=-1).sum() > 300
    # A NaN keypoint drops its bones instead of crashing.
    pose = STANDING_2D.copy()
    pose[6] = np.nan
    partial = report.draw_skeleton(img, pose)
    assert (partial > 0).sum() < (out > 0).sum()


def test_figures_are_written_and_not_blank(tmp_path):
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(60, 28))
    kept = np.arange(60) < 35
    paths = [
        report.plot_pca(feats, kept, tmp_path / "pca.png"),
        report.plot_silhouettes([0.4, 0.6, 0.85], [0.3, 0.2, 0.1], 0.8, tmp_path / "sil.png"),
        report.plot_level_poses([normalize(STANDING_2D)] * 4, tmp_path / "levels.png"),
        report.contact_sheet(
            [np.full((200, 120, 3), 90, np.uint8)] * 3,
            [STANDING_2D, None, STANDING_2D],
            tmp_path / "sheet.png",
            labels=["a", "b", "c"],
        ),
        report.plot_views_3d(
            np.c_[np.zeros(14), (STANDING_2D[:, 0] - 50) / 100, (170 - STANDING_2D[:, 1]) / 100],
            tmp_path / "views.png",
        ),
        report.plot_balance(
            np.linspace(0, 5, 50),
            np.ones(50),
            np.zeros(50),
            np.full(50, 0.04),
            tmp_path / "balance.png",
            height_floor=0.85,
            tilt_limit_deg=20.0,
        ),
    ]
    for p in paths:
        _assert_not_blank(p)


def test_level_poses_differ_when_poses_differ(tmp_path):
    a = report.plot_level_poses([normalize(STANDING_2D)], tmp_path / "a.png")
    moved = normalize(STANDING_2D).copy()
    moved[6] = [0.9, 0.1]  # raise the left wrist
    b = report.plot_level_poses([moved], tmp_path / "b.png")
    assert np.abs(_read(a).astype(int) - _read(b).astype(int)).sum() > 0
    c = report.plot_level_poses([mirror(normalize(STANDING_2D), 0.5)], tmp_path / "c.png")
    assert _read(c).shape == _read(a).shape


def test_report_is_self_contained(tmp_path):
    fig = report.Figure("PCA", report.plot_pca(np.eye(5, 28), np.ones(5, bool), tmp_path / "p.png"))
    content = report.ReportContent(
        title="tree pose <run>",
        summary={"images": 3, "converged": True},
        figures=[fig],
        attributions=[{"id": "x", "licence": "CC BY 2.0", "attribution": "A & B", "url": None}],
    )
    html = report.write_report(content, tmp_path / "report.html").read_text()
    assert "&lt;run&gt;" in html and "A &amp; B" in html and "CC BY 2.0" in html
    srcs = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(srcs) == 1
    assert base64.b64decode(srcs[0]) == (tmp_path / "p.png").read_bytes()
    assert 'src="http' not in html and "src='http" not in html


def test_bad_keypoints_rejected():
    with pytest.raises(ValueError):
        report.draw_skeleton(np.zeros((10, 10, 3), np.uint8), np.zeros((13, 2)))
