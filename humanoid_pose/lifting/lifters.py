"""The lift stage as an object: one protocol, the built-in lifters, one registry.

:func:`~humanoid_pose.learn_pose` hands the lift stage a :class:`LiftInputs` (the
final cluster's approximate pose and its members, everything the pipeline knows
at that point) and takes back a :class:`~humanoid_pose.lifting.results.Pose3D`.
Which lifter does it is chosen by name (``learn_pose(lifter="views")``, the
CLI's ``--lift``) from :data:`LIFTERS`, or given as an object: anything with a
``single_view`` method name and a ``lift(inputs)`` method is a :class:`Lifter`.
Adding one is a class and a :func:`register_lifter` line; the CLI's choices and
``learn_pose``'s validation read the registry.

This module imports no MuJoCo, mink or lifting code at its top (the CLI reads the
registry's names to parse its arguments); the built-in lifters import the
lifting sub-package when they lift.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from humanoid_pose.errors import InvalidKeypointsError, UnknownNameError

if TYPE_CHECKING:
    from humanoid_pose.lifting.results import Pose3D
    from humanoid_pose.robot.humanoid import Humanoid

__all__ = [
    "LIFTERS",
    "LIFT_METHODS",
    "LiftInputs",
    "Lifter",
    "SingleViewLifter",
    "ViewsLifter",
    "get_lifter",
    "lifter_names",
    "register_lifter",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LiftInputs:
    """What the lift stage is given: the final cluster, in every form a lifter may use.

    Attributes:
        approximate_2d: (14, 2) the cluster's approximate pose (section 4.3),
            normalized box units, image y down.
        approximate_3d: The approximate pose lifted by the single-view method the
            lifter names (:attr:`Lifter.single_view`); the run keeps it beside the
            lifter's answer for the report.
        members_2d: (N, 14, 2) the members' normalized poses in one handedness
            (mirrored ones reflected, label-swapped ones relabelled), NaN where missing.
        members_px: (N, 14, 2) [px] the members as detected, in their own images.
        image_sizes: (N, 2) [px] each member photo's (width, height); 0 where unknown.
        mirrored: (N,) bool, members reflected for the clustering.
        swapped: (N,) bool, members whose left/right labels the consensus swapped back.
        world_keypoints: (N, 14, 3) [m] the members' BlazePose world keypoints
            (viewer-aligned: x towards the camera, y right, z up), or None when the
            estimator gave none.
        humanoid: The skeleton to fit.
        member_noise: Expected 2D error of a member's keypoints (std per
            coordinate) as a fraction of the body height.
    """

    approximate_2d: np.ndarray
    approximate_3d: Pose3D
    members_2d: np.ndarray
    members_px: np.ndarray
    image_sizes: np.ndarray
    mirrored: np.ndarray
    swapped: np.ndarray
    world_keypoints: np.ndarray | None
    humanoid: Humanoid
    member_noise: float


@runtime_checkable
class Lifter(Protocol):
    """A lift stage: the final cluster in, one 3D pose in the body frame [m] out."""

    single_view: str
    """The method of :func:`humanoid_pose.lifting.lift` that lifts the approximate pose
    for :attr:`LiftInputs.approximate_3d` (``"default"`` unless the lifter is that lift)."""

    def lift(self, inputs: LiftInputs) -> Pose3D:
        """The 3D pose [m] of the cluster (:class:`~humanoid_pose.lifting.results.Pose3D`)."""
        ...


class SingleViewLifter:
    """One method of :func:`humanoid_pose.lifting.lift` on the approximate pose; with
    ``"default"`` it is the paper's route (section 4.4, the ``"approximate"`` lifter).

    Args:
        method: ``"default"``, ``"kinematic"``, ``"pmp"`` or ``"blazepose"``.
    """

    def __init__(self, method: str) -> None:
        self.single_view = method

    def lift(self, inputs: LiftInputs) -> Pose3D:
        return inputs.approximate_3d  # The pipeline lifted it with this method.


class ViewsLifter:
    """One 3D pose fitted to every member photo, each with its own camera.

    :func:`humanoid_pose.lifting.lift_views` with the members' lenses (a phone's
    typical focal length, the image centre, carried into the box units), started
    from the approximate pose's lift; where the members' views spread less than
    30 deg and so do not decide depth, their world keypoints do
    (:func:`humanoid_pose.lifting.depth_from_people`). With fewer than 2 usable
    members it logs a warning and returns the approximate pose's lift.
    """

    single_view = "default"

    def lift(self, inputs: LiftInputs) -> Pose3D:
        from humanoid_pose import lifting

        sizes = np.asarray(inputs.image_sizes, dtype=float)
        lens = {}
        if len(sizes) and (sizes > 0).all():
            focal, principal = lifting.box_lenses(
                inputs.members_px,
                sizes,
                lifting.TYPICAL_FOCAL_RATIO * sizes.max(axis=1),
                inputs.mirrored,
            )
            lens = {"focal_length": focal, "principal_point": principal}
        try:
            pose = lifting.lift_views(
                inputs.members_2d,
                noise=inputs.member_noise,
                humanoid=inputs.humanoid,
                initial=inputs.approximate_3d.keypoints,
                **lens,
            )
        except InvalidKeypointsError as err:  # Fewer than 2 usable members.
            logger.warning("lifting from the views failed (%s); using the approximate pose", err)
            return inputs.approximate_3d
        # Photos of people are mostly frontal: where the members' views do not
        # decide depth, their BlazePose world keypoints (people's depth) do, in the
        # handedness and labels their 2D poses were lifted in.
        member_world = None
        if inputs.world_keypoints is not None:
            member_world = lifting.members_world(
                inputs.world_keypoints,
                mirrored=inputs.mirrored,
                swapped=inputs.swapped ^ pose.members.swapped,
            )
        return lifting.depth_from_people(pose, inputs.approximate_2d, member_world)


LIFTERS: dict[str, Callable[[], Lifter]] = {
    "views": ViewsLifter,
    "approximate": lambda: SingleViewLifter("default"),
    "default": lambda: SingleViewLifter("default"),
    "kinematic": lambda: SingleViewLifter("kinematic"),
    "pmp": lambda: SingleViewLifter("pmp"),
    "blazepose": lambda: SingleViewLifter("blazepose"),
}
"""Lifter name -> a zero-argument factory. ``views`` is :func:`~humanoid_pose.learn_pose`'s
default; the CLI offers every name."""


LIFT_METHODS: tuple[str, ...] = tuple(LIFTERS)
"""The built-in lifters' names (:func:`lifter_names` includes registered ones)."""


