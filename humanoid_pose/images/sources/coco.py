"""Ready-made 2D skeletons from COCO-17 keypoint annotations.

Users with annotated photos skip estimation: every record carries its people as
:class:`~humanoid_pose.images.estimation.PoseDetection` under
``metadata["detections"]``, which :func:`~humanoid_pose.images.extraction.extract_poses`
stores directly under the estimator name ``"annotation"``.

COCO-17 to the 14 keypoints (:data:`COCO_KEYPOINTS`):
    * shoulders, elbows, wrists, hips, knees and ankles map one to one;
    * ``neck`` is the shoulder midpoint (both shoulders must be labelled);
    * ``head`` is the midpoint of the ears, as for BlazePose
      (:mod:`humanoid_pose.images.estimation`). COCO leaves unseen points unlabelled, so:
      with one ear labelled that ear (in the side views where this happens both
      ears project near the head's centre), with no ear the nose.

Confidence: 1 for a visible point (v=2), 0.5 for a labelled occluded one (v=1);
unlabelled points (v=0) are NaN with confidence 0.

The query: when ``path`` is a folder, ``search(query)`` reads ``<path>/<query>.json``
(case, spaces, underscores, hyphens do not matter). Within a file, images whose
``file_name`` lies in a folder named like the query are chosen when there are
any, else every image of the file.

Validation: a file whose top level is not a COCO dataset (``images`` and
``annotations`` lists, ``categories`` and ``licenses`` lists of objects when
present) is a :class:`~humanoid_pose.errors.SourceError`. Below that, each entry
is checked on its own and a bad one is skipped with a warning, the rest read: an
image needs an integer or string ``id`` and integer ``width`` and ``height`` in
[1, 10**6] px; an annotation needs an integer or string ``image_id``, 51 numbers
as ``keypoints`` and, when it has one, a finite number as ``score``. Only
``http``/``https`` URLs (``coco_url``, ``flickr_url``, a licence's ``url``)
become a record's url.

One concept over 300 lines: reading one untrusted COCO file, every field checked
as above.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import numbers
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from humanoid_pose.errors import InvalidKeypointsError, SourceError
from humanoid_pose.images.detection import PoseDetection
from humanoid_pose.images.sources.base import (
    ANNOTATION_VERSION_KEY,
    CONTENT_HASH_KEY,
    DETECTIONS_KEY,
    ImageRecord,
    UnreadableImageError,
)
from humanoid_pose.images.sources.folder import FileLoader, normalize_query
from humanoid_pose.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS

__all__ = ["CocoKeypointSource", "COCO_KEYPOINTS", "coco_to_keypoints", "MissingImageLoader"]

logger = logging.getLogger(__name__)

COCO_KEYPOINTS: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip
"""The 17 COCO keypoints in annotation order."""

_COCO = {name: i for i, name in enumerate(COCO_KEYPOINTS)}
_DIRECT = [name for name in KEYPOINT_INDEX if name not in ("head", "neck")]
_VERSION = "coco17;map=1"  # Bump when the mapping changes: it keys the pose database.
_CONFIDENCE = {0: 0.0, 1: 0.5, 2: 1.0}
_MAX_SIDE = 1_000_000  # Largest image width or height believed [px] (COCO's are < 1000).
_URL_SCHEMES = ("http", "https")  # The only URLs a record (and so a report link) carries.


def coco_to_keypoints(keypoints: Any) -> tuple[np.ndarray, np.ndarray]:
    """Map one COCO-17 annotation onto the 14 keypoints.

    Args:
        keypoints: 51 numbers ``[x1, y1, v1, ..., x17, y17, v17]`` in [px], v in
            {0: unlabelled, 1: labelled but occluded, 2: visible}.

    Returns:
        ``(keypoints (14, 2) [px] with NaN where unlabelled, confidence (14,))``.

    Raises:
        InvalidKeypointsError: Not 51 finite numbers, or a visibility not in {0, 1, 2}.
    """
    if isinstance(keypoints, np.ndarray):
        values = keypoints.ravel().tolist() if keypoints.ndim == 1 else None
    elif isinstance(keypoints, list | tuple):
        values = list(keypoints)
    else:
        values = None
    if values is None or not all(_is_number(v) for v in values):
        raise InvalidKeypointsError(
            "COCO keypoints must be a list of 51 numbers (17 x [x, y, v]). "
            f"Got {_describe(keypoints)}."
        )
    arr = np.asarray(values, dtype=float)
    if arr.shape != (51,) or not np.isfinite(arr).all():
        raise InvalidKeypointsError(
            f"COCO keypoints must be 51 finite numbers (17 x [x, y, v]). Got shape {arr.shape}."
        )
    coco = arr.reshape(17, 3)
    vis = coco[:, 2]
    if not np.isin(vis, (0, 1, 2)).all():
        raise InvalidKeypointsError(f"COCO visibilities must be 0, 1 or 2. Got {vis.tolist()}.")
    conf17 = np.array([_CONFIDENCE[int(v)] for v in vis])
    xy17 = np.where((vis > 0)[:, None], coco[:, :2], np.nan)
    xy = np.full((NUM_KEYPOINTS, 2), np.nan)
    conf = np.zeros(NUM_KEYPOINTS)
    for name in _DIRECT:
        xy[KEYPOINT_INDEX[name]] = xy17[_COCO[name]]
        conf[KEYPOINT_INDEX[name]] = conf17[_COCO[name]]
    shoulders = [_COCO["left_shoulder"], _COCO["right_shoulder"]]
    if (vis[shoulders] > 0).all():
        xy[KEYPOINT_INDEX["neck"]] = xy17[shoulders].mean(axis=0)
        conf[KEYPOINT_INDEX["neck"]] = conf17[shoulders].min()
    ears = [i for i in (_COCO["left_ear"], _COCO["right_ear"]) if vis[i] > 0]
    head = ears or ([_COCO["nose"]] if vis[_COCO["nose"]] > 0 else [])
    if head:
        xy[KEYPOINT_INDEX["head"]] = xy17[head].mean(axis=0)
        conf[KEYPOINT_INDEX["head"]] = conf17[head].max()
    return xy, conf


def _is_number(value: Any) -> bool:
    """A JSON number (not a bool, not a string of digits)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_key(value: Any) -> bool:
    """An id COCO can use: an integer or a string."""
    return isinstance(value, int | str) and not isinstance(value, bool)


