"""The 2D estimation stage by name: the registered pose estimators.

:func:`~humanoid_pose.learn_pose` and :func:`~humanoid_pose.pipeline.retrieve_detections`
take ``estimator=`` as a name from :data:`ESTIMATORS` or as a zero-argument factory of a
:class:`~humanoid_pose.images.detection.PoseEstimator` (built once in each worker process, so
it must pickle when ``workers`` is not 0). A registered estimator may also say its
``(name, version)`` without being built (the pose database's key), which spares the
parent process building one just to ask.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

from humanoid_pose.errors import UnknownNameError
from humanoid_pose.images.detection import PoseEstimator
from humanoid_pose.images.estimation import BlazePoseEstimator

__all__ = ["ESTIMATORS", "EstimatorEntry", "estimator_names", "get_estimator", "register_estimator"]

# BlazePose's visibility is low for self-occluded wrists and ankles whose positions
# are still usable (on library renders: median error 5-6 % of the body height at
# visibility 0.1-0.5 against 17 % below 0.1), and a keypoint made NaN rejects the
# whole pose in the plausibility filter.
_MIN_KEYPOINT_CONFIDENCE = 0.1


@dataclass(frozen=True)
class EstimatorEntry:
    """A registered estimator.

    Attributes:
        factory: Picklable zero-argument callable building the estimator.
        identity: Zero-argument callable giving the built estimator's ``(name,
            version)`` without building it, or None (the pose database then builds
            one in the parent to read them).
    """

    factory: Callable[[], PoseEstimator]
    identity: Callable[[], tuple[str, str]] | None = None


ESTIMATORS: dict[str, EstimatorEntry] = {
    "blazepose": EstimatorEntry(
        functools.partial(BlazePoseEstimator, min_keypoint_confidence=_MIN_KEYPOINT_CONFIDENCE),
        functools.partial(
            BlazePoseEstimator.identity, min_keypoint_confidence=_MIN_KEYPOINT_CONFIDENCE
        ),
    ),
}
"""Estimator name -> :class:`EstimatorEntry`; ``blazepose`` (BlazePose full, offline)
is the default."""


def estimator_names() -> tuple[str, ...]:
    """The registered estimators' names."""
    return tuple(ESTIMATORS)


def register_estimator(
    name: str,
    factory: Callable[[], PoseEstimator],
    identity: Callable[[], tuple[str, str]] | None = None,
    *,
    replace: bool = False,
) -> None:
    """Make an estimator available by name (``learn_pose(estimator=name)``).

    Raises:
        ValueError: On an empty or taken name (without ``replace``), or a factory
            that is not callable.
    """
    if not isinstance(name, str) or not name or name != name.strip().lower() or " " in name:
        raise ValueError(f"An estimator's name must be lower case with no spaces. Got {name!r}.")
    if not callable(factory) or (identity is not None and not callable(identity)):
        raise ValueError("factory (and identity, when given) must be callable.")
    if name in ESTIMATORS and not replace:
        raise ValueError(f"An estimator named {name!r} is registered already (replace=True).")
    ESTIMATORS[name] = EstimatorEntry(factory, identity)


def get_estimator(estimator: str | Callable[[], PoseEstimator]) -> EstimatorEntry:
    """The entry a name stands for; a factory is wrapped as one (identity unknown).

    Raises:
        UnknownNameError: For a name not in :data:`ESTIMATORS` (the message lists them).
        TypeError: For something that is neither a name nor a callable.
    """
    if isinstance(estimator, str):
        entry = ESTIMATORS.get(estimator)
        if entry is None:
            raise UnknownNameError("pose estimator", estimator, estimator_names())
        return entry
    if not callable(estimator):
        raise TypeError(
            "estimator must be a registered name or a zero-argument factory of a "
            f"PoseEstimator; got {type(estimator).__name__}."
        )
    return EstimatorEntry(estimator)
