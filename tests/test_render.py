"""Tests for humanoid_pose.pictures.render: projection, stills, trajectories, MP4."""

from __future__ import annotations

import mujoco  # conftest has set MUJOCO_GL before any test module imports it.
import numpy as np
import pytest

from humanoid_pose import _gl
from humanoid_pose.errors import RenderError
from humanoid_pose.pictures import camera as hp_camera
from humanoid_pose.pictures import render
from tests.utils import assert_close, needs_gl

# A small world: floor, light, a box "torso" and a hinged "arm" so a qpos change moves pixels.
_TOY_XML = """
<mujoco>
  <visual><global offwidth="64" offheight="64"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".6 .6 .6" rgb2=".4 .4 .4"
             width="64" height="64"/>
    <material name="grid" texture="grid" texrepeat="4 4"/>
  </asset>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom type="plane" size="5 5 .1" material="grid"/>
    <body name="torso" pos="0 0 1">
      <freejoint/>
      <geom type="box" size=".15 .2 .4" rgba=".2 .3 .8 1"/>
      <body name="arm" pos="0 .3 .3">
        <joint name="shoulder" axis="1 0 0" range="-180 180"/>
        <geom type="capsule" fromto="0 0 0 0 0 -.6" size=".06" rgba=".9 .6 .5 1"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

# Marker points [m] and a dark, emissive-marker world for the projection test.
_MARKERS = np.array([[0, 0, 1.0], [0.3, 0.5, 1.5], [-0.4, -0.6, 0.3], [0.2, 0.9, 0.2]])


def _marker_model(points: np.ndarray) -> mujoco.MjModel:
    geoms = "".join(
        f"<geom type='sphere' size='0.008' pos='{x} {y} {z}' material='glow'/>"
        for x, y, z in points
    )
    xml = (
        "<mujoco><visual><headlight ambient='0 0 0' diffuse='0 0 0' specular='0 0 0'/></visual>"
        "<asset><material name='glow' emission='1' rgba='1 1 1 1'/></asset>"
        f"<worldbody>{geoms}</worldbody></mujoco>"
    )
    return mujoco.MjModel.from_xml_string(xml)


@pytest.fixture(scope="module")
def toy() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(_TOY_XML)


class TestCamera:
    def test_lookat_projects_to_principal_point(self):
        cam = hp_camera.Camera(azimuth=33, elevation=-20, distance=3, lookat=(0.1, -0.2, 1.1))
        proj = cam.projection(640, 480)
        assert_close(proj.project(cam.lookat), [319.5, 239.5], 1e-9, "lookat pixel")

    def test_position_is_distance_from_lookat(self):
        cam = hp_camera.Camera(azimuth=200, elevation=15, distance=2.5, lookat=(1, 2, 3))
        assert np.linalg.norm(cam.position - cam.lookat) == pytest.approx(2.5, abs=1e-12)
        # azimuth 180 (looking along -x) puts the camera on the +x side of lookat.
        front = hp_camera.Camera(azimuth=180, elevation=0, distance=4, lookat=(0, 0, 1))
        assert_close(front.position, [4, 0, 1], 1e-12, "frontal camera position")

    def test_extrinsics_are_a_rigid_transform(self):
        cam = hp_camera.Camera(azimuth=70, elevation=-35, distance=5)
        proj = cam.projection()
        rot = proj.rotation_world_to_camera
        assert_close(rot @ rot.T, np.eye(3), 1e-12, "R R^T")
        assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
        # The camera centre maps to the camera-frame origin.
        assert_close(proj.to_camera(cam.position), np.zeros(3), 1e-12, "camera centre")
        K = proj.intrinsics
        homog = K @ proj.extrinsics @ np.append(_MARKERS[1], 1.0)
        assert_close(homog[:2] / homog[2], proj.project(_MARKERS[1]), 1e-9, "K[R|t] vs project")

    def test_point_behind_camera_is_nan(self):
        cam = hp_camera.Camera(azimuth=180, elevation=0, distance=4, lookat=(0, 0, 1))
        px = cam.projection().project([[10.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
        assert np.isnan(px[0]).all() and np.isfinite(px[1]).all()

    def test_frontal_view_puts_the_bodys_left_on_image_right(self):
        cam = hp_camera.Camera(azimuth=180, elevation=0, distance=4, lookat=(0, 0, 1))
        left, right = cam.projection().project([[0, 0.3, 1], [0, -0.3, 1]])
        assert left[0] > 319.5 > right[0]

    def test_replace_and_dict(self):
        cam = hp_camera.Camera()
        moved = cam.replace(azimuth=10.0)
        assert moved.azimuth == 10.0 and moved.distance == cam.distance
        assert hp_camera.Camera(**cam.to_dict()) == cam
        with pytest.raises(TypeError, match="Fields"):
            cam.replace(zoom=2)

    @pytest.mark.parametrize(
        "kwargs",
        [
            {"distance": 0.0},
            {"fovy": 180.0},
            {"elevation": 90.0},
            {"azimuth": float("nan")},
            {"lookat": (0, 0)},
        ],
    )
    def test_bad_camera(self, kwargs):
        with pytest.raises(ValueError):
            hp_camera.Camera(**kwargs)

    def test_bad_projection_rotation(self):
        with pytest.raises(ValueError, match="rotation"):
            hp_camera.Projection(1, 1, 0, 0, np.ones((3, 3)), np.zeros(3), 10, 10)
        with pytest.raises(ValueError, match=r"\(3, 3\)"):
            hp_camera.Projection(1, 1, 0, 0, np.eye(2), np.zeros(3), 10, 10)


@needs_gl
class TestProjectionMatchesPixels:
    @pytest.mark.parametrize(
        "cam, size",
        [
            (hp_camera.Camera(), (640, 480)),
            (
                hp_camera.Camera(
                    azimuth=37, elevation=15, distance=3, lookat=(0.1, 0.2, 0.8), fovy=60
                ),
                (640, 480),
            ),
            (hp_camera.Camera(azimuth=-60, elevation=-30, distance=4, fovy=35), (320, 400)),
        ],
    )
    def test_marker_centroids(self, cam, size):
        """Small emissive spheres appear where the projection says, within 0.5 px."""
        from scipy import ndimage

        width, height = size
        model = _marker_model(_MARKERS)
        image = render.render_still(model, camera=cam, width=width, height=height, shadows=False)
        gray = image.astype(float).sum(axis=-1)
        labels, count = ndimage.label(gray > 100)
        centroids = np.array(ndimage.center_of_mass(gray, labels, range(1, count + 1)))[:, ::-1]
        proj = cam.projection(width, height)
        expected = proj.project(_MARKERS)
        visible = expected[proj.in_frame(expected)]
        assert count == len(visible) >= 3, "each visible marker is one separate blob"
        for px in visible:
            nearest = centroids[np.argmin(np.linalg.norm(centroids - px, axis=1))]
            assert_close(nearest, px, 0.5, f"marker at {px}")


@needs_gl
class TestStills:
    def test_shape_and_colours_where_projected(self, toy, tmp_path):
        """Known answer: seen from the front, the torso's centre, the arm's middle and a
        floor point far from the body project to pixels of the torso's blue, the
        arm's skin colour and the floor's grey; the PNG holds the same pixels."""
        import cv2

        cam = hp_camera.Camera(azimuth=180, elevation=-10, distance=3, lookat=(0, 0, 1))
        path = tmp_path / "sub" / "still.png"
        img = render.render_still(toy, None, path, camera=cam, width=160, height=120)
        assert img.shape == (120, 160, 3) and img.dtype == np.uint8
        proj = cam.projection(160, 120)
        points = {"torso": (0, 0, 1.0), "arm": (0, 0.3, 1.0), "floor": (-1.5, 1.5, 0)}
        rgb = {}
        for name, point in points.items():
            u, v = np.round(proj.project(point)).astype(int)
            rgb[name] = img[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).mean(axis=0)
        r, g, b = rgb["torso"]  # rgba .2 .3 .8
        assert b > r + 40 and b > g + 25, rgb
        r, g, b = rgb["arm"]  # rgba .9 .6 .5
        assert r > b + 40 and r > g + 15, rgb
        assert np.ptp(rgb["floor"]) < 15, rgb  # Grey checker: r = g = b.
        back = cv2.imread(str(path))[:, :, ::-1]
        np.testing.assert_array_equal(back, img)

    def test_pixels_change_with_the_scene(self, toy):
        cam = hp_camera.Camera(azimuth=180, elevation=-5, distance=3, lookat=(0, 0, 1))
        q = toy.qpos0.copy()
        a = render.render_still(toy, q, camera=cam, width=160, height=120, shadows=False)
        q[7] = np.pi / 2  # Raise the arm sideways.
        b = render.render_still(toy, q, camera=cam, width=160, height=120, shadows=False)
        changed = np.abs(a.astype(int) - b.astype(int)).sum(-1) > 30
        assert changed.mean() > 0.01
        c = render.render_still(toy, q, camera=cam, width=160, height=120, shadows=False)
        np.testing.assert_array_equal(b, c)  # Same scene, same pixels.

    def test_framebuffer_grows_for_large_images(self, toy):
        img = render.render_still(toy, None, width=200, height=100, shadows=False)
        assert img.shape == (100, 200, 3)

    def test_renderer_reuse(self, toy):
        cam = hp_camera.Camera(lookat=(0, 0, 1))
        with render.SceneRenderer(toy, 96, 64) as r:
            first = r.render(None, cam)
            second = r.render(toy.qpos0, cam.replace(azimuth=90))
        assert first.shape == second.shape == (64, 96, 3)
        assert not np.array_equal(first, second)

    def test_humanoid_object_accepted(self, toy):
        class Holder:
            model = toy

        assert render.render_still(Holder(), width=32, height=32, shadows=False).shape == (
            32,
            32,
            3,
        )

    @pytest.mark.parametrize("qpos", [np.zeros(3), np.full(8, np.nan)])
    def test_bad_qpos(self, toy, qpos):
        with pytest.raises(ValueError, match="qpos"):
            render.render_still(toy, qpos, width=32, height=32)

    def test_bad_model(self):
        with pytest.raises(TypeError, match="MjModel"):
            render.render_still("not a model")


class TestFrameTimes:
    def test_nearest_samples(self):
        t = np.arange(0, 1.0001, 0.01)  # 100 Hz for 1 s.
        idx = render.frame_indices(t, 10)
        assert_close(t[idx], np.arange(11) / 10, 1e-9, "frame times")

    def test_single_sample(self):
        np.testing.assert_array_equal(render.frame_indices([0.0], 30), [0])

    @pytest.mark.parametrize("times, fps", [([], 30), ([1.0, 0.5], 30), ([0.0, 1.0], 0)])
    def test_bad(self, times, fps):
        with pytest.raises(ValueError):
            render.frame_indices(times, fps)


class _Trajectory:
    """A stand-in with the two fields render_trajectory reads (time, qpos)."""

    def __init__(self, time, qpos):
        self.time, self.qpos = time, qpos


@needs_gl
class TestVideo:
    def test_trajectory_frames_and_mp4(self, toy, tmp_path):
        time = np.linspace(0.0, 1.0, 501)  # 1 s at 500 Hz, like physics output.
        qpos = np.tile(toy.qpos0, (len(time), 1))
        qpos[:, 7] = np.linspace(0, np.pi / 2, len(time))
        cam = hp_camera.Camera(azimuth=180, elevation=-5, distance=3, lookat=(0, 0, 1))
        frames = render.render_trajectory(
            toy,
            _Trajectory(time, qpos),
            fps=30,
            width=96,
            height=64,
            shadows=False,
            camera=cam,
            orbit_deg_per_s=0.0,
            track=False,
        )
        assert frames.shape == (31, 64, 96, 3) and frames.dtype == np.uint8
        # Frame k is the sample at k / 30 s: a still of that sample, same camera.
        idx = render.frame_indices(time, 30)
        for k in (0, 15, 30):
            still = render.render_still(
                toy, qpos[idx[k]], camera=cam, width=96, height=64, shadows=False
            )
            err = np.abs(still.astype(int) - frames[k].astype(int)).mean()
            assert err < 0.5, (k, err)  # Measured 0: the same renderer, the same pixels.
            other = np.abs(still.astype(int) - frames[30 - k].astype(int)).mean()
            assert k == 15 or other > 1.0, (k, other)  # The arm moved.
        path = render.write_video(frames, tmp_path / "clip.mp4", fps=30)
        video, fps = render.read_video(path)
        assert video.shape == (31, 64, 96, 3)
        assert fps == pytest.approx(30)
        # H.264 is lossy: mean absolute error stays small.
        assert np.abs(video.astype(float) - frames).mean() < 8

    def test_render_video_streams(self, toy, tmp_path):
        seq = np.tile(toy.qpos0, (12, 1))
        path = render.render_video(toy, seq, tmp_path / "v.mp4", width=64, height=48, fps=12)
        video, fps = render.read_video(path)
        assert video.shape[0] == 12 and fps == pytest.approx(12)

    def test_orbit_moves_the_camera(self, toy):
        seq = np.tile(toy.qpos0, (2, 1))
        frames = render.render_trajectory(
            toy, seq, fps=1, orbit_deg_per_s=90, width=64, height=48, shadows=False
        )
        assert not np.array_equal(frames[0], frames[1])

    def test_bad_inputs(self, toy, tmp_path):
        with pytest.raises(ValueError, match="at least one frame"):
            render.write_video([], tmp_path / "a.mp4")
        with pytest.raises(ValueError, match="even"):
            render.write_video(np.zeros((2, 11, 10, 3), np.uint8), tmp_path / "b.mp4")
        with pytest.raises(ValueError, match="uint8"):
            render.write_video(np.zeros((2, 10, 10, 3)), tmp_path / "c.mp4")
        with pytest.raises(ValueError, match="shape"):
            frames = [np.zeros((10, 10, 3), np.uint8), np.zeros((12, 10, 3), np.uint8)]
            render.write_video(frames, tmp_path / "d.mp4")
        with pytest.raises(ValueError, match="trajectory"):
            render.render_trajectory(toy, np.zeros((3, 2)))


@needs_gl
@pytest.mark.slow
def test_pose_video_draws_the_balance_trajectory(tmp_path):
    """The pose video is the balance check's trajectory, frame for frame: no physics of
    its own. Each decoded frame matches a still of the trajectory sample at that time,
    seen by the same camera, within the codec's error."""
    from humanoid_pose.robot.catalog import posture_keypoints
    from humanoid_pose.robot.model import load_humanoid
    from humanoid_pose.robot.physics import check_balance
    from humanoid_pose.robot.retarget import solve_ik

    humanoid = load_humanoid()
    ik = solve_ik(posture_keypoints("t-pose"), humanoid)
    traj = check_balance(ik, humanoid, duration=0.5, repair=False).trajectory
    path = render.render_pose_video(traj, tmp_path / "pose.mp4", width=128, height=96)
    video, fps = render.read_video(path)
    assert fps == pytest.approx(30)
    idx = render.frame_indices(traj.time, 30)
    assert len(video) == len(idx) >= 60
    # The arms rise: the last frame differs from the first.
    assert np.abs(video[-1].astype(int) - video[0].astype(int)).mean() > 2
    cams = render.pose_video_cameras(humanoid, traj, 30, 15.0)
    for k in (0, len(idx) // 2, len(idx) - 1):
        with render.SceneRenderer(humanoid.model, 128, 96, multisample=False) as r:
            still = r.render(traj.qpos[idx[k]], cams[k])
        err = np.abs(still.astype(int) - video[k].astype(int)).mean()
        other = np.abs(still.astype(int) - video[len(idx) - 1 - k].astype(int)).mean()
        assert err < 4.0, (k, err)  # Codec error only [grey levels].
        if k != len(idx) // 2:
            assert other > err + 1.0, (k, err, other)  # Another sample would not match.
    with pytest.raises(ValueError, match="trajectory"):
        render.render_pose_video(np.zeros((3, 2)), tmp_path / "bad.mp4", humanoid=humanoid)


def _render_in_child(model_xml: str, queue) -> None:
    try:
        model = mujoco.MjModel.from_xml_string(model_xml)
        render.render_still(model, width=16, height=16, shadows=False)
        queue.put("rendered")
    except RenderError as exc:
        queue.put(f"RenderError: {exc}")


@needs_gl
def test_fork_after_rendering_fails_fast(toy):
    """A child forked after its parent rendered gets a RenderError instead of hanging."""
    import multiprocessing

    render.render_still(toy, width=16, height=16, shadows=False)  # The parent renders.
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_render_in_child, args=(_TOY_XML, queue))
    child.start()
    child.join(timeout=60)
    if child.is_alive():
        child.kill()
        pytest.fail("The forked child hung creating a GL context.")
    message = queue.get(timeout=5)
    assert message.startswith("RenderError") and "spawn" in message


