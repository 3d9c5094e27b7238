"""One page for a folder of runs: ``humanoid-pose report --index runs/``.

:func:`write_runs_index` finds every run folder under a folder (a folder with a
``pose.json``), reads each (:meth:`~humanoid_pose.run.learned.LearnedPose.load`) and
writes ``index.html`` beside them: per run its still, query, robot, verdict,
lifting error where known, date and a link to its report; a click on a column
heading sorts by it. A run whose ``pose.json`` does not load is listed as
damaged with the reader's message, not left out and not fatal.

The page is as safe as the report: every text escaped, links only to files under
the indexed folder that are regular files (no link followed), no script but the
sorting one, which reads only the table.
"""

from __future__ import annotations

import datetime as dt
import html
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import numpy as np

from humanoid_pose._files import replace_atomically
from humanoid_pose.errors import HumanoidPoseError
from humanoid_pose.robot.balance_report import verdict_short

__all__ = ["RunSummary", "find_run_folders", "summarize_run", "write_runs_index"]

logger = logging.getLogger(__name__)

_MAX_DEPTH = 6  # Folders below the indexed one searched for runs.
_MAX_RUNS = 10_000  # Runs listed at most (a mistyped root such as / stops here).


@dataclass(frozen=True)
class RunSummary:
    """One row of the index.

    Attributes:
        folder: The run folder, relative to the indexed folder (POSIX separators).
        query: The keywords; None for a damaged run.
        robot: The model the run drove.
        verdict: The balance verdict in words ("upright", "fell at 5.0 s (land)",
            "no consensus", ...), or "damaged: <why>".
        lifting_error: PA-MPJPE [m] of the lifted 3D pose against the catalog
            posture the query names (the better of it and its mirror); None where
            the query names none or there is no 3D pose.
        reprojection_error: The lift's reprojection error (normalized by the pose's
            extent); None without a 3D pose.
        date: When ``pose.json`` was written (UTC), from its modification time.
        still: The still, relative to the indexed folder, if it is a regular file.
        report: ``report.html``, relative, if it is a regular file.
        damaged: Whether ``pose.json`` could not be read.
    """

    folder: str
    query: str | None
    robot: str | None
    verdict: str
    lifting_error: float | None
    reprojection_error: float | None
    date: dt.datetime | None
    still: str | None
    report: str | None
    damaged: bool = False


def find_run_folders(root: str | Path) -> list[Path]:
    """Every folder under ``root`` (itself included) holding a ``pose.json``, sorted.

    Symbolic links to folders are not followed; hidden folders (a run's staging
    folder) are skipped; at most :data:`_MAX_DEPTH` levels down.
    """
    root = Path(root)
    found = []
    for here, dirs, files in os.walk(root, followlinks=False):
        depth = len(Path(here).relative_to(root).parts)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")) if depth < _MAX_DEPTH else []
        if "pose.json" in files:
            found.append(Path(here))
            if len(found) >= _MAX_RUNS:
                logger.warning("index: over %d runs under %s; listed the first", _MAX_RUNS, root)
                break
    return sorted(found)


def _regular(path: Path) -> bool:
    return path.is_file() and not path.is_symlink()


def _verdict(result) -> str:
    if not result.converged:
        return f"no consensus ({result.reason})"
    b = result.balance
    if b is None:
        return "no balance check"
    return verdict_short(b)


def _catalog_error(query: str, keypoints: np.ndarray) -> float | None:
    from humanoid_pose.lifting import pa_mpjpe
    from humanoid_pose.robot.catalog import get_posture, posture_keypoints

    try:
        posture = get_posture(query)
    except HumanoidPoseError:  # The query names no catalog posture.
        return None
    return min(
        float(pa_mpjpe(keypoints, posture_keypoints(posture.name, mirrored=m)))
        for m in (False, True)
    )


