"""The lift stage's registry and its built-in lifters (humanoid_pose.lifting.lifters).

The end-to-end proof that a lifter from outside the package drives the humanoid
is tests/test_pipeline.py::test_a_lifter_from_outside_the_package_drives_the_humanoid.
"""

from __future__ import annotations

import numpy as np
import pytest

from humanoid_pose.errors import UnknownNameError
from humanoid_pose.lifting.lifters import (
    LIFT_METHODS,
    LIFTERS,
    Lifter,
    LiftInputs,
    SingleViewLifter,
    ViewsLifter,
    get_lifter,
    lifter_names,
    register_lifter,
)
from humanoid_pose.robot.catalog import posture_keypoints


def test_the_built_in_lifters_are_lifters_and_the_cli_offers_them():
    from humanoid_pose.cli import build_parser

    assert LIFT_METHODS == ("views", "approximate", "default", "kinematic", "pmp", "blazepose")
    for name in LIFT_METHODS:
        lifter = get_lifter(name)
        assert isinstance(lifter, Lifter)
        assert lifter.single_view == ("default" if name in ("views", "approximate") else name)
    learn = ["learn", "tree pose", "--out", "run"]
    for name in lifter_names():  # The CLI reads the registry: every name parses.
        assert build_parser().parse_args([*learn, "--lift", name]).lift == name
    assert build_parser().parse_args(learn).lift == "views"
    with pytest.raises(SystemExit):
        build_parser().parse_args([*learn, "--lift", "triangulate"])


def test_registering_a_lifter():
    class Toy:
        single_view = "default"

        def lift(self, inputs):
            return inputs.approximate_3d

    register_lifter("toy", Toy)
    try:
        assert "toy" in lifter_names() and isinstance(get_lifter("toy"), Toy)
        with pytest.raises(ValueError, match="registered already"):
            register_lifter("toy", Toy)
        register_lifter("toy", Toy, replace=True)
    finally:
        LIFTERS.pop("toy")
    for bad in ("", "Toy", "two words", 3):
        with pytest.raises(ValueError, match="lower case"):
            register_lifter(bad, Toy)
    with pytest.raises(ValueError, match="callable"):
        register_lifter("toy", "not a factory")
    with pytest.raises(UnknownNameError, match="views"):
        get_lifter("toy")  # Gone again, and the message lists the names.


def test_an_object_without_the_protocol_is_refused():
    class NoName:
        def lift(self, inputs):
            return None

    class NotAString:
        single_view = 3

        def lift(self, inputs):
            return None

    for bad in (object(), NoName(), NotAString()):
        with pytest.raises(TypeError, match="single_view"):
            get_lifter(bad)


def _inputs(n_members: int) -> LiftInputs:
    from humanoid_pose.lifting import lift
    from humanoid_pose.robot.model import load_humanoid

    truth = posture_keypoints("warrior ii")
    pose_2d = np.column_stack([truth[:, 1], -truth[:, 2]])
    members = np.repeat(pose_2d[None], n_members, axis=0)
    approx = lift(pose_2d, noise=0.02)
    return LiftInputs(
        approximate_2d=pose_2d,
        approximate_3d=approx,
        members_2d=members,
        members_px=members * 400.0,
        image_sizes=np.full((n_members, 2), 640.0),
        mirrored=np.zeros(n_members, bool),
        swapped=np.zeros(n_members, bool),
        world_keypoints=None,
        humanoid=load_humanoid(),
        member_noise=0.01,
    )


def test_the_single_view_lifters_return_the_pipeline_s_lift_and_views_fall_back(caplog):
    """The approximate and single-view lifters hand back the lift the pipeline made
    with their method; the views' lifter with one member (nothing to fit) logs why
    and does the same."""
    inputs = _inputs(1)
    assert get_lifter("approximate").lift(inputs) is inputs.approximate_3d
    assert SingleViewLifter("pmp").lift(inputs) is inputs.approximate_3d
    with caplog.at_level("WARNING", logger="humanoid_pose.lifting.lifters"):
        assert ViewsLifter().lift(inputs) is inputs.approximate_3d
    assert "lifting from the views failed" in caplog.text