def lifter_names() -> tuple[str, ...]:
    """The registered lifters' names, in registration order."""
    return tuple(LIFTERS)


def register_lifter(name: str, factory: Callable[[], Lifter], *, replace: bool = False) -> None:
    """Make a lifter available by name (``learn_pose(lifter=name)``, ``--lift name``).

    Args:
        name: A new name (lower case, no spaces).
        factory: Zero-argument callable returning a :class:`Lifter` (a class will do).
        replace: Allow replacing a registered name.

    Raises:
        ValueError: On an empty or taken name (without ``replace``), or a factory
            that is not callable.
    """
    if not isinstance(name, str) or not name or name != name.strip().lower() or " " in name:
        raise ValueError(f"A lifter's name must be lower case with no spaces. Got {name!r}.")
    if not callable(factory):
        raise ValueError(f"factory must be callable (a Lifter class will do). Got {factory!r}.")
    if name in LIFTERS and not replace:
        raise ValueError(f"A lifter named {name!r} is registered already (replace=True).")
    LIFTERS[name] = factory


def get_lifter(lifter: str | Lifter) -> Lifter:
    """The lifter a name stands for, or the object itself when it is one.

    Raises:
        UnknownNameError: For a name not in :data:`LIFTERS` (the message lists them).
        TypeError: For an object that is not a :class:`Lifter`.
    """
    if isinstance(lifter, str):
        factory = LIFTERS.get(lifter)
        if factory is None:
            raise UnknownNameError("lifting method", lifter, lifter_names())
        lifter = factory()
    if not isinstance(lifter, Lifter) or not isinstance(getattr(lifter, "single_view", None), str):
        raise TypeError(
            "A lifter needs a single_view method name (str) and a lift(inputs) method; "
            f"got {type(lifter).__name__}."
        )
    return lifter
