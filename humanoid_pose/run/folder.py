"""The run folder: what a run writes, and reading it back.

The folder's schema is :mod:`humanoid_pose.run.schema` (``pose.json``, versioned,
and ``pose.npz``), its reader :mod:`humanoid_pose.run.load` (field by field), the
typed records a loaded run's stages come back as :mod:`humanoid_pose.run.records`,
its report :mod:`humanoid_pose.run.report`; all are re-exported here.

Writing: everything into a fresh folder first, then swapped in. A run owns its
output folder's run files (:data:`RUN_ENTRIES`, and in ``figures/``
:data:`RUN_FIGURES`): every one is written into a new temporary folder inside it
(created exclusively, so nothing can be planted there), then each old entry is
removed (a link itself, never its target) and the new one renamed into place,
``pose.json`` last. A file the earlier run wrote and this one does not (the still
and video of a converged run before a non-converged one) is gone; other files in
the folder are left alone.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from humanoid_pose._deprecated import moved_names
from humanoid_pose._files import permissions, remove_entry, replace_atomically
from humanoid_pose._json import write_json_atomic
from humanoid_pose.errors import PartlySavedError, RenderError, RunFolderError
from humanoid_pose.run import report as run_report
from humanoid_pose.run.records import RunResult
from humanoid_pose.run.schema import npz_arrays, to_document

__all__ = [
    "RUN_ENTRIES",
    "RUN_FIGURES",
    "RunFolderBusyError",
    "check_output_folder",
    "locked_run_folder",
    "save_run",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "SCHEMA": "humanoid_pose.run.schema",
        "SCHEMA_VERSION": "humanoid_pose.run.schema",
        "SavedBalance": "humanoid_pose.run.records",
        "SavedClustering": "humanoid_pose.run.records",
        "SavedIK": "humanoid_pose.run.records",
        "SavedLevel": "humanoid_pose.run.records",
        "SavedMembers": "humanoid_pose.run.records",
        "SavedPose2D": "humanoid_pose.run.records",
        "SavedPose3D": "humanoid_pose.run.records",
        "SavedTrajectory": "humanoid_pose.run.records",
        "read_run": "humanoid_pose.run.load",
    },
)

RUN_ENTRIES = ("pose.json", "pose.npz", "video.mp4", "still.png", "report.html", "figures")
"""What a run writes into its folder; a new run replaces all of them."""
RUN_FIGURES = (
    "pca.png",
    "silhouettes.png",
    "purity.png",
    "levels.png",
    "final_cluster_sheet.png",
    "discarded_sheet.png",
    "skeleton_3d.png",
    "member_views.png",
    "balance.png",
)
"""What a run writes into ``figures/``; other files a user put there stay."""
_STAGING_PREFIX = ".humanoid-pose-run-"  # The temporary folder a run is written into.


def check_output_folder(out_dir: str | Path) -> Path:
    """Check that a run folder can be written there, before any work is done.

    The folder (and missing parents) is created to try, and a file is written in
    it and removed; what this check created is removed again.

    Args:
        out_dir: The run folder.

    Returns:
        ``out_dir`` as a Path.

    Raises:
        RunFolderError: When it is an existing file, or cannot be created or written.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"{out}: exists and is not a folder.")
    created = []
    probe = out
    while not probe.exists() and probe != probe.parent:
        created.append(probe)
        probe = probe.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=_STAGING_PREFIX, dir=out)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise RunFolderError(f"{out}: cannot write a run folder there ({exc}).") from None
    finally:
        for path in created:  # Innermost first.
            try:
                path.rmdir()
            except OSError:
                break
    return out


_LOCK_WAIT = 600.0  # How long a second writer of one run folder waits for the first [s].


class RunFolderBusyError(RunFolderError):
    """Another process is writing the run folder (exit 2: choose another --out)."""

    exit_code = 2


