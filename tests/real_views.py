"""Real photos of a real person from four calibrated cameras (the Pose2Sim demo).

The PyPI package ``pose2sim`` 0.10.49 (BSD-3-Clause) ships a demo,
``Pose2Sim/Demo_SinglePerson``: four videos (1.7 s at 60 frames/s, 1080 or 1088 x
1920 px) of one person moving in a motion-capture room, and the cameras'
calibration (``calibration/Calib.qca.txt``, a Qualisys file: intrinsics in 1/64
px, each camera's position [mm] and orientation). It is the one source here of
the same instant seen from several calibrated viewpoints, so it gives 3D truth
the lifting never made: the keypoints triangulated from the cameras it is not
shown.

* :func:`find_pose2sim_wheel`, :func:`read_calibration`, :func:`video_frames`:
  the wheel, its calibration, its frames (only files are read; pose2sim is never
  installed);
* :func:`detect`: BlazePose 2D keypoints (and BlazePose's own 3D) of every frame;
* :func:`synchronize`, :func:`consistent_labels`, :func:`triangulate`: the
  frame offsets between the videos, the left/right labels the cameras agree on,
  and the linear (DLT) triangulation of undistorted keypoints;
* :func:`true_view_angles`: where each camera stood, seen from the body;
* :class:`RealViews`: the shipped frames with the labels the cameras agree on,
  and their truth for any set of cameras.

``benchmarks/make_real_views.py`` keeps the detections of the frames the
cameras agree on in ``tests/data/pose2sim_views.npz`` (with the licence beside
it), so the tests need no wheel; ``benchmarks/bench_real_views.py`` measures the
lifts on them. Import as ``from tests import real_views`` (the repository root on
``sys.path``; the benchmarks put it there).
"""

from __future__ import annotations

import itertools
import os
import re
import subprocess
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from humanoid_pose.lifting import canonicalize
from humanoid_pose.skeleton import MIRROR_PERMUTATION, NUM_KEYPOINTS
from tests.bodies import find_wheel

__all__ = [
    "CAMERAS",
    "DEMO",
    "REAL_VIEWS",
    "WHEEL_ENV",
    "CalibratedCamera",
    "RealViews",
    "angle_difference",
    "consistent_labels",
    "detect",
    "find_pose2sim_wheel",
    "load_real_views",
    "pa_mpjpe_mm",
    "read_calibration",
    "synchronize",
    "triangulate",
    "true_view_angles",
    "undistort",
    "video_frames",
]

WHEEL_ENV = "HUMANOID_POSE_POSE2SIM_WHEEL"
"""Environment variable naming the pose2sim wheel (or a folder holding it)."""
DEMO = "Pose2Sim/Demo_SinglePerson"
CAMERAS = ("cam01", "cam02", "cam03", "cam04")
REAL_VIEWS = Path(__file__).resolve().parents[1] / "tests" / "data" / "pose2sim_views.npz"
"""The kept frames (:func:`load_real_views`), made by ``make_real_views.py``."""

_PIP_HINT = "pip download --no-deps pose2sim==0.10.49 -d DIR"
_QUALISYS_SUBPIXELS = 64.0  # Qualisys writes intrinsics in 1/64 px.
# Qualisys' camera frame has y and z the other way round from OpenCV's (x right, y
# down, z along the optical axis): found by triangulating the demo's detections,
# the only one of the 8 conventions with a reprojection error of a few pixels.
_QUALISYS_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CalibratedCamera:
    """One calibrated camera, OpenCV conventions.

    Attributes:
        name: ``"cam01"`` ...
        matrix: (3, 3) intrinsic matrix [px].
        distortion: (5,) OpenCV distortion coefficients (k1, k2, p1, p2, k3).
        rotation: (3, 3) world -> camera.
        centre: (3,) camera centre in the world frame [m] (z up).
    """

    name: str
    matrix: np.ndarray
    distortion: np.ndarray
    rotation: np.ndarray
    centre: np.ndarray

    @property
    def projection(self) -> np.ndarray:
        """(3, 4) projection matrix of undistorted pixels."""
        return self.matrix @ np.c_[self.rotation, -self.rotation @ self.centre]


