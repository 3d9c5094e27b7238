"""Tests for humanoid_pose.run.html: each figure draws its data where its axes say."""

from __future__ import annotations

import base64
import dataclasses
import re

import cv2
import numpy as np
import pytest

from humanoid_pose.pictures.figures import (
    contact_sheet,
    draw_skeleton,
    plot_balance,
    plot_level_poses,
    plot_pca,
    plot_purity,
    plot_silhouettes,
    plot_views_3d,
)
from humanoid_pose.run import html as report
from humanoid_pose.skeleton import mirror, normalize
from tests.utils import STANDING_2D


def _read(path):
    img = cv2.imread(str(path))
    assert img is not None, f"{path} is not a readable PNG"
    return img


# Colours the figures draw with (RGB, 0-255): report's bone colours and matplotlib's.
_LEFT, _RIGHT, _CENTRE = (38, 115, 242), (242, 89, 38), (51, 178, 76)
_TAB_BLUE, _TAB_ORANGE, _RED = (31, 119, 180), (255, 127, 14), (255, 0, 0)


def _rgb(path) -> np.ndarray:
    return _read(path)[:, :, ::-1].astype(int)


def _where(img, colour, tol=30):
    """(y, x) of the pixels within ``tol`` grey levels of ``colour``."""
    return np.nonzero(np.abs(img - colour).max(axis=-1) <= tol)


def _axes_frames(img):
    """Pixel rows and columns of the axes' black frames (spines), top to bottom."""
    dark = img.max(axis=-1) < 80
    rows = np.flatnonzero(dark.sum(axis=1) > 0.2 * img.shape[1])
    top, bottom = rows.min(), rows.max()
    cols = np.flatnonzero(dark[top : bottom + 1].mean(axis=0) > 0.9)
    return rows, cols


def test_silhouette_figure_draws_the_values_where_the_axes_say(tmp_path):
    """Known answer: the y axis is fixed to [-1, 1], so each plotted value has a pixel
    row: the threshold line and the first and last markers of both curves sit there
    (within 3 px, a marker's radius)."""
    img = _rgb(plot_silhouettes([0.4, 0.6, 0.85], [0.3, 0.2, 0.1], 0.8, tmp_path / "s.png"))
    rows, _ = _axes_frames(img)
    top, bottom = rows.min(), rows.max()

    def row(value):
        return top + (1.0 - value) / 2.0 * (bottom - top)

    assert np.min(np.abs(rows - row(0.8))) <= 1.0, "threshold line"
    for colour, (first, last) in ((_TAB_BLUE, (0.4, 0.85)), (_TAB_ORANGE, (0.3, 0.1))):
        ys, xs = _where(img, colour)
        ys, xs = ys[ys < row(0.0)], xs[ys < row(0.0)]  # The curves, not the legend below.
        for end, value in ((xs <= xs.min() + 6, first), (xs >= xs.max() - 6, last)):
            assert abs(np.median(ys[end]) - row(value)) <= 3.0, (colour, value)


def test_purity_figure_draws_the_values_where_the_axes_say(tmp_path):
    """Known answer: the y axis is fixed to [0, 1.05]; the first and last markers of
    the purity (blue) and recall (orange) curves and the final cluster's hollow
    markers after them sit at their values' pixel rows (within 3 px)."""
    img = _rgb(
        plot_purity([0.6, 0.8, 0.9], [0.95, 0.85, 0.7], tmp_path / "p.png", final=(0.5, 1.0))
    )
    rows, _ = _axes_frames(img)
    top, bottom = rows.min(), rows.max()

    def row(value):
        return top + (1.05 - value) / 1.05 * (bottom - top)

    for colour, (first, last) in ((_TAB_BLUE, (0.6, 0.5)), (_TAB_ORANGE, (0.95, 1.0))):
        ys, xs = _where(img, colour)
        ys, xs = ys[ys < row(0.35)], xs[ys < row(0.35)]  # The curves, not the legend.
        for end, value in ((xs <= xs.min() + 6, first), (xs >= xs.max() - 4, last)):
            assert abs(np.median(ys[end]) - row(value)) <= 3.0, (colour, value)


