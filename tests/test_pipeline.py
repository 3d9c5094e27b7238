"""End to end: learn_pose on the rendered library, the run folder, the command line.

These are the slowest tests of the suite (each run renders and estimates about
120 images); one pose database is shared by the module so the CLI run of a
query the API already learned answers from the cache.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from humanoid_pose.errors import UnknownNameError
from humanoid_pose.lifting import mirror_3d, pa_mpjpe
from humanoid_pose.pictures import render
from humanoid_pose.pipeline import NoPoseFoundError, learn_pose
from humanoid_pose.robot.catalog import CATALOG, get_posture, posture_keypoints
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.run.folder import RUN_FIGURES
from humanoid_pose.run.learned import LearnedPose, SavedRun
from humanoid_pose.run.records import SavedBalance, SavedClustering, SavedIK, SavedPose3D

pytestmark = pytest.mark.slow

N_IMAGES = 120
# PA-MPJPE of the learned 3D pose against the catalog posture the library drew
# the strong images from (either mirror image), and what else the run must show.
# Measured with 120 images, lifted from every member's view (lift_views): tree
# pose 34 mm (the single-view lift of the approximate pose: 110 mm, its blend of
# views from -45 to +45 deg straightens the bent leg), warrior 50 mm (approximate
# pose 39 mm: a nearly planar body leaves depth to the priors).
EXPECTED = {
    "tree pose": {"pa_mpjpe": 0.045, "support": ("left", "right"), "nearest": True},
    "warrior pose": {"pa_mpjpe": 0.065, "support": ("both",), "nearest": True},
}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def learned(cache_dir) -> dict[str, LearnedPose]:
    return {
        q: learn_pose(q, n_images=N_IMAGES, cache_dir=cache_dir, workers=2, progress=False)
        for q in ("tree pose", "warrior pose")
    }


@pytest.fixture(scope="module")
def sitting(cache_dir) -> LearnedPose:
    # The paper's rule alone (split_alpha=None): its failure case, reported honestly.
    return learn_pose(
        "sitting",
        n_images=N_IMAGES,
        cache_dir=cache_dir,
        workers=2,
        progress=False,
        split_alpha=None,
    )


def _read_png(path: Path) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, f"{path} does not decode as an image"
    return image[:, :, ::-1]


def _truth_scores(result: LearnedPose) -> tuple[list[float], float, float]:
    """Purity per level, final purity and recall, from the library's ground truth,
    computed here from the records (not with the pipeline's helper)."""
    a = result.arrays
    rows = np.flatnonzero(a["plausible"])
    strong = np.array(
        [
            result.records[int(a["image_index"][det])].metadata["ground_truth"]["group"] == "strong"
            for det in rows
        ]
    )
    levels = [float(strong[lv.kept_indices].mean()) for lv in result.clustering.levels]
    final = np.asarray(result.clustering.indices)
    return levels, float(strong[final].mean()), float(strong[final].sum() / strong.sum())


def _best_pa_mpjpe(pred: np.ndarray, name: str) -> float:
    gt = posture_keypoints(get_posture(name))
    return min(float(pa_mpjpe(pred, gt)), float(pa_mpjpe(pred, mirror_3d(gt))))


@pytest.mark.parametrize("query", ["tree pose", "warrior pose"])
def test_learns_the_catalog_posture_and_holds_it(learned, query):
    result = learned[query]
    assert result.converged, result.reason
    assert result.clustering.silhouette >= 0.8
    counts = result.counts
    assert counts["retrieved"] == N_IMAGES
    assert 0 < counts["final_cluster"] <= counts["plausible"] <= counts["detections"]
    # The learned 3D skeleton is the queried posture, nearer to it than to any other.
    expected = EXPECTED[query]
    err = _best_pa_mpjpe(result.pose_3d.keypoints, query)
    assert err < expected["pa_mpjpe"], f"PA-MPJPE {err * 1000:.0f} mm"
    if expected["nearest"]:
        own = get_posture(query).name
        others = {n: _best_pa_mpjpe(result.pose_3d.keypoints, n) for n in CATALOG if n != own}
        assert err < min(others.values()), others
    assert result.ik.support_mode in expected["support"]
    # The humanoid holds it in physics, within its joint limits.
    assert result.balance.upright
    assert not result.balance.joint_limit_violations
    humanoid = load_humanoid()
    for name, value in result.joint_targets.items():
        lo, hi = humanoid.joint_ranges[humanoid.joint_names.index(name)]
        assert lo - 1e-6 <= value <= hi + 1e-6, (name, value, lo, hi)
    # Provenance of every retrieved image, licence included.
    assert len(result.images) == N_IMAGES
    assert all(img["licence"] and img["attribution"] for img in result.images)
    assert sum(img["in_final_cluster"] for img in result.images) >= 1
    # Purity and recall against the library's ground truth, recomputed from the records.
    levels, purity, recall = _truth_scores(result)
    np.testing.assert_allclose(result.scores["purity"], levels)
    assert result.scores["final_purity"] == pytest.approx(purity)
    assert result.scores["final_recall"] == pytest.approx(recall)
    # Measured at 120 images: tree pose 0.80 / 0.98, warrior 0.98 / 0.91.
    assert purity >= 0.75 and recall >= 0.85, (purity, recall)


def test_run_folder_round_trip(learned, tmp_path):
    result = learned["tree pose"]
    paths = result.save(tmp_path / "tree", video=True)
    # The still is the humanoid at the end of the balance check: decoded, it is a
    # fresh render of that configuration, and not the humanoid's reference pose.
    still = _read_png(paths["still.png"])
    humanoid = load_humanoid(result.model)
    held = result.balance.trajectory.qpos[-1]
    fresh = render.render_still(humanoid, held, camera=render.facing_camera(humanoid, held))
    assert np.abs(still.astype(int) - fresh.astype(int)).mean() < 1.0
    neutral = render.render_still(humanoid, None)
    assert np.abs(still.astype(int) - neutral.astype(int)).mean() > 2.0
    # pose.npz holds the very arrays of the run.
    with np.load(paths["pose.npz"]) as npz:
        np.testing.assert_array_equal(npz["final_cluster"], result.clustering.indices)
        np.testing.assert_array_equal(npz["swapped"], result.clustering.swapped)
        hierarchy = result.clustering.clustering.indices
        np.testing.assert_array_equal(npz["hierarchy_cluster"], hierarchy)
        np.testing.assert_allclose(npz["normalized"], result.clustering.keypoints)
        np.testing.assert_allclose(npz["approximate_pose_2d"], result.pose_2d.keypoints)
    # The balance figure of a run in memory (its trajectory not yet in pose.npz).
    assert (tmp_path / "tree" / "figures" / "balance.png").is_file()
    assert "from standing into the pose and held" in paths["report.html"].read_text()
    from humanoid_pose.pictures.render import read_video

    frames, fps = read_video(paths["video.mp4"])
    assert frames.shape[1:] == (480, 640, 3) and fps == pytest.approx(30.0)
    # The video is the verdict's trajectory: one frame per 1/30 s of the whole
    # simulated motion, from standing through every phase to the end of the hold.
    traj = result.balance.trajectory
    assert len(frames) == len(render.frame_indices(traj.time, 30.0))
    assert traj.time[-1] == pytest.approx(result.balance.duration)

    doc = json.loads(paths["pose.json"].read_text())
    assert doc["schema_version"] == 4 and doc["upright"] is True
    # The file as an editor or another tool checks it: the shipped JSON Schema.
    import jsonschema

    from humanoid_pose.run.schemas import shipped_schema_path

    schema = json.loads(shipped_schema_path("pose").read_text())
    assert not list(jsonschema.Draft202012Validator(schema).iter_errors(doc))
    # The clustering as the result has it: levels with their purity, the consensus step.
    c = doc["clustering"]
    assert c["final_size"] == len(result.clustering.indices) == result.counts["final_cluster"]
    assert [lv["kept_size"] for lv in c["levels"]] == [
        lv.kept_size for lv in result.clustering.levels
    ]
    assert [lv["purity"] for lv in c["levels"]] == pytest.approx(_truth_scores(result)[0])
    assert c["purity"] == pytest.approx(result.scores["final_purity"])
    assert c["consensus"]["size"] == len(result.clustering.indices)
    assert c["consensus"]["hierarchy_size"] == len(result.clustering.clustering.indices)
    assert c["consensus"]["swapped_labels"] == result.clustering.n_swapped
    assert "purity / recall" in result.summary_table()
    assert (tmp_path / "tree" / "figures" / "purity.png").is_file()
    assert "Purity and recall per level" in paths["report.html"].read_text()
    # Both lifts are recorded, and which one drove the humanoid.
    lifting_doc = doc["lifting"]
    assert lifting_doc["used"] == "views" and lifting_doc["method"] == "views"
    assert lifting_doc["approximate"]["method"] == "kinematic"
    # And the 2D noise each lift assumed: the members' and the approximate pose's.
    assert lifting_doc["views"]["noise"] == result.pose_3d.noise == 0.01
    assert lifting_doc["approximate"]["noise"] == result.pose_3d_approximate.noise == 0.02
    # Whether the views left the pose undecided (None for the single view).
    assert lifting_doc["views"]["ambiguity"] == result.pose_3d.ambiguity
    assert lifting_doc["approximate"]["ambiguity"] is None
    members = result.pose_3d.members
    assert lifting_doc["views"]["members"]["count"] == len(result.clustering.indices)
    assert lifting_doc["views"]["members"]["inliers"] == int(members.inlier.sum())
    np.testing.assert_allclose(  # pose.json rounds to micrometres.
        doc["keypoints"]["lifted_3d_approximate"], result.pose_3d_approximate.keypoints, atol=1e-6
    )
    assert (tmp_path / "tree" / "figures" / "member_views.png").is_file()
    assert "Where each photo of the cluster was taken from" in paths["report.html"].read_text()
    assert set(doc["joint_targets"]) == set(result.joint_targets)
    phases = doc["balance"]["phases"]
    assert [p["name"] for p in phases][0] == "settle" and phases[-1]["name"] == "hold"
    assert doc["balance"]["fell_at"] is None and doc["balance"]["fell_phase"] is None
    loaded = LearnedPose.load(tmp_path / "tree")
    # A loaded run is its own frozen type; the live result holds no saved records.
    assert isinstance(loaded, SavedRun) and not isinstance(loaded, LearnedPose)
    assert not isinstance(result.pose_3d, SavedPose3D)
    # Typed records of the saved results, not untyped stand-ins.
    assert isinstance(loaded.clustering, SavedClustering)
    assert isinstance(loaded.pose_3d, SavedPose3D) and isinstance(loaded.ik, SavedIK)
    assert isinstance(loaded.balance, SavedBalance)
    assert loaded.to_dict()["clustering"] == doc["clustering"]
    # The round trip keeps the phases and the very arrays the video was drawn from.
    assert [dict(p) for p in loaded.balance.phases] == phases
    assert loaded.balance.trajectory.phase_names == traj.phase_names
    np.testing.assert_array_equal(loaded.balance.trajectory.qpos, traj.qpos)
    np.testing.assert_array_equal(loaded.balance.trajectory.phase, traj.phase)
    assert loaded.converged and loaded.query == "tree pose"
    assert loaded.joint_targets == pytest.approx(result.joint_targets, abs=1e-6)
    np.testing.assert_allclose(loaded.pose_3d.keypoints, result.pose_3d.keypoints, atol=1e-6)
    np.testing.assert_allclose(
        loaded.pose_3d_approximate.keypoints, result.pose_3d_approximate.keypoints, atol=1e-6
    )
    np.testing.assert_array_equal(loaded.pose_3d.members.inlier, members.inlier)
    assert (loaded.pose_3d.noise, loaded.pose_3d_approximate.noise) == (0.01, 0.02)
    assert loaded.pose_3d.ambiguity == result.pose_3d.ambiguity
    np.testing.assert_allclose(loaded.pose_3d.members.azimuth, members.azimuth)
    assert len(loaded.clustering.levels) == len(result.clustering.levels)
    np.testing.assert_allclose(loaded.scores["purity"], result.scores["purity"])
    assert loaded.scores["final_recall"] == pytest.approx(result.scores["final_recall"])
    assert loaded.summary_table().count("purity / recall") == 1
    # The report rebuilds from the folder alone.
    (tmp_path / "tree" / "report.html").unlink()
    assert loaded.write_report(tmp_path / "tree").exists()


def test_video_shows_the_humanoid_standing_at_the_end(learned, tmp_path):
    """Decode the saved video and look at its last frame with the estimator: a person,
    head above hips above ankles (image y grows downwards), so no test can pass
    while the video shows a fall."""
    from humanoid_pose.images.estimation import BlazePoseEstimator
    from humanoid_pose.pictures.render import read_video
    from humanoid_pose.skeleton import KEYPOINT_INDEX as K

    paths = learned["warrior pose"].save(tmp_path / "warrior", video=True)
    frames, _ = read_video(paths["video.mp4"])
    with BlazePoseEstimator() as estimator:
        people = estimator.estimate(frames[-1])
    assert people, "no person in the video's last frame"
    kp = people[0].keypoints
    hips = np.nanmean(kp[[K["left_hip"], K["right_hip"]], 1])
    ankles = np.nanmean(kp[[K["left_ankle"], K["right_ankle"]], 1])
    assert kp[K["head"], 1] < hips < ankles, kp
    # Standing, not lying: the body is taller than wide in the picture.
    height = np.nanmax(kp[:, 1]) - np.nanmin(kp[:, 1])
    assert height > 0.25 * frames.shape[1]


def _chromium_dom(page: Path) -> str:
    """The DOM of ``page`` after 5 s of the page's time in headless Chromium."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        if os.environ.get("HUMANOID_POSE_REQUIRE_CHROMIUM"):
            pytest.fail("headless Chromium is required here but not installed")
        pytest.skip("no headless Chromium")
    out = subprocess.run(
        [
            chromium,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--autoplay-policy=no-user-gesture-required",
            f"--user-data-dir={tempfile.mkdtemp()}",
            "--virtual-time-budget=5000",
            "--dump-dom",
            page.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "<body" in out.stdout, out.stderr[-2000:]
    return out.stdout


def _with_probe(html_path: Path, script: str) -> Path:
    """A copy of the report beside it (so its relative links hold) running ``script``."""
    probe = html_path.with_name("probe.html")
    probe.write_text(html_path.read_text().replace("</body>", f"<script>{script}</script></body>"))
    return probe


def test_report_renders_its_images_in_chromium(learned, tmp_path):
    html_path = learned["warrior pose"].save(tmp_path / "warrior", video=False)["report.html"]
    html = html_path.read_text()
    n_images = len(re.findall(r"<img ", html))
    assert n_images >= 6
    assert "<video" not in html  # No video was written: none is shown.
    # A copy with a probe that counts images the browser actually decoded.
    probe = _with_probe(
        html_path,
        "window.addEventListener('load',()=>{const im=[...document.images];"
        "document.body.setAttribute('data-loaded',"
        "im.filter(i=>i.complete&&i.naturalWidth>0).length+'/'+im.length);});",
    )
    match = re.search(r'data-loaded="(\d+)/(\d+)"', _chromium_dom(probe))
    assert match
    assert match.group(1) == match.group(2) == str(n_images)


def test_report_shows_the_result_first_and_its_video_plays(learned, tmp_path):
    """The first screen: the verdict in words, the video (playing in the page), the
    still, the joint targets; the table's values are pose.json's to the last bit."""
    result = learned["tree pose"]
    paths = result.save(tmp_path / "tree", video=True)
    html = paths["report.html"].read_text()
    order = [
        html.index(x)
        for x in (
            "id='verdict'",
            "<video",
            "The humanoid holding",
            "id='joint-targets'",
            "<h2>Summary",
        )
    ]
    assert order == sorted(order)
    verdict = re.search(r"id='verdict'>([^<]*)<", html).group(1)
    assert verdict == "Moved into the pose from standing and held it for 5 s."
    probe = _with_probe(
        paths["report.html"],
        "window.addEventListener('load',()=>{const v=document.getElementById('motion');"
        "const t0=v.currentTime;v.play();setTimeout(()=>{document.body.setAttribute("
        "'data-video',t0+'/'+v.currentTime+'/'+v.readyState+'/'+(v.error?v.error.code:0));"
        "const rows=[...document.querySelectorAll('#joint-targets tr[data-joint]')];"
        "document.body.setAttribute('data-joints',rows.map(r=>r.dataset.joint+'='+"
        "r.children[2].dataset.rad+'='+r.children[6].textContent).join(';'));},2000);});",
    )
    dom = _chromium_dom(probe)
    t0, t1, ready, error = re.search(r'data-video="([^"]*)"', dom).group(1).split("/")
    assert error == "0" and int(ready) >= 2, dom[-500:]
    assert float(t1) > float(t0) + 0.5  # It plays: its time advanced.
    shown = [row.split("=") for row in re.search(r'data-joints="([^"]*)"', dom).group(1).split(";")]
    doc = json.loads(paths["pose.json"].read_text())
    assert [name for name, _, _ in shown] == list(doc["joint_targets"])
    assert {name: float(rad) for name, rad, _ in shown} == doc["joint_targets"]
    for name, rad, flag in shown:  # Flagged exactly where within 5 deg of a limit.
        lo, hi = doc["joint_limits"][name]
        near = min(float(rad) - lo, hi - float(rad)) < np.radians(5.0)
        assert (flag == "near limit") == near, name


def test_exports_of_a_saved_run_load_in_mujoco(learned, cache_dir, tmp_path):
    """The CLI on a run folder: the keyframe loads in MuJoCo and gives back the saved
    qpos; the motion CSV (mjlab's reading, see test_exports.py) is the saved
    trajectory, resampled to 30 fps."""
    import mujoco

    result = learned["tree pose"]
    run = tmp_path / "tree"
    result.save(run, video=False)
    doc = json.loads((run / "pose.json").read_text())
    proc = _cli("export", str(run), "--format", "mjcf-keyframe", cache_dir=cache_dir)
    assert proc.returncode == 0, proc.stderr
    assert "humanoid-pose.mjcf-keyframe 1" in proc.stdout
    m = mujoco.MjModel.from_xml_path(str(run / "export-mjcf-keyframe.xml"))
    data = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, data, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "tree_pose"))
    saved_qpos = np.array(doc["qpos"])
    # MuJoCo's compiler makes a key's quaternions unit (the IK's is within 3e-7 of it).
    saved_qpos[3:7] /= np.linalg.norm(saved_qpos[3:7])
    np.testing.assert_allclose(data.qpos, saved_qpos, rtol=0, atol=1e-9)
    out = tmp_path / "motion.csv"
    proc = _cli(
        "export", str(run), "--format", "motion-csv", "--out", str(out), cache_dir=cache_dir
    )
    assert proc.returncode == 0, proc.stderr
    motion = np.loadtxt(out, delimiter=",")
    saved = LearnedPose.load(run).balance.trajectory
    times = np.arange(len(motion)) / 30.0
    assert times[-1] <= saved.time[-1] < times[-1] + 1 / 30  # Standing to the hold's end.
    # The simulation samples every 34 ms: each 30 fps frame lies between two samples.
    q = np.column_stack([np.interp(times, saved.time, c) for c in saved.qpos.T])
    np.testing.assert_allclose(motion[:, :3], q[:, :3], atol=1e-9)
    np.testing.assert_allclose(motion[:, 7:], q[:, 7:], atol=1e-9)
    quat = q[:, 3:7] / np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)  # ~ slerp here.
    np.testing.assert_allclose(motion[:, 3:7][:, [3, 0, 1, 2]], quat, atol=1e-6)
    proc = _cli("export", str(run), "--format", "bvh", cache_dir=cache_dir)
    assert proc.returncode == 2 and "invalid choice" in proc.stderr


def test_runs_index_lists_every_run_once_and_shows_a_damaged_one(
    learned, sitting, cache_dir, tmp_path
):
    root = tmp_path / "runs"
    learned["tree pose"].save(root / "tree", video=False)
    learned["warrior pose"].save(root / "poses" / "warrior", video=False)
    sitting.save(root / "sitting", video=False)
    damaged = root / "broken"
    damaged.mkdir()
    (damaged / "pose.json").write_text('{"schema": "humanoid-pose.run", "schema_version": 1')
    (root / ".humanoid-pose-run-stale").mkdir()  # A staging folder: not a run.
    proc = _cli("report", "--index", str(root), cache_dir=cache_dir)
    assert proc.returncode == 0, proc.stderr
    assert "(4 runs)" in proc.stdout
    html = (root / "index.html").read_text()
    rows = re.findall(r"<tr( class='damaged')?><td", html)
    assert len(rows) == 4 and sum(bool(r) for r in rows) == 1
    for folder in ("tree", "poses/warrior", "sitting"):
        assert html.count(f"href='{folder}/report.html'") == 1
    assert "damaged: " in html and "broken" in html
    assert "fell" not in html.split("sitting/report.html")[0].rsplit("<tr", 1)[-1]
    assert "no consensus" in html
    assert html.count("<img src='tree/still.png'") == 1


def test_sitting_is_reported_honestly(sitting):
    """The paper's failure case, and its rule's at 120 images: BlazePose's sitting skeletons
    vary too much for any split to reach silhouette 0.8, so the hierarchy splits down
    to fewer than 5 poses and stops unconverged (measured: 5 levels, 6 poses left,
    none of them the sitting posture)."""
    result = sitting
    assert not result.converged and not result.clustering.converged
    assert re.match(
        r"cluster would fall below min_cluster_size=5 at level \d+ \(kept \d of \d+ poses",
        result.reason,
    ), result.reason
    assert len(result.clustering.indices) < 10
    assert result.clustering.refinements == 0  # No consensus set grown from a failure.
    # Nothing downstream pretends: no 3D pose, no targets, no balance verdict.
    assert result.pose_3d is None and result.joint_targets is None
    assert result.balance is None
    doc = json.loads(json.dumps(result.to_dict()))
    assert doc["upright"] is None and doc["converged"] is False
    assert doc["clustering"]["reason"] == result.reason


def test_a_reused_out_shows_only_the_new_run(learned, sitting, tmp_path):
    """Issue 15, point 2: a converged run, then a non-converged one into the same
    folder. Nothing of the first run is left to show beside the second's pose.json
    (no still, video, 3D or balance figures, nor the report's picture of the humanoid
    holding the pose); a file of the user's in the folder stays."""
    out = tmp_path / "run"
    first = learned["tree pose"].save(out, video=True)
    assert {"still.png", "video.mp4"} <= set(first)
    old_sheet = (out / "figures" / "final_cluster_sheet.png").read_bytes()
    (out / "notes.txt").write_text("mine")
    (out / "figures" / "mine.png").write_bytes(b"mine")
    paths = sitting.save(out, video=True)
    assert json.loads((out / "pose.json").read_text())["converged"] is False
    for gone in ("still.png", "video.mp4"):
        assert gone not in paths and not (out / gone).exists(), gone
    figures = {p.name for p in (out / "figures").iterdir()}
    assert not figures & {"balance.png", "skeleton_3d.png", "member_views.png"}, figures
    assert figures - {"mine.png"} <= set(RUN_FIGURES), figures
    assert (out / "figures" / "final_cluster_sheet.png").read_bytes() != old_sheet
    html = (out / "report.html").read_text()
    assert "The humanoid holding the pose" not in html and "Balance in physics" not in html
    assert "sitting" in html and (out / "notes.txt").read_text() == "mine"
    assert (out / "figures" / "mine.png").read_bytes() == b"mine"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["figures", "notes.txt", "pose.json", "pose.npz", "report.html"]
    )


def test_bad_arguments():
    with pytest.raises(ValueError, match="query"):
        learn_pose("  ")
    with pytest.raises(ValueError, match="n_images"):
        learn_pose("tree pose", n_images=0)
    for bad in (float("nan"), -0.01, 1.0, "2 %"):
        with pytest.raises(ValueError, match="member_noise"):
            learn_pose("tree pose", member_noise=bad)
        with pytest.raises(ValueError, match="lift_noise"):
            learn_pose("tree pose", lift_noise=bad)
    for bad in (0.0, 1.0, float("nan"), "0.01", True):
        with pytest.raises(ValueError, match="split_alpha"):
            learn_pose("tree pose", split_alpha=bad)
    # Issue 30, finding 8: each failed only after the estimation, as a raw numpy or
    # islice error (or ran: cache_dir="" filled the current folder).
    for name, bad in [
        ("seed", "abc"), ("seed", 1.5), ("seed", -1), ("seed", True),
        ("threshold", "0.8"), ("threshold", 0.0), ("threshold", float("nan")),
        ("n_images", 20.7), ("balance_duration", 0.0), ("balance_duration", 1e9),
        ("balance_duration", "5"), ("cache_dir", ""),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=name):
            learn_pose("tree pose", **{name: bad})
    # Before any image is searched or estimated: the message lists the choices.
    with pytest.raises(UnknownNameError, match="approximate"):
        learn_pose("tree pose", lifter="triangulate")
    with pytest.raises(UnknownNameError, match="blazepose"):
        learn_pose("tree pose", estimator="openpose")
    with pytest.raises(TypeError, match="single_view"):
        learn_pose("tree pose", lifter=object())
    with pytest.raises(TypeError, match="ImageSource"):
        learn_pose("tree pose", source=42, n_images=2)
    # The old keyword still works for one release, with a warning.
    with pytest.warns(DeprecationWarning, match="lifter"):
        with pytest.raises(UnknownNameError):
            learn_pose("tree pose", lift_method="triangulate")


def test_a_cache_that_cannot_be_made_is_a_clear_usage_error(tmp_path, monkeypatch, capsys):
    """Issue 30, finding 8: XDG_CACHE_HOME naming a file gave a NotADirectoryError
    and the misleading "(estimated poses are kept in the cache)"."""
    from humanoid_pose.cli import main
    from humanoid_pose.pipeline import CacheError

    a_file = tmp_path / "not-a-folder"
    a_file.write_text("x")
    monkeypatch.delenv("HUMANOID_POSE_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(a_file))
    with pytest.raises(CacheError, match="cache folder"):
        learn_pose("tree pose", n_images=2)
    code = main(["learn", "tree pose", "--images", "2", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2 and "cache folder" in err and "kept in the cache" not in err, err
    assert main(["learn", "tree pose", "--seed", "-1", "--out", str(tmp_path / "r")]) == 2


class _MirroredLifter:
    """A lifter written outside the package (issue 27, point 1): the approximate
    pose's lift, reflected left-right. One class and one registry line."""

    single_view = "default"
    seen: list = []

    def lift(self, inputs):
        from humanoid_pose.lifting import mirror_3d

        type(self).seen.append(inputs)
        return dataclasses.replace(
            inputs.approximate_3d, keypoints=mirror_3d(inputs.approximate_3d.keypoints)
        )


def test_a_lifter_from_outside_the_package_drives_the_humanoid(cache_dir, tmp_path):
    """Registered by name, it is what learn_pose and the CLI's --lift use; the run's
    3D pose is its answer (seen failing with learn_pose ignoring the registry and
    lifting from the views)."""
    from humanoid_pose.cli import main
    from humanoid_pose.lifting import mirror_3d
    from humanoid_pose.lifting.lifters import LIFTERS, lifter_names, register_lifter

    register_lifter("mirrored-approximate", _MirroredLifter)
    try:
        assert "mirrored-approximate" in lifter_names()
        result = learn_pose(
            "warrior pose", n_images=N_IMAGES, cache_dir=cache_dir, workers=2,
            progress=False, lifter="mirrored-approximate", balance_duration=1.0,
        )  # fmt: skip
        inputs = _MirroredLifter.seen[-1]
        assert len(inputs.members_2d) == len(result.clustering.indices)
        assert inputs.members_px.shape == inputs.members_2d.shape
        np.testing.assert_array_equal(inputs.approximate_2d, result.pose_2d.keypoints)
        np.testing.assert_allclose(
            result.pose_3d.keypoints, mirror_3d(result.pose_3d_approximate.keypoints)
        )
        assert result.ik is not None and result.balance is not None
        # An object works as well as a name.
        again = learn_pose(
            "warrior pose", n_images=N_IMAGES, cache_dir=cache_dir, workers=2,
            progress=False, lifter=_MirroredLifter(), balance_duration=1.0,
        )  # fmt: skip
        np.testing.assert_allclose(again.pose_3d.keypoints, result.pose_3d.keypoints)
        out = tmp_path / "run"
        args = ["learn", "warrior pose", "--images", str(N_IMAGES), "--out", str(out)]
        args += ["--cache-dir", str(cache_dir), "--lift", "mirrored-approximate", "--no-video"]
        args += ["--no-progress"]
        main(args)
        assert (out / "pose.json").is_file() and len(_MirroredLifter.seen) == 3
    finally:
        LIFTERS.pop("mirrored-approximate", None)


class _NobodyEstimator:
    """An estimator written outside the package: finds no one, anywhere."""

    name = "nobody"
    version = "1"

    def estimate(self, image_rgb):
        return []

    def close(self):
        pass


def test_an_estimator_and_a_source_object_from_outside_the_package(tmp_path):
    """learn_pose(estimator=factory, source=ImageSource) uses both: every image is
    estimated by the toy (it finds nobody, so the run says so) and the source's
    name is the run's (seen failing with BlazePose hard-coded: it found the person)."""
    import cv2

    from humanoid_pose.images.sources.folder import LocalFolderSource
    from humanoid_pose.pipeline import NoPoseFoundError

    photos = tmp_path / "photos" / "tree_pose"
    photos.mkdir(parents=True)
    image = np.full((240, 160, 3), 200, np.uint8)
    cv2.circle(image, (80, 60), 20, (30, 30, 30), -1)
    for i in range(3):
        cv2.imwrite(str(photos / f"p{i}.png"), image)
    source = LocalFolderSource(tmp_path / "photos")
    with pytest.raises(NoPoseFoundError, match="plausible"):
        learn_pose(
            "tree pose", source=source, n_images=3, cache_dir=tmp_path / "cache",
            workers=0, progress=False, estimator=_NobodyEstimator,
        )  # fmt: skip
    from humanoid_pose.images.posedb import PoseDatabase

    db = PoseDatabase(tmp_path / "cache" / "poses.sqlite")
    try:
        assert db.estimators() == [("nobody", "1")]
    finally:
        db.close()


def test_approximate_lift_is_the_papers_route(cache_dir):
    result = learn_pose(
        "warrior pose",
        n_images=N_IMAGES,
        cache_dir=cache_dir,
        workers=2,
        progress=False,
        lifter="approximate",
    )
    assert result.pose_3d is result.pose_3d_approximate
    assert result.pose_3d.method == "kinematic" and result.pose_3d.members is None
    assert result.to_dict()["lifting"]["used"] == "approximate"
    assert result.to_dict()["lifting"]["views"] is None
    assert "from the approximate pose" in result.summary_table()


def test_folder_without_usable_images(tmp_path, cache_dir):
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    (tmp_path / "notes.txt").write_text("no image here")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(NoPoseFoundError):
        learn_pose(
            "tree pose", source=f"folder:{tmp_path}", cache_dir=cache_dir, workers=0, progress=False
        )


# ------------------------------------------------------------------ the command
def _cli(*args: str, cache_dir: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    return subprocess.run(
        [sys.executable, "-m", "humanoid_pose.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=cache_dir,
    )


def test_cli_learn_success(learned, cache_dir, tmp_path):
    out = tmp_path / "run"
    proc = _cli(
        "learn",
        "tree pose",
        "--out",
        str(out),
        "--images",
        str(N_IMAGES),
        "--cache-dir",
        str(cache_dir),
        "--no-progress",
        "--no-video",
        cache_dir=cache_dir,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "upright" in proc.stdout and "final silhouette" in proc.stdout
    # --cache-dir holds the lifting's corpus and start table too, not only the poses.
    assert list(cache_dir.glob("corpus_humanoid_*.npz")), sorted(
        p.name for p in cache_dir.iterdir()
    )
    assert list(cache_dir.glob("starts_humanoid_*.npz"))
    assert re.search(r"motion +settle 0\.0 s, .*hold \d+\.\d s", proc.stdout), proc.stdout
    assert re.search(r"purity / recall +final \d\.\d{3} / \d\.\d{3}", proc.stdout), proc.stdout
    doc = json.loads((out / "pose.json").read_text())
    # The command learned what the API learned from the same images and seed.
    api = learned["tree pose"]
    assert doc["converged"] and doc["joint_targets"] == pytest.approx(api.joint_targets, abs=1e-5)
    assert doc["clustering"]["final_size"] == len(api.clustering.indices)
    assert doc["clustering"]["purity"] == pytest.approx(api.scores["final_purity"])
    np.testing.assert_allclose(doc["keypoints"]["approximate_2d"], api.pose_2d.keypoints, atol=1e-6)
    np.testing.assert_allclose(doc["keypoints"]["lifted_3d"], api.pose_3d.keypoints, atol=1e-5)
    # Re-render the saved targets as a still, on the same and on the CMU humanoid.
    for model in ("humanoid", "cmu"):
        still = tmp_path / f"{model}.png"
        proc = _cli(
            "render",
            str(out / "pose.json"),
            "--out",
            str(still),
            "--model",
            model,
            cache_dir=cache_dir,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        image = _read_png(still)
        humanoid = load_humanoid(model)
        if model == "humanoid":  # The run's own balance trajectory, its last frame.
            with np.load(out / "pose.npz") as npz:
                held = npz["balance_qpos"][-1]
                fresh = render.render_still(
                    humanoid, held, camera=render.facing_camera(humanoid, held)
                )
            assert np.abs(image.astype(int) - fresh.astype(int)).mean() < 1.0
        # Not the reference pose: the humanoid moved into the learned one.
        neutral = render.render_still(humanoid, None)
        assert np.abs(image.astype(int) - neutral.astype(int)).mean() > 2.0
    proc = _cli("report", str(out), cache_dir=cache_dir)
    assert proc.returncode == 0 and (out / "report.html").exists()


_NATIVE_CHATTER = ("XNNPACK", "feedback_manager", "absl::InitializeLog", "NORM_RECT")


def test_cli_console_is_quiet_and_verbose_on_request(tmp_path):
    """A normal run estimates (fresh cache, two workers) and prints none of MediaPipe's
    or TensorFlow Lite's native log lines; -v lets them through."""
    for verbose in (False, True):
        cache = tmp_path / f"cache{int(verbose)}"
        args = ["-v"] if verbose else []
        proc = _cli(
            *args,
            "learn",
            "standing",
            "--images",
            "12",
            "--workers",
            "2",
            "--no-video",
            "--no-progress",
            "--cache-dir",
            str(cache),
            "--out",
            str(tmp_path / f"run{int(verbose)}"),
            cache_dir=tmp_path,
        )
        assert proc.returncode in (0, 3), proc.stderr[-3000:]
        chatter = [w for w in _NATIVE_CHATTER if w in proc.stderr]
        if verbose:
            assert chatter, proc.stderr[-2000:]
        else:
            assert not chatter, proc.stderr[-2000:]
            assert "images retrieved" in proc.stdout


def test_cli_catalog_lists_postures(tmp_path):
    proc = _cli("catalog", cache_dir=tmp_path)
    assert proc.returncode == 0
    for name in ("tree pose", "warrior pose", "standing"):
        assert get_posture(name).name in proc.stdout


def test_cli_unknown_keyword(tmp_path):
    proc = _cli(
        "learn",
        "flying carpet pose",
        "--out",
        str(tmp_path / "x"),
        "--cache-dir",
        str(tmp_path),
        "--no-progress",
        cache_dir=tmp_path,
    )
    assert proc.returncode in (2, 3)
    assert "Traceback" not in proc.stderr
    assert "tree pose" in proc.stderr and "folder:PATH" in proc.stderr  # Lists the choices.


def test_cli_folder_with_corrupt_files(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(b"\xff\xd8\xff garbage")
    (folder / "b.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 10)
    proc = _cli(
        "learn",
        "tree pose",
        "--source",
        f"folder:{folder}",
        "--out",
        str(tmp_path / "run"),
        "--cache-dir",
        str(tmp_path),
        "--no-progress",
        "--workers",
        "0",
        cache_dir=tmp_path,
    )
    assert proc.returncode == 3, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    assert "plausible" in proc.stderr or "no images" in proc.stderr


def test_cli_usage_errors(tmp_path):
    assert _cli("learn", cache_dir=tmp_path).returncode == 2
    proc = _cli("learn", "tree pose", "--out", str(tmp_path), "--images", "0", cache_dir=tmp_path)
    assert proc.returncode == 2 and "--images" in proc.stderr
    proc = _cli(
        "learn", "tree pose", "--out", str(tmp_path), "--source", "ftp:x", cache_dir=tmp_path
    )
    assert proc.returncode == 2 and "library" in proc.stderr
    proc = _cli(
        "learn", "tree pose", "--out", str(tmp_path), "--model", "/no/such.xml", cache_dir=tmp_path
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_coco_annotations_skip_estimation(tmp_path, cache_dir):
    """Annotated skeletons (COCO-17) go straight to clustering: no estimator runs."""
    from itertools import islice

    from humanoid_pose.images.sources.coco import COCO_KEYPOINTS
    from humanoid_pose.images.sources.library import RenderedLibrary
    from humanoid_pose.skeleton import KEYPOINT_INDEX

    images, annotations = [], []
    for i, rec in enumerate(islice(RenderedLibrary(seed=3).search("warrior pose", 80), 80)):
        truth = rec.metadata["ground_truth"]
        kp = np.asarray(truth["keypoints_2d"], dtype=float)
        if truth["group"] == "empty" or not np.isfinite(kp).all():
            continue
        head = kp[0]
        coco = {  # COCO-17 from our 14: the ears at the head keypoint, as a side view has.
            "nose": head,
            "left_eye": head,
            "right_eye": head,
            "left_ear": head,
            "right_ear": head,
        }
        for name, k in KEYPOINT_INDEX.items():
            if name not in ("head", "neck"):
                coco[name] = kp[k]
        flat = []
        for name in COCO_KEYPOINTS:
            flat += [float(coco[name][0]), float(coco[name][1]), 2]
        images.append({"id": i, "file_name": f"img_{i:03d}.jpg", "width": 640, "height": 480})
        annotations.append(
            {
                "id": i,
                "image_id": i,
                "category_id": 1,
                "iscrowd": 0,
                "num_keypoints": 17,
                "keypoints": flat,
            }
        )
    path = tmp_path / "warrior.json"
    path.write_text(
        json.dumps(
            {
                "images": images,
                "annotations": annotations,
                "categories": [{"id": 1, "name": "person"}],
            }
        )
    )
    result = learn_pose(
        "warrior pose",
        source=f"coco:{path}",
        n_images=80,
        cache_dir=cache_dir,
        workers=0,
        progress=False,
    )
    assert result.counts["retrieved"] == len(images)
    assert result.counts["detections"] == len(images)  # Every annotation, once.
    assert result.converged, result.reason
    assert (
        _best_pa_mpjpe(result.pose_3d.keypoints, "warrior pose")
        < EXPECTED["warrior pose"]["pa_mpjpe"]
    )


def test_cli_damaged_run_folder_is_one_clear_sentence(tmp_path):
    # A run folder whose pose.json is not JSON: exit code 1, one sentence saying so.
    run = tmp_path / "run"
    run.mkdir()
    (run / "pose.json").write_text("{ not json")
    proc = _cli("report", str(run), cache_dir=tmp_path)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and "is not JSON" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_cli_unexpected_failure_is_one_sentence(tmp_path, capsys, monkeypatch):
    # A bug (here a RuntimeError from the loader): one sentence with exit code 1, the
    # traceback only with -v.
    from humanoid_pose import cli

    def bug(cls, run_dir):
        raise RuntimeError("a bug")

    monkeypatch.setattr(LearnedPose, "load", classmethod(bug))
    assert cli.main(["report", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "failed: RuntimeError: a bug" in err
    assert cli.main(["-v", "report", str(tmp_path)]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_a_run_whose_still_cannot_be_rendered_is_still_saved(learned, tmp_path, monkeypatch):
    """Issue 30, finding 5: with no working OpenGL backend the whole pipeline ran,
    then exited 1 with an empty run folder: no pose.json, no joint targets."""
    from humanoid_pose.errors import PartlySavedError, RenderError
    from humanoid_pose.pictures import render

    def no_gl(*args, **kwargs):
        raise RenderError("no OpenGL backend works (test)")

    monkeypatch.setattr(render, "render_still", no_gl)
    out = tmp_path / "run"
    with pytest.raises(PartlySavedError, match="without still.png and video.mp4") as info:
        learned["tree pose"].save(out)
    assert info.value.exit_code == 4
    assert {"pose.json", "pose.npz", "report.html"} <= set(info.value.written)
    assert not (out / "still.png").exists() and not (out / "video.mp4").exists()
    loaded = LearnedPose.load(out)
    assert loaded.joint_targets == pytest.approx(learned["tree pose"].joint_targets)


def test_a_backend_that_does_not_render_is_a_usage_error_before_the_search(
    tmp_path, monkeypatch, capsys
):
    """Issue 30, finding 5: MUJOCO_GL naming a backend that cannot render here is
    found before anything is searched or estimated (exit 2, in about a second)."""
    from humanoid_pose.cli import main

    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    cache = tmp_path / "cache"
    code = main(["learn", "tree pose", "--out", str(tmp_path / "run"), "--cache-dir", str(cache)])
    err = capsys.readouterr().err
    assert code == 2 and "MUJOCO_GL=no-such-backend does not render" in err, err
    assert not cache.exists()  # Nothing searched, nothing estimated.


def test_copies_are_reported_and_keep_their_own_provenance(real_people_dir, tmp_path):
    """Issue 30, finding 1: folder B holding folder A's photos under other names,
    learned after A with the same cache, got A's record ids for every detection
    (image_index -1, the contact sheet showing one photo many times); copies within
    one search were not reported. Real photos, copied into tmp_path only."""
    import shutil

    from humanoid_pose.pipeline import retrieve_detections

    photos = sorted(real_people_dir.glob("*.jpg"))[:3]
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    for p in photos[:2]:
        shutil.copy(p, a / p.name)
        shutil.copy(p, b / f"renamed_{p.name}")
    shutil.copy(photos[2], b / photos[2].name)
    shutil.copy(photos[2], b / f"copy_of_{photos[2].name}")  # A copy within B.
    cache = tmp_path / "cache"
    kwargs = dict(cache_dir=cache, workers=0, progress=False)
    first = retrieve_detections("person", f"folder:{a}", 10, **kwargs)
    assert first.duplicates == {}
    second = retrieve_detections("person", f"folder:{b}", 10, **kwargs)
    ids = {r.id for r in second.records}
    assert len(ids) == 4 and len(second.detections)
    assert set(second.detections.record_ids) <= ids  # B's own names, not A's.
    # The folder lists "copy_of_..." first: the later name is the copy of the earlier.
    assert second.duplicates == {photos[2].name: f"copy_of_{photos[2].name}"}
    # One content, one detection of it.
    assert len(set(second.detections.content_hashes)) == len(second.detections.content_hashes)


def test_content_hashes_of_records(tmp_path):
    from humanoid_pose.images.posedb import PoseDatabase

    with PoseDatabase(tmp_path / "p.sqlite") as db:
        for i, h in enumerate(["h0", "h1", "h0"]):
            db.add_record({"id": f"r{i}", "source": "folder"}, h)
        db.add_record({"id": "r0", "source": "library"}, "h9")
        db.commit()
        assert db.content_hashes(["r0", "r2", "nope"], source="folder") == {"r0": "h0", "r2": "h0"}
        assert db.content_hashes(["r1"]) == {"r1": "h1"}