def find_pose2sim_wheel(wheel: str | os.PathLike | None = None) -> Path:
    """Locate pose2sim's wheel: ``wheel``, :data:`WHEEL_ENV`, ``/tmp/p2s``, pip's cache
    (:func:`bodies.find_wheel`)."""
    return find_wheel("pose2sim", wheel, WHEEL_ENV, "/tmp/p2s", f"about 50 MB: `{_PIP_HINT}`")


def read_calibration(wheel: Path) -> list[CalibratedCamera]:
    """The four cameras of the demo's Qualisys calibration."""
    with zipfile.ZipFile(wheel) as zf:
        text = zf.read(f"{DEMO}/calibration/Calib.qca.txt").decode("ascii")
    cams = []
    for block in re.findall(r"<camera .*?</camera>", text, re.S):
        name = re.search(r'serial="(\w+)"', block).group(1)

        t, i = _attributes(block, "transform"), _attributes(block, "intrinsic")
        orientation = np.array([[t[f"r{r}{c}"] for c in (1, 2, 3)] for r in (1, 2, 3)])
        s = _QUALISYS_SUBPIXELS
        matrix = np.array(
            [
                [i["focalLengthU"] / s, 0.0, i["centerPointU"] / s],
                [0.0, i["focalLengthV"] / s, i["centerPointV"] / s],
                [0.0, 0.0, 1.0],
            ]
        )
        distortion = np.array(
            [
                i["radialDistortion1"],
                i["radialDistortion2"],
                i["tangentalDistortion1"],
                i["tangentalDistortion2"],
                i["radialDistortion3"],
            ]
        )
        centre = np.array([t["x"], t["y"], t["z"]]) / 1000.0
        cams.append(
            CalibratedCamera(name, matrix, distortion, _QUALISYS_TO_OPENCV @ orientation, centre)
        )
    return sorted(cams, key=lambda c: c.name)


def _attributes(block: str, tag: str) -> dict[str, float]:
    body = re.search(rf"<{tag} ([^/]*)/>", block).group(1)
    return {k: float(v) for k, v in re.findall(r'(\w+)="([-\d.eE+]+)"', body)}


def video_frames(wheel: Path, camera: str) -> list[np.ndarray]:
    """Every frame (RGB, H x W x 3) of one camera's video, through imageio-ffmpeg's ffmpeg."""
    import cv2
    import imageio_ffmpeg

    with tempfile.TemporaryDirectory() as tmp, zipfile.ZipFile(wheel) as zf:
        video = Path(tmp) / f"{camera}.mp4"
        video.write_bytes(zf.read(f"{DEMO}/videos/{camera}.mp4"))
        subprocess.run(
            [imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-i", str(video),
             "-fps_mode", "passthrough", str(Path(tmp) / "f_%04d.png")],
            check=True,
        )  # fmt: skip
        return [
            cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
            for p in sorted(Path(tmp).glob("f_*.png"))
        ]


