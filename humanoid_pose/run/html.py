"""The run report: the paper's figures for one run, and more, as PNG and HTML.

The figures are drawn by :mod:`humanoid_pose.pictures.figures` (importable from here too):
every figure function is pure, arrays in, a PNG file out. :func:`write_report`
assembles them into one self-contained ``report.html`` (figures embedded as
base64 PNG) and also leaves each PNG beside it.

Every file is written to a temporary file beside it and renamed over its name, so a
symlink planted there is replaced, never written through; only a regular PNG file
(no link) is embedded, and only ``http``/``https`` URLs become links.
"""

from __future__ import annotations

import base64
import html
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote, urlsplit

from humanoid_pose._deprecated import moved_names
from humanoid_pose._files import read_regular_file, replace_atomically
from humanoid_pose.run.joint_table import NEAR_LIMIT, JointRow

__all__ = [
    "Figure",
    "ReportContent",
    "write_report",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "BONES": "humanoid_pose.pictures.figures",
        "contact_sheet": "humanoid_pose.pictures.figures",
        "draw_skeleton": "humanoid_pose.pictures.figures",
        "plot_balance": "humanoid_pose.pictures.figures",
        "plot_level_poses": "humanoid_pose.pictures.figures",
        "plot_member_views": "humanoid_pose.pictures.figures",
        "plot_pca": "humanoid_pose.pictures.figures",
        "plot_purity": "humanoid_pose.pictures.figures",
        "plot_silhouettes": "humanoid_pose.pictures.figures",
        "plot_views_3d": "humanoid_pose.pictures.figures",
        "save_image": "humanoid_pose.pictures.figures",
    },
)

logger = logging.getLogger(__name__)

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_MAX_FIGURE_BYTES = 64 * 2**20  # Largest PNG embedded in a report [bytes].


@dataclass(frozen=True)
class Figure:
    """One figure of the report."""

    title: str
    path: Path
    caption: str = ""


def _img_tag(figure: Figure) -> str | None:
    """The figure embedded as base64 PNG; None unless its file is a regular PNG file."""
    png = read_regular_file(figure.path, max_bytes=_MAX_FIGURE_BYTES, signature=_PNG_SIGNATURE)
    if png is None:
        logger.warning("report: %s is not a regular PNG file; left out", figure.path)
        return None
    data = base64.b64encode(png).decode("ascii")
    alt = html.escape(figure.title)
    cap = html.escape(figure.caption)
    return (
        f'<figure><img alt="{alt}" src="data:image/png;base64,{data}">'
        f"<figcaption><b>{alt}</b>{'. ' + cap if cap else ''}</figcaption></figure>"
    )


def _joints_table(rows: list[JointRow]) -> str:
    """The joint targets: name, target [deg] and [rad], limits [deg], margin [deg]."""
    near = math.degrees(NEAR_LIMIT)
    head = (
        "<tr><th>joint</th><th>target [deg]</th><th>target [rad]</th><th>lower [deg]</th>"
        f"<th>upper [deg]</th><th>margin [deg]</th><th>within {near:.0f} deg of a limit</th></tr>"
    )

    def deg(x: float | None) -> str:
        return "" if x is None else f"{math.degrees(x):.1f}"

    body = "".join(
        f"<tr{' class=near' if r.near_limit else ''} data-joint='{html.escape(r.name)}'>"
        f"<td>{html.escape(r.name)}</td><td>{r.target_deg:.1f}</td>"
        f"<td data-rad='{r.target!r}'>{r.target:.4f}</td><td>{deg(r.lower)}</td>"
        f"<td>{deg(r.upper)}</td><td>{deg(r.margin)}</td>"
        f"<td>{'near limit' if r.near_limit else ''}</td></tr>"
        for r in rows
    )
    return f"<table id='joint-targets'>{head}{body}</table>"


def _video_tag(video: Path, report: Path) -> str | None:
    """A ``<video>`` of the MP4 beside the report; None unless it is a regular file there."""
    if video.parent != report.parent or not video.is_file() or video.is_symlink():
        logger.warning("report: %s is not a regular file beside the report; left out", video)
        return None
    src = html.escape(quote(video.name), quote=True)
    return (
        f"<figure><video id='motion' src='{src}' controls muted loop autoplay playsinline>"
        "</video><figcaption><b>The humanoid moving into the pose from "
        f"standing and holding it</b> (<a href='{src}'>{html.escape(video.name)}</a>)."
        "</figcaption></figure>"
    )