def test_read_video_missing_file(tmp_path):
    with pytest.raises(RenderError, match="Cannot open"):
        render.read_video(tmp_path / "missing.mp4")


class TestBackendChoice:
    def test_user_choice_is_kept(self):
        env = {"MUJOCO_GL": "osmesa"}
        assert render.configure_gl(env, mujoco_imported=False, probe=_never) == "osmesa"

    def test_egl_first(self):
        env: dict[str, str] = {}
        assert render.configure_gl(env, mujoco_imported=False, probe=lambda b: None) == "egl"
        assert env == {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}

    def test_osmesa_fallback_warns(self, monkeypatch):
        monkeypatch.setattr(_gl, "GL_PROBE_ERRORS", {})
        env = {"PYOPENGL_PLATFORM": "egl"}

        def probe(backend):
            return "no EGL device" if backend == "egl" else None

        with pytest.warns(RuntimeWarning, match="no EGL device"):
            assert render.configure_gl(env, mujoco_imported=False, probe=probe) == "osmesa"
        assert env["MUJOCO_GL"] == env["PYOPENGL_PLATFORM"] == "osmesa"

    def test_nothing_works(self, monkeypatch):
        monkeypatch.setattr(_gl, "GL_PROBE_ERRORS", {})
        env: dict[str, str] = {}
        assert render.configure_gl(env, mujoco_imported=False, probe=_never) is None
        assert env["MUJOCO_GL"] == "disable"
        assert set(_gl.GL_PROBE_ERRORS) == {"egl", "osmesa"}

    def test_too_late_after_mujoco_import(self):
        assert render.configure_gl({}, mujoco_imported=True, probe=_never) == "glfw"

    def test_no_gl_in_a_real_process_is_a_render_error(self, tmp_path):
        """A process whose EGL finds no driver and that has no OSMesa gets a RenderError."""
        import os
        import subprocess
        import sys

        env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
        env["__EGL_VENDOR_LIBRARY_FILENAMES"] = "/nonexistent/egl_vendor.json"
        # And no OSMesa, wherever the machine has one: a sitecustomize that makes its
        # import fail, in this process and in the backend probes it starts.
        site = tmp_path / "no_osmesa"
        site.mkdir()
        (site / "sitecustomize.py").write_text('import sys\nsys.modules["OpenGL.osmesa"] = None\n')
        env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")])
        code = (
            "from humanoid_pose.pictures import render\n"
            "import mujoco\n"
            "if render.GL_BACKEND is not None: raise SystemExit(3)\n"
            "try:\n"
            "    render.render_still(mujoco.MjModel.from_xml_string('<mujoco/>'))\n"
            "except render.RenderError as e:\n"
            "    print('RenderError:', e)\n"
        )
        proc = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
        )
        assert proc.returncode == 0, proc.stderr or "a GL backend still worked"
        assert "RenderError: No OpenGL backend" in proc.stdout and "egl" in proc.stdout


