"""Hostile and odd run folders and arguments (issue 15, points 1, 6, 10): each test
is the attack itself, against the real command (``humanoid_pose.cli.main``).

The run folders here are written by hand, as a saved run's ``pose.json`` and
``pose.npz`` look (schema 4, no images), so the report can be rebuilt from them in
seconds; the re-used ``--out`` after a converged run is tests/test_pipeline.py's.
"""

from __future__ import annotations

import base64
import copy
import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from humanoid_pose import cli
from humanoid_pose.errors import HumanoidPoseError
from humanoid_pose.run.learned import LearnedPose
from humanoid_pose.skeleton import normalize
from tests.fake_web import make_image
from tests.utils import STANDING_2D

SECRET_PNG = make_image(11)  # A PNG somewhere else, which a report must never embed.
PRECIOUS = b"not yours to overwrite\n"


def _document(converged: bool = True) -> dict:
    """A schema-4 pose.json of a run on 12 plausible poses, converged or not."""
    rng = np.random.default_rng(0)
    pose_3d = np.c_[
        rng.normal(0, 0.05, 14), (STANDING_2D[:, 0] - 50) / 100, 1.7 - STANDING_2D[:, 1] / 100
    ]
    doc = {
        "schema": "humanoid-pose/learned-pose",
        "schema_version": 4,
        "package_version": "0.1.0",
        "query": "tree pose",
        "source": "library",
        "seed": 0,
        "threshold": 0.8,
        "model": "humanoid",
        "converged": converged,
        "reason": "silhouette 0.85 >= 0.8" if converged else "cluster would fall below 5",
        "upright": True if converged else None,
        "joint_targets": {"left_hip_x": -0.4, "right_knee": 0.2} if converged else None,
        "qpos": [0.0] * 7 if converged else None,
        "keypoints": {
            "approximate_2d": normalize(STANDING_2D).tolist(),
            "median_2d": normalize(STANDING_2D).tolist(),
        },
        "lifting": None,
        "ik": None,
        "balance": None,
        "clustering": {
            "converged": converged,
            "threshold": 0.8,
            "metric": "sqeuclidean",
            "reason": "test",
            "stopping_rule": "unimodal",
            "n_input": 12,
            "final_size": 6,
            "levels": [
                {
                    "level": 1,
                    "kept_size": 6,
                    "discarded_size": 6,
                    "kept_silhouette": 0.85,
                    "discarded_silhouette": 0.3,
                    "silhouette_method": "exact",
                }
            ],
            "consensus": {"size": 6, "hierarchy_size": 6, "radius": None, "swapped_labels": 0},
        },
        "counts": {"retrieved": 12, "plausible": 12, "final_cluster": 6},
        "timings": {"search": 0.1},
        "provenance": [
            {
                "id": "library/tree/0001",
                "source": "library",
                "url": "https://example.org/0001.png",
                "licence": "CC0-1.0",
                "attribution": "humanoid-pose",
                "in_final_cluster": True,
            }
        ],
    }
    if converged:
        doc["keypoints"]["lifted_3d"] = pose_3d.tolist()
        doc["lifting"] = {
            "used": "approximate",
            "method": "kinematic",
            "reprojection_error": 0.01,
            "depth_source": ["people"] * 13 + ["prior"],
            "approximate": {"method": "kinematic", "reprojection_error": 0.01},
        }
        doc["keypoints"]["lifted_3d_approximate"] = pose_3d.tolist()
        doc["ik"] = {
            "converged": True,
            "iterations": 12,
            "support": ["left"],
            "com_margin": 0.03,
            "direction_error_deg": [1.0] * 10,
        }
        doc["balance"] = {
            "upright": True,
            "fell_at": None,
            "fell_phase": None,
            "phases": [{"name": "settle", "start": 0.0}, {"name": "hold", "start": 1.0}],
            "repaired": False,
        }
    return doc