def test_balance_figure_puts_each_curve_on_its_side_of_its_limit(tmp_path):
    """Torso height 1.0 m over a 0.85 m fall line, tilt 0 under a 20 deg limit, CoM
    margin 4 cm over the 0 line: in each of the three panels the blue curve is a flat
    line on the right side of the red limit line."""
    img = _rgb(
        plot_balance(
            np.linspace(0, 5, 50),
            np.ones(50),
            np.zeros(50),
            np.full(50, 0.04),
            tmp_path / "balance.png",
            height_floor=0.85,
            tilt_limit_deg=20.0,
        )
    )
    rows, cols = _axes_frames(img)
    assert len(rows) == 6, f"three panels expected, frame rows {rows}"
    blue_ys, blue_xs = _where(img, _TAB_BLUE)
    red_ys, _ = _where(img, _RED, tol=60)
    for (top, bottom), curve_above in zip(rows.reshape(3, 2), (True, False, True)):
        inside = (blue_ys > top) & (blue_ys < bottom)
        assert np.ptp(blue_ys[inside]) <= 3, "a constant is a flat line"
        assert np.ptp(blue_xs[inside]) > 0.8 * (cols.max() - cols.min()), "over all the time"
        red = red_ys[(red_ys > top) & (red_ys < bottom)]
        assert red.size, "limit line"
        assert (np.median(blue_ys[inside]) < np.median(red)) == curve_above


def test_level_poses_draw_the_skeleton_as_it_is(tmp_path):
    """A frontal standing pose: the person's left bones (blue) right of the centre
    line (green), the right bones (red) left of it; the body taller than wide."""
    img = _rgb(plot_level_poses([normalize(STANDING_2D)], tmp_path / "levels.png"))
    x = {name: _where(img, c)[1] for name, c in (("l", _LEFT), ("r", _RIGHT), ("c", _CENTRE))}
    assert np.median(x["r"]) + 5 < np.median(x["c"]) < np.median(x["l"]) - 5
    ys = np.concatenate([_where(img, c)[0] for c in (_LEFT, _RIGHT)])
    assert np.ptp(ys) > 2.5 * np.ptp(np.concatenate([x["l"], x["r"]]))  # 165 x 32 [px].


def test_views_figure_shows_the_three_views(tmp_path):
    """A flat frontal skeleton (all x = 0): from the front it is the pose (left bones
    on the image right), from the side a vertical line, from above a horizontal one
    with the left on the image left."""
    pose = np.c_[np.zeros(14), (STANDING_2D[:, 0] - 50) / 100, (170 - STANDING_2D[:, 1]) / 100]
    img = _rgb(plot_views_3d(pose, tmp_path / "views.png"))
    _, cols = _axes_frames(img)
    assert len(cols) == 6, f"three panels expected, frame columns {cols}"
    panels = cols.reshape(3, 2)
    pts = {name: _where(img, c) for name, c in (("l", _LEFT), ("r", _RIGHT), ("c", _CENTRE))}

    def in_panel(k, name):
        ys, xs = pts[name]
        keep = (xs > panels[k, 0]) & (xs < panels[k, 1])
        return ys[keep], xs[keep]

    front = {name: in_panel(0, name)[1] for name in pts}
    assert np.median(front["r"]) + 5 < np.median(front["c"]) < np.median(front["l"]) - 5
    side = np.concatenate([in_panel(1, name)[1] for name in pts])
    assert side.size and np.ptp(side) <= 6  # x = 0 everywhere: one vertical line.
    top_ys = np.concatenate([in_panel(2, name)[0] for name in pts])
    assert top_ys.size and np.ptp(top_ys) <= 6
    assert np.median(in_panel(2, "l")[1]) < np.median(in_panel(2, "r")[1])


