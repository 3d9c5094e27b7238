"""Ready-made 2D skeletons from COCO-17 keypoint annotations.

Users with annotated photos skip estimation: every record carries its people as
:class:`~humanoid_pose.estimation.PoseDetection` under
``metadata["detections"]``, which :func:`~humanoid_pose.extraction.extract_poses`
stores directly under the estimator name ``"annotation"``.

COCO-17 to the 14 keypoints (:data:`COCO_KEYPOINTS`):
    * shoulders, elbows, wrists, hips, knees and ankles map one to one;
    * ``neck`` is the shoulder midpoint (both shoulders must be labelled);
    * ``head`` is the midpoint of the ears, as for BlazePose
      (:mod:`humanoid_pose.estimation`). COCO leaves unseen points unlabelled, so:
      with one ear labelled that ear (in the side views where this happens both
      ears project near the head's centre), with no ear the nose.

Confidence: 1 for a visible point (v=2), 0.5 for a labelled occluded one (v=1);
unlabelled points (v=0) are NaN with confidence 0.

The query: when ``path`` is a folder, ``search(query)`` reads ``<path>/<query>.json``
(case, spaces, underscores, hyphens do not matter). Within a file, images whose
``file_name`` lies in a folder named like the query are chosen when there are
any, else every image of the file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from humanoid_pose.errors import InvalidKeypointsError, SourceError
from humanoid_pose.estimation import PoseDetection
from humanoid_pose.extraction import ANNOTATION_VERSION_KEY, CONTENT_HASH_KEY, DETECTIONS_KEY
from humanoid_pose.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS
from humanoid_pose.sources.base import ImageRecord, UnreadableImageError
from humanoid_pose.sources.folder import FileLoader, normalize_query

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
    arr = np.asarray(keypoints, dtype=float)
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
        for cat in data.get("categories", []):
            names = cat.get("keypoints")
            if names is not None and tuple(names) != COCO_KEYPOINTS:
                raise SourceError(
                    f"{file}: category {cat.get('name')!r} has keypoints {names}; "
                    f"expected COCO-17: {', '.join(COCO_KEYPOINTS)}."
                )
        return data

    def _image_path(self, file: Path, file_name: str) -> Path:
        if self.images_dir is not None:
            return self.images_dir / file_name
        direct = file.parent / file_name
        nested = file.parent / "images" / file_name
        return nested if not direct.exists() and nested.exists() else direct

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
        licences = {lic.get("id"): lic for lic in data.get("licenses", []) if isinstance(lic, dict)}
        by_image: dict[Any, list[Mapping[str, Any]]] = {}
        for ann in data["annotations"]:
            by_image.setdefault(ann.get("image_id"), []).append(ann)
        images = data["images"]
        wanted = normalize_query(query)
        in_folder = [
            im
            for im in images
            if any(
                normalize_query(p) == wanted
                for p in PurePosixPath(str(im.get("file_name", ""))).parent.parts
            )
        ]
        count = 0
        for image in in_folder or images:
            if count >= limit:
                return
            record = self._record(file, image, by_image.get(image.get("id"), []), licences)
            if record is not None:
                yield record
                count += 1

    def _record(
        self,
        file: Path,
        image: Mapping[str, Any],
        anns: list[Mapping[str, Any]],
        licences: Mapping[Any, Mapping[str, Any]],
    ) -> ImageRecord | None:
        image_id = image.get("id")
        try:
            size = (int(image["width"]), int(image["height"]))
            if min(size) <= 0:
                raise ValueError(size)
        except (KeyError, TypeError, ValueError):
            logger.warning("%s: skipped image %r: no valid width and height.", file, image_id)
            return None
        people = []
        for ann in anns:
            if ann.get("iscrowd") and not self.include_crowd:
                continue
            try:
                xy, conf = coco_to_keypoints(ann.get("keypoints", ()))
            except InvalidKeypointsError as exc:
                logger.warning("%s: skipped annotation %r: %s", file, ann.get("id"), exc)
                continue
            labelled = int(np.isfinite(xy[:, 0]).sum())
            if labelled < max(self.min_keypoints, 1):
                continue
            score = float(np.clip(ann.get("score", 1.0), 0.0, 1.0))
            people.append((labelled, PoseDetection(xy, conf, size, None, score, "annotation")))
        people.sort(key=lambda p: -p[0])
        file_name = str(image.get("file_name", f"{image_id}"))
        digest = hashlib.sha256(
            json.dumps([image, anns], sort_keys=True, default=str).encode()
        ).hexdigest()
        lic = licences.get(image.get("license"), {})
        url = image.get("coco_url") or image.get("flickr_url") or lic.get("url")
        img_path = self._image_path(file, file_name)
        loader = (
            FileLoader(str(img_path)) if img_path.exists() else MissingImageLoader(str(img_path))
        )
        return ImageRecord(
            id=f"{file.stem}/{image_id}",
            source=self.name,
            loader=loader,
            licence=str(lic.get("name", "unknown")),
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