def _write_run(folder: Path, doc: dict | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    doc = _document() if doc is None else doc
    (folder / "pose.json").write_text(json.dumps(doc))
    rng = np.random.default_rng(1)
    np.savez(
        folder / "pose.npz",
        features=rng.normal(size=(12, 28)),
        final_cluster=np.arange(6),
        level_1_kept=np.arange(6),
        level_poses_2d=normalize(STANDING_2D)[None],
    )
    return folder


def _cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _plant(link: Path, target: Path) -> None:
    link.parent.mkdir(parents=True, exist_ok=True)
    os.symlink(target, link)


# --------------------------------------------------- point 1: links planted in a run folder


def test_report_replaces_planted_figure_links_and_leaves_their_targets(tmp_path, capsys):
    run = _write_run(tmp_path / "run")
    victims = {name: tmp_path / f"victim_{name}" for name in ("pca.png", "silhouettes.png")}
    for name, victim in victims.items():
        victim.write_bytes(PRECIOUS)
        _plant(run / "figures" / name, victim)
    code, _, err = _cli(["report", str(run)], capsys)
    assert code == 0, err
    for name, victim in victims.items():
        assert victim.read_bytes() == PRECIOUS, f"{name} was written through its link"
        figure = run / "figures" / name
        assert not figure.is_symlink() and figure.read_bytes()[:4] == b"\x89PNG"


def test_report_never_embeds_a_planted_still_or_contact_sheet(tmp_path, capsys):
    run = _write_run(tmp_path / "run")
    secret = tmp_path / "elsewhere" / "secret.png"
    secret.parent.mkdir()
    secret.write_bytes(SECRET_PNG)
    _plant(run / "still.png", secret)
    _plant(run / "figures" / "final_cluster_sheet.png", secret)
    code, _, err = _cli(["report", str(run)], capsys)
    assert code == 0, err
    html = (run / "report.html").read_text()
    assert base64.b64encode(SECRET_PNG).decode() not in html
    assert secret.read_bytes() == SECRET_PNG


def test_a_figures_folder_that_is_a_link_is_replaced_not_written_into(tmp_path, capsys):
    run = _write_run(tmp_path / "run")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    _plant(run / "figures", elsewhere)
    code, _, err = _cli(["report", str(run)], capsys)
    assert code == 0, err
    assert list(elsewhere.iterdir()) == []
    assert (run / "figures").is_dir() and not (run / "figures").is_symlink()
    assert (run / "figures" / "pca.png").is_file()


@pytest.mark.parametrize(
    "name", ["pose.json", "pose.npz", "report.html", "pose.json.tmp", "report.html.tmp"]
)
def test_save_replaces_planted_links_and_temporary_names(tmp_path, name):
    """A link at a run file's name, or at the temporary name it was once written to
    (``pose.json.tmp``), is replaced; the file it points at keeps its bytes."""
    loaded = LearnedPose.load(_write_run(tmp_path / "src", _document(converged=False)))
    out = tmp_path / "out"
    victim = tmp_path / "victim"
    victim.write_bytes(PRECIOUS)
    _plant(out / name, victim)
    paths = loaded.save(out, video=False)
    assert victim.read_bytes() == PRECIOUS
    assert json.loads(paths["pose.json"].read_text())["query"] == "tree pose"
    assert not (out / "pose.json").is_symlink() and not (out / "report.html").is_symlink()


# ------------------------------------------ point 6: a bad --out fails before the search


def _unwritable_outs(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / "a_file").write_text("x")
    outs = {"an existing file": tmp_path / "a_file", "inside a file": tmp_path / "a_file" / "run"}
    if Path("/sys").is_dir():  # sysfs refuses new folders, even to root.
        outs["a read-only place"] = Path("/sys/humanoid-pose-test-run")
    return outs


@pytest.mark.parametrize("case", ["an existing file", "inside a file", "a read-only place"])
def test_an_unusable_out_fails_before_the_search(tmp_path, capsys, monkeypatch, case):
    import humanoid_pose.pipeline as pipeline

    outs = _unwritable_outs(tmp_path)
    if case not in outs:
        pytest.skip("no sysfs here")
    searched = []

    def no_search(*args, **kwargs):
        searched.append(args)
        raise AssertionError("searched although --out is unusable")

    monkeypatch.setattr(pipeline, "retrieve_detections", no_search)
    out = outs[case]
    code, _, err = _cli(["learn", "tree pose", "--out", str(out), "--no-progress"], capsys)
    assert not searched
    assert code == 2, err
    assert str(out) in err and "Traceback" not in err
    assert not (tmp_path / "a_file").is_dir()


def test_the_cache_reassurance_is_printed_only_where_true(tmp_path, capsys, monkeypatch):
    """render and report estimate nothing: their failures say nothing of the cache;
    a learn run's failure after estimation does."""
    import humanoid_pose.pipeline as pipeline

    run = _write_run(tmp_path / "run")

    def broken(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(LearnedPose, "load", classmethod(broken))
    for argv in (["report", str(run)], ["render", str(run), "--out", str(tmp_path / "a.png")]):
        code, _, err = _cli(argv, capsys)
        assert code == 1 and "disk on fire" in err, err
        assert "cache" not in err, err
    monkeypatch.setattr(pipeline, "retrieve_detections", broken)
    code, _, err = _cli(
        ["learn", "tree pose", "--out", str(tmp_path / "new"), "--cache-dir", str(tmp_path)],
        capsys,
    )
    assert code == 1 and "disk on fire" in err and "kept in the cache" in err, err
    assert not (tmp_path / "new").exists()  # The --out check leaves nothing behind.


# ------------------------------------------------------------ point 10: smaller things


@pytest.mark.parametrize("query", ["", "   "])
def test_an_empty_query_is_a_usage_error(tmp_path, capsys, query):
    code, _, err = _cli(["learn", query, "--out", str(tmp_path / "run")], capsys)
    assert code == 2, err
    assert "query" in err and "Traceback" not in err


def _edit(doc: dict, path: tuple, value) -> dict:
    doc = copy.deepcopy(doc)
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


_DELETE = object()
_TAMPERED = [
    (("query",), _DELETE, "query"),
    (("query",), 3, "query"),
    (("seed",), "zero", "seed"),
    (("converged",), "yes", "converged"),
    (("clustering", "levels"), "many", "clustering.levels"),
    (("clustering", "levels", 0, "kept_silhouette"), None, "clustering.levels[0].kept_silhouette"),
    (("clustering", "consensus", "size"), "six", "clustering.consensus.size"),
    (("keypoints", "approximate_2d"), [[0.5, 0.5]], "keypoints.approximate_2d"),
    (("keypoints", "lifted_3d"), "up", "keypoints.lifted_3d"),
    (("ik", "support"), 3, "ik.support"),
    (("ik",), [1, 2], "ik"),
    (("balance", "phases"), [{"name": "hold"}], "balance.phases[0].start"),
    (("balance", "upright"), _DELETE, "balance.upright"),
    (("joint_targets", "left_hip_x"), "bent", "joint_targets.left_hip_x"),
    (("provenance",), {"id": 1}, "provenance"),
    (("schema_version",), "4", "version"),
    (("threshold",), 10**400, "threshold"),  # Past any float.
    (("timings", "search"), -(10**400), "timings.search"),
    (("lifting", "ambiguity"), 3, "lifting.ambiguity"),
    (("lifting", "depth_source"), ["people"] * 13, "lifting.depth_source"),
    (("lifting", "depth_source"), ["up"] * 14, "lifting.depth_source"),
    (("clustering", "stopping_rule"), 7, "clustering.stopping_rule"),
    # Issue 30, finding 7: each loaded silently, or failed later in the report.
    (("keypoints", "lifted_3d", 0, 0), float("nan"), "keypoints.lifted_3d"),
    (("qpos",), [0.0] * 3, "qpos"),
    (("schema_version",), -5, "version"),
    (("counts", "retrieved"), -1, "counts.retrieved"),
    (("clustering", "n_input"), -1, "clustering.n_input"),
]


@pytest.mark.parametrize("path,value,named", _TAMPERED, ids=[t[2] for t in _TAMPERED])
def test_a_tampered_field_is_a_clear_error_naming_it(tmp_path, capsys, path, value, named):
    run = _write_run(tmp_path / "run", _edit(_document(), path, value))
    with pytest.raises(HumanoidPoseError, match=named.replace("[", r"\[").replace("]", r"\]")):
        LearnedPose.load(run)
    code, _, err = _cli(["report", str(run)], capsys)
    assert code == 1 and named in err, err
    assert "KeyError" not in err and "TypeError" not in err and "Traceback" not in err


def _paths(doc, prefix=()):
    """Every path into the document (object keys and list positions)."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:2]):
            yield from _paths(v, (*prefix, i))


_ALL_PATHS = [p for p in _paths(_document()) if p]
_JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.sampled_from([10**400, -(10**400), 2**63])
    | st.floats(allow_nan=False)
    | st.text(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=6,
)


# Derandomized and without an example database, as tests/test_hostile_inputs.py: the
# same 150 examples every run, nothing written into the tree.
@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(path=st.sampled_from(_ALL_PATHS), value=_JSON | st.just(_DELETE))
def test_any_field_value_loads_or_is_a_clear_error(tmp_path, path, value):
    run = _write_run(tmp_path / "run", _edit(_document(), path, value))
    try:
        loaded = LearnedPose.load(run)
    except HumanoidPoseError:
        return
    loaded.summary_table()  # What loaded is usable: the summary reads every section.


@pytest.mark.parametrize("version", [1, 2, 3])
def test_older_schemas_still_load_and_report(tmp_path, capsys, version):
    """Schema 3 had no consensus step, 2 a single lift, 1 no motion phases."""
    doc = _document()
    doc["schema_version"] = version
    del doc["clustering"]["consensus"]
    if version < 3:
        doc["lifting"] = {"method": "kinematic", "reprojection_error": 0.01, "candidates": 3}
        del doc["keypoints"]["lifted_3d_approximate"]
    if version < 2:
        del doc["balance"]["phases"], doc["balance"]["fell_phase"]
    loaded = LearnedPose.load(_write_run(tmp_path / "run", doc))
    assert loaded.converged and loaded.pose_3d.method == "kinematic"
    assert (loaded.pose_3d_approximate is None) == (version < 3) and loaded.balance.upright
    assert "consensus" not in loaded.summary_table()
    code, _, err = _cli(["report", str(tmp_path / "run")], capsys)
    assert code == 0, err


def test_a_verdict_without_a_fall_time_still_reports(tmp_path, capsys):
    """upright false with fell_at null (an edited pose.json): a report, not a TypeError."""
    doc = _document()
    doc["balance"]["upright"] = False
    run = _write_run(tmp_path / "run", doc)
    code, _, err = _cli(["report", str(run)], capsys)
    assert code == 0, err
    assert "fell" in (run / "report.html").read_text()
    assert "balance" in (table := LearnedPose.load(run).summary_table()) and "fell" in table


def test_save_removes_what_a_killed_run_left_and_keeps_the_users_files(tmp_path):
    """A run killed mid-save leaves its temporary folder; the next save removes it (and
    the earlier run's files), and leaves the user's own files, in figures/ too."""
    out = _write_run(tmp_path / "out", _document(converged=False))
    (out / ".humanoid-pose-run-killed").mkdir()
    (out / ".humanoid-pose-run-killed" / "pose.json").write_text("{}")
    (out / "still.png").write_bytes(SECRET_PNG)  # What an earlier, converged run drew.
    (out / "figures").mkdir()
    (out / "figures" / "balance.png").write_bytes(SECRET_PNG)
    (out / "figures" / "mine.txt").write_text("mine")
    (out / "notes.txt").write_text("mine")
    LearnedPose.load(out).save(out, video=False)
    assert sorted(p.name for p in out.iterdir()) == [
        "figures",
        "notes.txt",
        "pose.json",
        "pose.npz",
        "report.html",
    ]
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert figures == ["levels.png", "mine.txt", "pca.png", "silhouettes.png"], figures


def test_the_stopping_rule_and_depth_sources_load_and_report(tmp_path, capsys):
    run = _write_run(tmp_path / "run", _document())
    loaded = LearnedPose.load(run)
    assert loaded.clustering.stopping_rule == "unimodal"
    assert loaded.pose_3d.depth_source == ("people",) * 13 + ("prior",)
    table = loaded.summary_table()
    assert "unimodal" in table
    # Older runs say nothing of either: the paper's rule, depth not assessed.
    doc = _document()
    del doc["clustering"]["stopping_rule"], doc["lifting"]["depth_source"]
    old = LearnedPose.load(_write_run(tmp_path / "old", doc))
    assert old.clustering.stopping_rule == "silhouette" and old.pose_3d.depth_source is None


def _npy_header(shape: tuple[int, ...]) -> bytes:
    """An .npy header claiming ``shape`` of float64, with no data behind it."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f8", "fortran_order": False, "shape": shape}
    )
    return buf.getvalue()  # The magic string, then the header.


def test_an_edited_npz_is_refused_or_skipped_before_it_is_read(tmp_path):
    """Issue 30, finding 7: a member header claiming shape (10**13,) was a
    MemoryError; an unknown member was read whole (2.4 GB for a 2.4 MB file); an
    index of 10**9 into the plausible poses was an IndexError in the report."""
    import zipfile

    run = _write_run(tmp_path / "run")
    with zipfile.ZipFile(run / "pose.npz", "a") as archive:
        archive.writestr("not_ours.npy", _npy_header((10**13,)))
    loaded = LearnedPose.load(run)  # The unknown member is skipped unread.
    assert "not_ours" not in loaded.arrays
    with zipfile.ZipFile(run / "pose.npz", "a") as archive:
        archive.writestr("balance_qpos.npy", _npy_header((10**13,)))
    with pytest.raises(HumanoidPoseError, match="balance_qpos claims"):
        LearnedPose.load(run)
    run2 = _write_run(tmp_path / "run2")
    np.savez(run2 / "pose.npz", final_cluster=np.array([0, 10**9]))
    with pytest.raises(HumanoidPoseError, match="final_cluster.*below n_input"):
        LearnedPose.load(run2)


@pytest.mark.parametrize(
    "edit",
    ["nan", "columns", "reversed"],
)
def test_an_edited_trajectory_is_a_clear_error(tmp_path, edit):
    """Issue 30, finding 7: render on a NaN, 3-column or time-reversed balance_qpos
    was a generic ValueError deep in the replay."""
    run = _write_run(tmp_path / "run")
    t = np.linspace(0.0, 1.0, 5)
    q = np.zeros((5, 7))
    if edit == "nan":
        q[2, 3] = np.nan
    elif edit == "columns":
        q = np.zeros((5, 3))
    else:
        t = t[::-1]
    with np.load(run / "pose.npz") as npz:
        arrays = dict(npz)
    np.savez(run / "pose.npz", **arrays, balance_time=t, balance_qpos=q)
    with pytest.raises(HumanoidPoseError, match="balance_"):
        LearnedPose.load(run)


def test_one_writer_at_a_time(tmp_path):
    """Issue 30, findings 2 and 3: two learns into one --out deleted each other's
    staging folders (the folder ended with no still and no sheets), and a report
    during a learn described the other run. A writer now holds the folder (flock on
    the folder itself): the second waits, or after its wait fails with exit 2."""
    import subprocess
    import sys
    import time

    from humanoid_pose.run.folder import RunFolderBusyError, locked_run_folder

    folder = tmp_path / "run"
    folder.mkdir()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDONLY); "
            "fcntl.flock(fd, fcntl.LOCK_EX); print('held', flush=True); time.sleep(2)",
            str(folder),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunFolderBusyError, match="another humanoid-pose process") as info:
            with locked_run_folder(folder, wait=0.3):
                pass
        assert info.value.exit_code == 2
        t0 = time.monotonic()
        with locked_run_folder(folder, wait=30.0):  # Waits for the holder to finish.
            waited = time.monotonic() - t0
        assert 0.5 < waited < 30.0
        assert sorted(p.name for p in folder.iterdir()) == []  # No lock file left.
    finally:
        holder.kill()
        holder.wait()