def test_pca_figure_colours_the_kept_poses(tmp_path):
    """Two far-apart groups of features: whichever group is kept is drawn blue, so
    keeping the other one moves the blue points across the figure."""
    rng = np.random.default_rng(0)
    feats = rng.normal(0.0, 0.2, (60, 28))
    feats[:30, 0] += 4.0
    feats[30:, 0] -= 4.0
    first = np.arange(60) < 30
    centres = []
    for k, kept in enumerate((first, ~first)):
        img = _rgb(plot_pca(feats, kept, tmp_path / f"pca{k}.png"))
        bluish = (img[..., 2] - img[..., 0] > 40) & (img[..., 2] > 150)
        bluish[: img.shape[0] // 6, : img.shape[1] // 3] = False  # The legend.
        ys, xs = np.nonzero(bluish)
        assert xs.size > 100, "kept points drawn"
        centres.append(np.array([xs.mean(), ys.mean()]))
    assert np.linalg.norm(centres[0] - centres[1]) > 100


def test_contact_sheet_marks_the_keypoints_where_they_are(tmp_path):
    """Each thumbnail is its image scaled to the tile, with white joint marks at the
    scaled keypoints; the one without keypoints is the plain image."""
    path = contact_sheet(
        [np.full((200, 120, 3), 90, np.uint8)] * 3,
        [STANDING_2D, None, STANDING_2D],
        tmp_path / "sheet.png",
        labels=["a", "b", "c"],
    )
    img = _rgb(path)
    assert img.shape == (160, 480, 3)
    scale, x0 = 160 / 200, (160 - 96) // 2  # 200 x 120 -> 160 x 96, centred in the tile.
    for tile in (0, 2):
        for x, y in STANDING_2D * scale + [x0 + 160 * tile, 0]:
            patch = img[int(y) - 1 : int(y) + 2, int(x) - 1 : int(x) + 2]
            assert patch.min(axis=-1).max() > 200, (tile, x, y)  # A white mark.
    plain = img[:140, 160 + x0 : 160 + x0 + 96]  # Above its label.
    assert (plain == 90).all()
    assert (img[:140, 160 : 160 + x0] == 255).all()  # The sheet's white margin.


def test_level_poses_differ_when_poses_differ(tmp_path):
    a = plot_level_poses([normalize(STANDING_2D)], tmp_path / "a.png")
    moved = normalize(STANDING_2D).copy()
    moved[6] = [0.9, 0.1]  # raise the left wrist
    b = plot_level_poses([moved], tmp_path / "b.png")
    assert np.abs(_read(a).astype(int) - _read(b).astype(int)).sum() > 0
    c = plot_level_poses([mirror(normalize(STANDING_2D), 0.5)], tmp_path / "c.png")
    assert _read(c).shape == _read(a).shape


def test_report_is_self_contained(tmp_path):
    fig = report.Figure("PCA", plot_pca(np.eye(5, 28), np.ones(5, bool), tmp_path / "p.png"))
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
        draw_skeleton(np.zeros((10, 10, 3), np.uint8), np.zeros((13, 2)))


@pytest.mark.parametrize(
    "url",
    [
        "javascript:alert(document.cookie)",
        " JaVaScRiPt:alert(1)",
        "java\tscript:alert(1)",
        "data:text/html;base64,PHNjcmlwdD5hbGVydCgxKTwvc2NyaXB0Pg==",
        "vbscript:msgbox(1)",
        "//evil.example/x.png",
        "file:///etc/passwd",
        "http:no-host",
    ],
)
def test_only_http_urls_become_links(tmp_path, url):
    """Issue 15, point 8: a source's URL (COCO's coco_url, a licence URL) that is not
    http(s) is shown as text, never as a live link; an http(s) one is a link."""
    content = report.ReportContent(
        title="t",
        attributions=[
            {"id": "bad", "licence": "CC0", "attribution": "x", "url": url},
            {"id": "good", "licence": "CC0", "attribution": "y", "url": "https://example.org/a"},
        ],
    )
    html = report.write_report(content, tmp_path / "report.html").read_text()
    hrefs = re.findall(r"href=['\"]([^'\"]*)['\"]", html)
    assert hrefs == ["https://example.org/a"], hrefs
    assert "<a " not in html.split("bad:")[1].split("</li>")[0]


def test_figures_and_report_replace_planted_links(tmp_path):
    """Issue 15, point 1: a symlink at a figure's or the report's name is replaced by
    the new file; the file it pointed at keeps its bytes."""
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"precious")
    for name in ("p.png", "sheet.png", "report.html"):
        (tmp_path / name).symlink_to(victim)
    fig = report.Figure("PCA", plot_pca(np.eye(5, 28), np.ones(5, bool), tmp_path / "p.png"))
    contact_sheet([np.zeros((20, 20, 3), np.uint8)], [None], tmp_path / "sheet.png")
    report.write_report(report.ReportContent(title="t", figures=[fig]), tmp_path / "report.html")
    assert victim.read_bytes() == b"precious"
    for name in ("p.png", "sheet.png", "report.html"):
        assert not (tmp_path / name).is_symlink(), name
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["p.png", "sheet.png", "report.html", "victim.txt"]
    )  # No temporary file left behind.