def _table(rows: Mapping[str, object]) -> str:
    body = "".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
        for k, v in rows.items()
    )
    return f"<table>{body}</table>"


@dataclass
class ReportContent:
    """What :func:`write_report` puts on the page, in order.

    The result first: the verdict in one sentence, the video (``video``: an MP4
    beside the report, played in the page), the still, the joint targets table;
    then the summary, the figures and the attribution list.
    """

    title: str
    verdict: str = ""
    video: Path | None = None
    still: Path | None = None
    joints: list[JointRow] = field(default_factory=list)
    summary: dict[str, object] = field(default_factory=dict)
    figures: list[Figure] = field(default_factory=list)
    attributions: list[dict[str, object]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def write_report(content: ReportContent, path: str | Path) -> Path:
    """Write a self-contained HTML report (figures embedded as base64 PNG).

    Args:
        content: Title, summary table, figures, attribution list and notes.
        path: The ``report.html`` to write.

    Returns:
        The path written.
    """
    path = Path(path)
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(content.title)}</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse}th,td{border:1px solid #ccc;padding:3px 8px;"
        "text-align:left;font-size:14px}figure{display:inline-block;margin:1em 1em 1em 0;"
        "vertical-align:top}img{max-width:100%}figcaption{font-size:13px;color:#333;"
        "max-width:640px}tr.near td{background:#fde8c8}p.verdict{font-size:18px}"
        "div.lead figure{width:530px;margin:0 1em 1em 0}div.lead img,div.lead video"
        "{width:100%}"
        "</style></head><body>",
        f"<h1>{html.escape(content.title)}</h1>",
    ]
    if content.verdict:
        parts.append(f"<p class='verdict' id='verdict'>{html.escape(content.verdict)}</p>")
    lead = []
    if content.video is not None and (tag := _video_tag(content.video, path)) is not None:
        lead.append(tag)
    if content.still is not None:
        still = _img_tag(Figure("The humanoid holding the pose", content.still))
        lead.extend([still] if still is not None else [])
    if lead:
        parts.append("<div class='lead'>" + "".join(lead) + "</div>")
    if content.joints:
        parts.append("<h2>Joint targets</h2>" + _joints_table(content.joints))
    for note in content.notes:
        parts.append(f"<p>{html.escape(note)}</p>")
    if content.summary:
        parts.append("<h2>Summary</h2>" + _table(content.summary))
    if content.figures:
        parts.append("<h2>Figures</h2>")
        parts.extend(tag for f in content.figures if (tag := _img_tag(f)) is not None)
    parts.append("<h2>Images and attribution</h2>")
    if content.attributions:
        items = []
        for a in content.attributions:
            link = _link(a.get("url"))
            items.append(
                f"<li>{html.escape(str(a.get('id', '')))}: {html.escape(str(a.get('licence', '')))}"
                f", {html.escape(str(a.get('attribution', '')))}{link}</li>"
            )
        parts.append("<ol>" + "".join(items) + "</ol>")
    else:
        parts.append("<p>No images were used.</p>")
    parts.append("</body></html>")
    path.parent.mkdir(parents=True, exist_ok=True)
    with replace_atomically(path) as tmp:
        tmp.write_text("\n".join(parts), encoding="utf-8")
    return path


def _link(url: object) -> str:
    """`` <a href=URL>URL</a>`` for an http(s) URL; any other scheme (``javascript:``,
    ``data:``, none) is shown as text only, never as a live link."""
    if not url:
        return ""
    text = html.escape(str(url))
    try:
        parts = urlsplit(str(url).strip())
    except ValueError:  # An unbalanced IPv6 bracket, say.
        parts = None
    if parts is None or parts.scheme.lower() not in ("http", "https") or not parts.netloc:
        return f" {text}"
    return f" <a href='{text}' rel='noopener noreferrer'>{text}</a>"