def _never(backend: str) -> str:
    return f"{backend} is broken"


def test_no_gl_message_names_fixes():
    msg = render._no_gl_message()
    assert "MUJOCO_GL" in msg and "egl" in msg and "osmesa" in msg


def test_probe_reports_a_bad_backend():
    reason = _gl._probe_backend("no-such-backend")
    assert reason and "MUJOCO_GL" in reason


def test_all_names_resolve():
    from humanoid_pose.images.sources import library

    for module in (render, _gl, library):
        for name in module.__all__:
            assert hasattr(module, name), f"{module.__name__}.__all__ lists missing {name!r}"


def test_render_error_is_a_humanoid_pose_error():
    from humanoid_pose.errors import HumanoidPoseError

    assert issubclass(RenderError, HumanoidPoseError)


@needs_gl
@pytest.mark.slow
def test_hold_pose_example(tmp_path, capsys):
    """examples/hold_pose.py: t-pose keypoints JSON -> IK -> physics -> MP4, PNG, JSON."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "hold_pose.py"
    spec = importlib.util.spec_from_file_location("hold_pose", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    pose_json, video = tmp_path / "t.json", tmp_path / "t.mp4"  # Same stem and folder.
    assert example.main(["--write-example", "t-pose", str(pose_json)]) == 0
    args = [str(pose_json), str(video), "--width", "64", "--height", "48", "--hold", "0.5"]
    assert example.main(args) == 0
    frames, fps = render.read_video(video)
    assert frames.shape[1:] == (48, 64, 3) and len(frames) >= 30
    report = json.loads(video.with_name("t_report.json").read_text())
    # The PNG shows the pose held: a render of the IK's own configuration, not of the
    # neutral stance (mean grey-level difference; measured 0.13 against 1.02).
    import cv2

    from humanoid_pose.robot.model import load_humanoid

    still = cv2.imread(str(video.with_suffix(".png")))[:, :, ::-1].astype(int)
    humanoid = load_humanoid()
    posed = render.render_still(humanoid, np.array(report["ik"]["qpos"]), width=64, height=48)
    neutral = render.render_still(humanoid, humanoid.neutral_qpos(), width=64, height=48)
    assert np.abs(still - posed).mean() < 0.4
    assert np.abs(still - neutral).mean() > 0.7
    assert report["balance"]["upright"] is True  # A t-pose stands (physics regression).
    assert [p["name"] for p in report["balance"]["phases"]] == ["settle", "into pose", "hold"]
    assert report["ik"]["support_mode"] == "both"
    assert "Physics: upright=" in capsys.readouterr().out
    assert "keypoints" in json.loads(pose_json.read_text())  # The input is left alone.


def test_pngs_go_to_folders_whose_names_are_not_utf8(tmp_path):
    """Issue 30, finding 4: cv2.imwrite took the path as a C string and crashed the
    process (SIGSEGV, exit 139) after a whole run whose --out was not UTF-8. The
    PNG is encoded by OpenCV and written by Python, which takes any name."""
    import os

    import cv2

    from humanoid_pose.pictures.figures import save_image

    folder = tmp_path / os.fsdecode(b"run_\xff\xfe")
    image = np.zeros((8, 12, 3), dtype=np.uint8)
    image[2:5, 3:9] = (255, 128, 0)
    path = save_image(image, folder / "still.png")
    data = np.frombuffer(path.read_bytes(), dtype=np.uint8)
    back = cv2.imdecode(data, cv2.IMREAD_COLOR)[:, :, ::-1]
    np.testing.assert_array_equal(back, image)
    render._write_png(image, folder / "frame.png")
    assert (folder / "frame.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