@contextmanager
def locked_run_folder(out_dir: str | Path, *, wait: float = _LOCK_WAIT) -> Iterator[Path]:
    """Hold the run folder for one writer: an exclusive ``flock`` on the folder itself.

    Two ``learn`` runs into one ``--out`` each deleted the other's staging folder as
    stale, and a ``report`` during a ``learn`` described the other run. The second
    writer now waits for the first (polling, at most ``wait`` seconds), then has the
    folder alone; no lock file is added to the folder. Under the lock any staging
    folder but one's own is a dead run's.

    Raises:
        RunFolderBusyError: When the folder is still held after ``wait`` seconds.
    """
    out = Path(out_dir)
    fd = os.open(out, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        deadline = time.monotonic() + wait
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise RunFolderBusyError(
                        f"{out} is being written by another humanoid-pose process "
                        f"(waited {wait:.0f} s); give another --out or wait for it."
                    ) from None
                time.sleep(0.2)
        yield out
    finally:
        os.close(fd)  # Closing the descriptor releases the lock.


def save_run(result: RunResult, out_dir: str | Path, *, video: bool = True) -> dict[str, Path]:
    """Write the run folder of ``result`` (see the module docstring).

    Args:
        result: The run.
        out_dir: Folder to write; created if needed. The run files of an earlier
            run there are replaced or removed.
        video: Render ``video.mp4`` (needs an OpenGL backend).

    Returns:
        Name -> path of every file written.

    Raises:
        PartlySavedError: After the folder is written, when the still and video
            could not be rendered (no OpenGL backend): ``pose.json``, ``pose.npz``
            and the report are there, the error names them (exit code 4).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with locked_run_folder(out):
        return _save_locked(result, out, video)


def _save_locked(result: RunResult, out: Path, video: bool) -> dict[str, Path]:
    stage = Path(tempfile.mkdtemp(prefix=_STAGING_PREFIX, dir=out))
    render_failed = None
    try:
        written: dict[str, Path] = {}
        if result.converged and result.ik is not None:
            t0 = time.perf_counter()
            try:
                written.update(_render_outputs(result, stage, video=video))
            except RenderError as exc:  # The pose, the targets and the report still count.
                render_failed = exc
                for name in ("still.png", "video.mp4"):
                    remove_entry(stage / name)
            result.timings["video" if video else "still"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        written.update(run_report.write_contact_sheets(result, stage))
        written["report.html"] = run_report.write_run_report(result, stage)
        result.timings["report"] = time.perf_counter() - t0
        with replace_atomically(stage / "pose.npz") as tmp:
            np.savez_compressed(tmp, **npz_arrays(result))
        written["pose.npz"] = stage / "pose.npz"
        written["pose.json"] = write_json_atomic(stage / "pose.json", to_document(result))
        _swap_in(stage, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    paths = {name: out / path.relative_to(stage) for name, path in written.items()}
    if render_failed is not None:
        raise PartlySavedError(
            f"the run is saved in {out} ({', '.join(sorted(paths))}) but without "
            f"still.png{' and video.mp4' if video else ''}: {render_failed}",
            paths,
        )
    return paths


def _swap_in(stage: Path, out: Path) -> None:
    """Replace ``out``'s run entries by ``stage``'s, pose.json last."""
    if (stage / "figures").is_dir():
        os.chmod(stage / "figures", permissions(0o777))  # mkdtemp's 0700 otherwise.
    try:
        remove_entry(out / "pose.json")  # First: no folder claims a half-swapped run.
        for name in RUN_ENTRIES[1:] + RUN_ENTRIES[:1]:
            if name == "figures":
                _swap_figures(stage / name, out / name)
                continue
            remove_entry(out / name)
            if os.path.lexists(stage / name):
                os.replace(stage / name, out / name)
        # Under the folder's lock no other run is writing: these were left by one
        # that was killed.
        for stale in out.glob(_STAGING_PREFIX + "*"):
            if stale != stage and stale.is_dir() and not stale.is_symlink():
                shutil.rmtree(stale, ignore_errors=True)
    except OSError as exc:
        raise RunFolderError(f"cannot write the run folder {out}: {exc}") from exc


def _swap_figures(new: Path, old: Path) -> None:
    """The run's figures in place of the earlier run's; a user's own files in a real
    ``figures/`` folder stay, a link or file named ``figures`` is replaced."""
    if old.is_symlink() or (os.path.lexists(old) and not old.is_dir()):
        old.unlink()
    if not old.exists():
        if new.is_dir():
            os.replace(new, old)
        return
    for name in RUN_FIGURES:
        remove_entry(old / name)
    for path in new.iterdir() if new.is_dir() else ():
        os.replace(path, old / path.name)
    if not any(old.iterdir()):
        old.rmdir()


def _render_outputs(result: RunResult, out: Path, *, video: bool) -> dict[str, Path]:
    """The still and the video, both drawn from the balance check's trajectory:
    the picture is the motion the verdict describes, not a re-simulation."""
    # MuJoCo and the renderer, imported only by a run that draws.
    from humanoid_pose.pictures import render
    from humanoid_pose.robot.model import load_humanoid

    humanoid = load_humanoid(result.model)
    traj = None if result.balance is None else result.balance.trajectory
    held = result.qpos if traj is None else np.asarray(traj.qpos)[-1]
    paths = {"still.png": out / "still.png"}
    render.render_held_still(humanoid, held, out / "still.png")
    if video and traj is not None:
        render.render_pose_video(traj, out / "video.mp4", humanoid=humanoid)
        paths["video.mp4"] = out / "video.mp4"
    return paths