def summarize_run(folder: str | Path, root: str | Path) -> RunSummary:
    """The index row of one run folder; a damaged one gives a row that says so."""
    from humanoid_pose.run.learned import LearnedPose

    folder, root = Path(folder), Path(root)
    rel = folder.relative_to(root).as_posix() or "."
    still = folder / "still.png"
    report = folder / "report.html"
    pose_json = folder / "pose.json"
    try:
        date = dt.datetime.fromtimestamp(pose_json.stat().st_mtime, tz=dt.UTC)
    except OSError:
        date = None
    common = {
        "folder": rel,
        "date": date,
        "still": f"{rel}/still.png" if _regular(still) else None,
        "report": f"{rel}/report.html" if _regular(report) else None,
    }
    try:
        result = LearnedPose.load(folder)
    except (HumanoidPoseError, OSError, ValueError) as exc:
        return RunSummary(
            query=None,
            robot=None,
            verdict=f"damaged: {exc}",
            lifting_error=None,
            reprojection_error=None,
            damaged=True,
            **common,
        )
    error = reprojection = None
    if result.pose_3d is not None:
        error = _catalog_error(result.query, np.asarray(result.pose_3d.keypoints))
        reprojection = result.pose_3d.reprojection_error_normalized
    return RunSummary(
        query=result.query,
        robot=result.model,
        verdict=_verdict(result),
        lifting_error=error,
        reprojection_error=None if reprojection is None else float(reprojection),
        **common,
    )


_SORT_SCRIPT = """
for (const th of document.querySelectorAll('th[data-col]')) {
  th.addEventListener('click', () => {
    const body = document.querySelector('#runs tbody');
    const col = Number(th.dataset.col);
    const up = th.dataset.dir !== 'asc';
    th.dataset.dir = up ? 'asc' : 'desc';
    const key = r => r.children[col].dataset.sort ?? r.children[col].textContent;
    const rows = [...body.rows].sort((a, b) => {
      const x = key(a), y = key(b), nx = parseFloat(x), ny = parseFloat(y);
      const c = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
      return up ? c : -c;
    });
    body.append(...rows);
  });
}
"""


def _href(rel: str) -> str:
    return html.escape(quote(rel, safe="/"), quote=True)


def write_runs_index(root: str | Path) -> tuple[Path, list[RunSummary]]:
    """Write ``root/index.html`` listing every run folder under ``root``.

    Args:
        root: A folder of run folders (``--out`` of several runs).

    Returns:
        The page's path and its rows (sorted by folder).
    """
    root = Path(root)
    runs = [summarize_run(f, root) for f in find_run_folders(root)]
    head = ["still", "query", "robot", "verdict", "lifting error [mm]", "date (UTC)", "run"]
    rows = []
    for r in runs:
        still = (
            f"<img src='{_href(r.still)}' alt='still of {html.escape(r.folder)}' width='160'>"
            if r.still
            else ""
        )
        err = "" if r.lifting_error is None else f"{1000 * r.lifting_error:.0f}"
        note = (
            ""
            if r.reprojection_error is None
            else f" <small>(reprojection {r.reprojection_error:.3f})</small>"
        )
        date = "" if r.date is None else r.date.strftime("%Y-%m-%d %H:%M")
        link = (
            f"<a href='{_href(r.report)}'>{html.escape(r.folder)}</a>"
            if r.report
            else html.escape(r.folder)
        )
        cls = " class='damaged'" if r.damaged else ""
        cells = [
            f"<td data-sort=''>{still}</td>",
            f"<td>{html.escape(r.query or '')}</td>",
            f"<td>{html.escape(r.robot or '')}</td>",
            f"<td>{html.escape(r.verdict)}</td>",
            f"<td data-sort='{html.escape(err)}'>{err}{note}</td>",
            f"<td>{html.escape(date)}</td>",
            f"<td data-sort='{html.escape(r.folder)}'>{link}</td>",
        ]
        rows.append(f"<tr{cls}>{''.join(cells)}</tr>")
    ths = "".join(f"<th data-col='{i}'>{html.escape(h)}</th>" for i, h in enumerate(head))
    page = (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>humanoid-pose runs: {html.escape(root.name or str(root))}</title>"
        "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
        "th,td{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:14px;"
        "vertical-align:middle}th{cursor:pointer;background:#f4f4f4}"
        "tr.damaged td{background:#fee}</style></head><body>"
        f"<h1>humanoid-pose runs in {html.escape(str(root))}</h1>"
        f"<p>{len(runs)} runs; click a heading to sort. Lifting error: PA-MPJPE of the "
        "lifted 3D pose against the catalog posture the query names.</p>"
        f"<table id='runs'><thead><tr>{ths}</tr></thead><tbody>{''.join(rows)}</tbody></table>"
        f"<script>{_SORT_SCRIPT}</script></body></html>"
    )
    path = root / "index.html"
    with replace_atomically(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return path, runs