def _describe(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _side(value: Any) -> int:
    """An image width or height: an integer (or integral number) in [1, _MAX_SIDE]."""
    if _is_number(value) and math.isfinite(value) and float(value).is_integer():
        side = int(value)
        if 1 <= side <= _MAX_SIDE:
            return side
    raise ValueError(value)


def _http_url(value: Any) -> str | None:
    """The value when it is an http(s) URL with a host, else None."""
    if not isinstance(value, str):
        return None
    url = value.strip()
    try:
        parts = urlsplit(url)
    except ValueError:
        return None
    return url if parts.scheme.lower() in _URL_SCHEMES and parts.netloc else None


@dataclass(frozen=True)
class MissingImageLoader:
    """Loader of an annotated image whose file is not there."""

    path: str

    def __call__(self) -> np.ndarray:
        raise UnreadableImageError(f"{self.path}: the annotated image file is missing.")


class CocoKeypointSource:
    """Records with ready-made skeletons from COCO-17 keypoint annotation files.

    Args:
        path: A COCO keypoint JSON file (``images``, ``annotations``,
            ``categories``), or a folder of them, one per query.
        images_dir: Folder the images' ``file_name`` are relative to; by default
            the JSON file's folder, or its ``images/`` subfolder when the file is
            found there.
        min_keypoints: Annotations with fewer labelled keypoints are dropped.
        include_crowd: Keep ``iscrowd`` annotations.

    Raises:
        SourceError: When ``path`` does not exist.
    """

    name = "coco"

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        images_dir: str | os.PathLike | None = None,
        min_keypoints: int = 1,
        include_crowd: bool = False,
    ) -> None:
        self.path = Path(path).expanduser()
        if not self.path.exists():
            raise SourceError(f"COCO annotation path {self.path} does not exist.")
        self.images_dir = None if images_dir is None else Path(images_dir)
        self.min_keypoints = int(min_keypoints)
        self.include_crowd = bool(include_crowd)

    def __repr__(self) -> str:
        return f"CocoKeypointSource({str(self.path)!r})"

    def annotation_files(self) -> list[Path]:
        """The JSON files this source reads from."""
        if self.path.is_file():
            return [self.path]
        return sorted(self.path.glob("*.json"))

    def _file_for(self, query: str) -> Path:
        files = self.annotation_files()
        if self.path.is_file():
            return self.path
        wanted = normalize_query(query)
        for f in files:
            if normalize_query(f.stem) == wanted:
                return f
        raise SourceError(
            f"No annotation file for query {query!r} in {self.path}. "
            f"Available: {', '.join(f.stem for f in files) or 'none'}."
        )

    def _load(self, file: Path) -> dict[str, Any]:
        try:
            with open(file, encoding="utf-8") as fh:
                data = json.load(fh)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SourceError(f"Cannot read COCO annotations {file}: {exc}") from exc
        if not isinstance(data, dict) or not {"images", "annotations"} <= data.keys():
            raise SourceError(
                f"{file} is not a COCO keypoint dataset file: it needs 'images' and "
                "'annotations' (a results list without images cannot give image sizes)."
            )
        for key in ("images", "annotations", "categories", "licenses"):
            if key in data and not isinstance(data[key], list):
                raise SourceError(
                    f"{file}: '{key}' must be a list. Got {type(data[key]).__name__}: "
                    f"{_describe(data[key])}."
                )
        for cat in data.get("categories", []):
            if not isinstance(cat, dict):
                raise SourceError(
                    f"{file}: every entry of 'categories' must be an object. Got {_describe(cat)}."
                )
            names = cat.get("keypoints")
            if names is not None and (
                not isinstance(names, list) or tuple(names) != COCO_KEYPOINTS
            ):
                raise SourceError(
                    f"{file}: category {cat.get('name')!r} in 'categories' has keypoints "
                    f"{_describe(names)}; expected COCO-17: {', '.join(COCO_KEYPOINTS)}."
                )
        return data

    def _image_path(self, file: Path, file_name: str) -> Path | None:
        """The image's path, or None when ``file_name`` leads out of its folder."""
        if self.images_dir is not None:
            base = self.images_dir
        else:  # Beside the annotations, or in an images/ folder there.
            base, nested = file.parent, file.parent / "images"
            if not _exists(base / file_name) and _exists(nested / file_name):
                base = nested
        path = base / file_name
        # An annotation file names images beside it: "../x", an absolute path or a link
        # out of the folder would let it read any file on the machine.
        try:
            inside = path.resolve().is_relative_to(base.resolve())
        except (OSError, ValueError):
            inside = False
        return path if inside else None

    def search(self, query: str, limit: int) -> Iterator[ImageRecord]:
        """Yield at most ``limit`` annotated images for ``query``, in file order.

        Yields:
            Records with ``source="coco"``, ``id`` ``"<file stem>/<image id>"``,
            and metadata ``detections`` (people with most labelled keypoints
            first), ``content_hash`` (of the image entry and its annotations),
            ``annotation_version``, ``image_size``, ``file_name``.

        Raises:
            SourceError: Unreadable or malformed annotation file, or no file for
                the query in a folder.
        """
        if limit < 0:
            raise ValueError(f"limit must be >= 0. Got {limit}.")
        file = self._file_for(query)
        data = self._load(file)
        licences: dict[Any, Mapping[str, Any]] = {}
        for lic in data.get("licenses", []):
            if isinstance(lic, dict) and _is_key(lic.get("id")):
                licences[lic["id"]] = lic
            else:
                logger.warning(
                    "%s: skipped licence %s: not an object with an id.", file, _describe(lic)
                )
        by_image: dict[Any, list[Mapping[str, Any]]] = {}
        for n, ann in enumerate(data["annotations"]):
            if not isinstance(ann, dict):
                logger.warning(
                    "%s: skipped annotation entry %d: not an object (%s).", file, n, _describe(ann)
                )
            elif not _is_key(ann.get("image_id")):
                logger.warning(
                    "%s: skipped annotation %s: image_id %s is not an integer or string.",
                    file,
                    _describe(ann.get("id")),
                    _describe(ann.get("image_id")),
                )
            else:
                by_image.setdefault(ann["image_id"], []).append(ann)
        images = []
        for n, im in enumerate(data["images"]):
            if not isinstance(im, dict):
                logger.warning(
                    "%s: skipped image entry %d: not an object (%s).", file, n, _describe(im)
                )
            elif not _is_key(im.get("id")):
                logger.warning(
                    "%s: skipped image %s: its id is not an integer or string.",
                    file,
                    _describe(im.get("id")),
                )
            else:
                images.append(im)
        wanted = normalize_query(query)
        in_folder = [
            im
            for im in images
            if isinstance(im.get("file_name"), str)
            and any(
                normalize_query(p) == wanted for p in PurePosixPath(im["file_name"]).parent.parts
            )
        ]
        count = 0
        dropped_urls = 0
        for image in in_folder or images:
            if count >= limit:
                break
            record, dropped = self._record(file, image, by_image.get(image["id"], []), licences)
            dropped_urls += dropped
            if record is not None:
                yield record
                count += 1
        if dropped_urls:
            logger.warning(
                "%s: left out %d URLs that are not http(s) (e.g. javascript:).", file, dropped_urls
            )

    def _record(
        self,
        file: Path,
        image: Mapping[str, Any],
        anns: list[Mapping[str, Any]],
        licences: Mapping[Any, Mapping[str, Any]],
    ) -> tuple[ImageRecord | None, int]:
        """The image's record (None when it cannot be used), and how many URLs were dropped."""
        image_id = image["id"]
        try:
            size = (_side(image["width"]), _side(image["height"]))
        except (KeyError, ValueError):
            logger.warning(
                "%s: skipped image %r: no valid width and height (integers in [1, %d] px).",
                file,
                image_id,
                _MAX_SIDE,
            )
            return None, 0
        people = []
        for ann in anns:
            if ann.get("iscrowd") and not self.include_crowd:
                continue
            try:
                xy, conf = coco_to_keypoints(ann.get("keypoints", ()))
                score = ann.get("score", 1.0)
                if not _is_number(score) or not math.isfinite(score):
                    raise InvalidKeypointsError(
                        f"score must be a finite number. Got {_describe(score)}."
                    )
                labelled = int(np.isfinite(xy[:, 0]).sum())
                if labelled < max(self.min_keypoints, 1):
                    continue
                detection = PoseDetection(
                    xy, conf, size, None, float(np.clip(score, 0.0, 1.0)), "annotation"
                )
            except InvalidKeypointsError as exc:
                logger.warning("%s: skipped annotation %s: %s", file, _describe(ann.get("id")), exc)
                continue
            people.append((labelled, detection))
        people.sort(key=lambda p: -p[0])
        file_name = image.get("file_name")
        file_name = file_name if isinstance(file_name, str) and file_name else f"{image_id}"
        digest = hashlib.sha256(
            json.dumps([image, anns], sort_keys=True, default=str).encode("utf-8", "surrogatepass")
        ).hexdigest()
        license_id = image.get("license")
        lic = licences.get(license_id, {}) if _is_key(license_id) else {}
        candidates = [image.get("coco_url"), image.get("flickr_url"), lic.get("url")]
        urls = [_http_url(u) for u in candidates]
        url = next((u for u in urls if u is not None), None)
        dropped = sum(1 for c, u in zip(candidates, urls) if c not in (None, "") and u is None)
        img_path = self._image_path(file, file_name)
        if img_path is None:
            logger.warning(
                "%s: image %s: file_name %r leads out of the images folder; not read.",
                file, _describe(image_id), file_name,
            )  # fmt: skip
            loader = MissingImageLoader(file_name)
        elif _exists(img_path):
            loader = FileLoader(str(img_path))
        else:
            loader = MissingImageLoader(str(img_path))
        name = lic.get("name")
        record = ImageRecord(
            id=f"{file.stem}/{image_id}",
            source=self.name,
            loader=loader,
            licence=name if isinstance(name, str) and name else "unknown",
            attribution=f"annotations {file.name}; image {url or file_name}",
            url=url,
            metadata={
                DETECTIONS_KEY: tuple(det for _, det in people),
                CONTENT_HASH_KEY: f"coco:{digest}",
                ANNOTATION_VERSION_KEY: _VERSION,
                "image_size": size,
                "file_name": file_name,
            },
        )
        return record, dropped


def _exists(path: Path) -> bool:
    """Whether a file is there; False for names no file can have (NUL bytes, too long)."""
    try:
        return path.exists()
    except (OSError, ValueError):
        return False