def detect(frames: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """BlazePose on each frame: (F, 14, 2) keypoints [px], (F, 14, 3) its own 3D [m]
    (NaN where no person was found) and the (width, height) [px]."""
    from humanoid_pose.images.estimation import BlazePoseEstimator

    uv = np.full((len(frames), NUM_KEYPOINTS, 2), np.nan)
    world = np.full((len(frames), NUM_KEYPOINTS, 3), np.nan)
    with BlazePoseEstimator() as estimator:
        for f, frame in enumerate(frames):
            found = estimator.estimate(frame)
            if found:
                best = max(found, key=lambda d: d.score)
                uv[f] = best.keypoints
                if best.world_keypoints is not None:
                    world[f] = best.world_keypoints
    height, width = frames[0].shape[:2]
    return uv, world, (width, height)


def undistort(uv: np.ndarray, camera: CalibratedCamera) -> np.ndarray:
    """(14, 2) [px] -> the same keypoints without lens distortion [px]; NaN kept."""
    import cv2

    out = np.full_like(uv, np.nan)
    ok = np.isfinite(uv).all(axis=1)
    if ok.any():
        pts = np.ascontiguousarray(uv[ok].reshape(-1, 1, 2))
        out[ok] = cv2.undistortPoints(
            pts, camera.matrix, camera.distortion, P=camera.matrix
        ).reshape(-1, 2)
    return out


def triangulate(
    points: dict[int, np.ndarray], cameras: list[CalibratedCamera]
) -> tuple[np.ndarray, float]:
    """DLT triangulation of each keypoint seen (undistorted) by at least 2 cameras.

    Args:
        points: Camera index -> (14, 2) undistorted keypoints [px], NaN if missing.
        cameras: All cameras (indexed by the keys of ``points``).

    Returns:
        ``(X, error)``: (14, 3) world points [m] (NaN where fewer than 2 cameras saw
        the keypoint) and the median reprojection error [px] over the cameras used.
    """
    X = np.full((NUM_KEYPOINTS, 3), np.nan)
    for k in range(NUM_KEYPOINTS):
        rows = []
        for c, uv in points.items():
            if np.isfinite(uv[k]).all():
                P = cameras[c].projection
                rows += [uv[k, 0] * P[2] - P[0], uv[k, 1] * P[2] - P[1]]
        if len(rows) >= 4:
            h = np.linalg.svd(np.array(rows))[2][-1]
            X[k] = h[:3] / h[3]
    errors = []
    for c, uv in points.items():
        x = np.c_[X, np.ones(NUM_KEYPOINTS)] @ cameras[c].projection.T
        errors.append(np.linalg.norm(x[:, :2] / x[:, 2:] - uv, axis=1))
    err = np.concatenate(errors)
    return X, float(np.nanmedian(err)) if np.isfinite(err).any() else float("inf")


def synchronize(
    uv: np.ndarray, cameras: list[CalibratedCamera], reference: int, span: int = 8
) -> np.ndarray:
    """Frame offset of each video against ``reference`` (frame f there is f + offset here).

    The offset minimizing the two-camera reprojection error of the triangulated
    keypoints over the middle of the clip. ``uv``: (C, F, 14, 2) [px].
    """
    n = uv.shape[1]
    frames = range(span + 5, n - span - 5, 2)
    und = [[undistort(u, cam) for u in uv[c]] for c, cam in enumerate(cameras)]
    offsets = np.zeros(len(cameras), dtype=int)
    for c in range(len(cameras)):
        if c == reference:
            continue
        cost = {}
        for d in range(-span, span + 1):
            errs = [
                triangulate({reference: und[reference][f], c: und[c][f + d]}, cameras)[1]
                for f in frames
            ]
            cost[d] = np.nanmedian(errs)
        offsets[c] = min(cost, key=cost.get)
    return offsets


def consistent_labels(
    points: dict[int, np.ndarray], cameras: list[CalibratedCamera], anchor: int
) -> tuple[dict[int, bool], float]:
    """Which cameras' detections have left and right swapped, by the cameras' agreement.

    BlazePose sometimes labels a body seen from behind as if seen from the front.
    Every assignment of the other cameras (as detected or swapped; ``anchor`` as
    detected) is triangulated and the one of least median reprojection error kept.

    Returns:
        ``(swapped, error)``: camera index -> swapped, and that error [px].
    """
    others = [c for c in points if c != anchor]
    best: tuple[float, dict[int, bool]] | None = None
    for flags in itertools.product((False, True), repeat=len(others)):
        swapped = {anchor: False, **dict(zip(others, flags))}
        pts = {c: p[MIRROR_PERMUTATION] if swapped[c] else p for c, p in points.items()}
        err = triangulate(pts, cameras)[1]
        if best is None or err < best[0]:
            best = (err, swapped)
    assert best is not None
    return best[1], best[0]


def true_view_angles(X: np.ndarray, camera: CalibratedCamera) -> tuple[float, float]:
    """Azimuth and elevation [deg] of the camera seen from the body's mid-hip point,
    in the convention of :func:`humanoid_pose.lifting.camera.view_angles` (0 in front,
    +90 on the body's left). ``X``: (14, 3) world keypoints [m], z up."""
    _, rotation, origin = canonicalize(X)
    where = rotation @ (camera.centre - origin)
    azimuth = np.degrees(np.arctan2(where[1], where[0]))
    return float(azimuth), float(np.degrees(np.arcsin(where[2] / np.linalg.norm(where))))


def load_real_views(path: str | os.PathLike = REAL_VIEWS) -> dict[str, np.ndarray]:
    """The shipped frames (``make_real_views.py``); keys as documented there."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


@dataclass(frozen=True)
class RealViews:
    """The shipped frames ready to lift and to measure.

    Attributes:
        data: The arrays of :func:`load_real_views`.
        cameras: The four calibrated cameras.
        keypoints: (C, K, 14, 2) BlazePose 2D [px], left/right as the cameras agree.
        world_keypoints: (C, K, 14, 3) BlazePose's own 3D [m], the same labels.
        undistorted: (C, K, 14, 2) the 2D without lens distortion [px].
        azimuth: (C, K) where each camera stood seen from the body [deg]
            (:func:`true_view_angles` of the four-camera triangulation).
    """

    data: dict[str, np.ndarray]
    cameras: list[CalibratedCamera]
    keypoints: np.ndarray
    world_keypoints: np.ndarray
    undistorted: np.ndarray
    azimuth: np.ndarray

    @classmethod
    def load(cls, path: str | os.PathLike = REAL_VIEWS) -> RealViews:
        data = load_real_views(path)
        cams = [
            CalibratedCamera(*fields)
            for fields in zip(
                CAMERAS, data["matrix"], data["distortion"], data["rotation"], data["centre"]
            )
        ]
        swapped = data["swapped"][..., None, None]

        def labelled(arr: np.ndarray) -> np.ndarray:
            return np.where(swapped, arr[:, :, MIRROR_PERMUTATION], arr)

        uv = labelled(data["keypoints"])
        und = np.array([[undistort(u, cams[c]) for u in uv[c]] for c in range(len(cams))])
        every = {c: und[c] for c in range(len(cams))}
        azimuth = np.empty(uv.shape[:2])
        for k in range(uv.shape[1]):
            full = triangulate({c: pts[k] for c, pts in every.items()}, cams)[0]
            azimuth[:, k] = [true_view_angles(full, cam)[0] for cam in cams]
        return cls(data, cams, uv, labelled(data["world_keypoints"]), und, azimuth)

    def truth(self, frame: int, cameras: tuple[int, ...]) -> np.ndarray:
        """(14, 3) world keypoints [m] of ``frame`` triangulated from ``cameras`` (NaN
        where fewer than two of them saw one)."""
        return triangulate({c: self.undistorted[c, frame] for c in cameras}, self.cameras)[0]

    def image_size(self, camera: int) -> tuple[int, int]:
        return tuple(int(s) for s in self.data["image_size"][camera])


def pa_mpjpe_mm(pred: np.ndarray, truth: np.ndarray) -> float:
    """PA-MPJPE [mm] over the keypoints both have."""
    from humanoid_pose.lifting import pa_mpjpe

    ok = np.isfinite(truth).all(axis=1) & np.isfinite(pred).all(axis=1)
    return 1000.0 * pa_mpjpe(pred[ok], truth[ok])


def angle_difference(a: float, b: float) -> float:
    """``a - b`` wrapped to [-180, 180) [deg]."""
    return (a - b + 180.0) % 360.0 - 180.0