def test_a_linked_figure_is_not_embedded(tmp_path):
    secret = tmp_path / "secret.png"
    plot_pca(np.eye(5, 28), np.ones(5, bool), secret)
    (tmp_path / "fig.png").symlink_to(secret)
    content = report.ReportContent(title="t", figures=[report.Figure("F", tmp_path / "fig.png")])
    html = report.write_report(content, tmp_path / "report.html").read_text()
    assert "base64" not in html


def _run_with_balance(**balance):
    from humanoid_pose.run.learned import LearnedPose
    from humanoid_pose.run.records import SavedBalance

    fields = {"upright": True, "fell_at": None, "fell_phase": None, "phases": (),
              "repaired": False, "duration": 12.0, "document": {"hold_duration": 5.0}}  # fmt: skip
    fields.update(balance)
    return LearnedPose(
        query="warrior ii", source="t", seed=0, threshold=0.8, model="humanoid",
        converged=True, reason="converged", balance=SavedBalance(**fields),
    )  # fmt: skip


def test_the_verdict_in_one_sentence():
    from humanoid_pose.run.report import verdict_sentence

    assert verdict_sentence(_run_with_balance()) == (
        "Moved into the pose from standing and held it for 5 s."
    )
    fell = _run_with_balance(
        upright=False, fell_at=5.01, fell_phase="land",
        document={"hold_duration": 5.0, "repair": {"attempted": True}},
    )  # fmt: skip
    assert verdict_sentence(fell) == (
        "Fell 5.0 s into the motion from standing, while landing the step (no posture "
        "change within 80 mm of the lifted pose held either)."
    )
    repaired = _run_with_balance(
        repaired=True,
        document={
            "hold_duration": 3.0,
            "repair": {
                "attempted": True,
                "reason": "fell at 5.01 s in phase 'land'",
                "description": "posture changed: feet 30 % nearer their hips.",
            },
        },
    )
    assert verdict_sentence(repaired) == (
        "Moved into the pose from standing and held it for 3 s, after a repair: the pose "
        "as lifted fell at 5.01 s in phase 'land'; posture changed: feet 30 % nearer their hips."
    )
    nothing = dataclasses.replace(
        _run_with_balance(), converged=False, reason="no cluster reached silhouette 0.8"
    )
    assert verdict_sentence(nothing) == (
        "No consistent pose was found in the images: no cluster reached silhouette 0.8."
    )


def test_figures_leave_the_callers_matplotlib_backend_alone(tmp_path):
    """A notebook user's backend stays theirs: the figures draw on the Agg canvas
    without pyplot (seen failing when they called matplotlib.use("Agg"))."""
    import subprocess
    import sys

    code = (
        "import sys, matplotlib; matplotlib.use('svg');"
        "from humanoid_pose.pictures.figures import plot_silhouettes;"
        f"plot_silhouettes([0.5, 0.7], [0.3, 0.2], 0.8, {str(tmp_path / 's.png')!r});"
        "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend();"
        "assert 'matplotlib.pyplot' not in sys.modules"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "s.png").stat().st_size > 1000
