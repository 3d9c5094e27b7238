"""The estimation stage's registry (humanoid_pose.images.estimators).

That learn_pose uses a factory given from outside the package:
tests/test_pipeline.py::test_an_estimator_and_a_source_object_from_outside_the_package.
"""

from __future__ import annotations

import functools

import pytest

from humanoid_pose.errors import UnknownNameError
from humanoid_pose.images.estimation import BlazePoseEstimator
from humanoid_pose.images.estimators import (
    ESTIMATORS,
    EstimatorEntry,
    estimator_names,
    get_estimator,
    register_estimator,
)


def test_blazepose_is_registered_with_its_identity_and_the_cli_offers_it():
    from humanoid_pose.cli import build_parser

    entry = get_estimator("blazepose")
    assert isinstance(entry.factory, functools.partial)
    assert entry.factory.func is BlazePoseEstimator
    # The identity without building an estimator is the built one's (test_estimation
    # checks BlazePoseEstimator.identity against a built estimator).
    assert entry.identity() == BlazePoseEstimator.identity(**entry.factory.keywords)
    learn = ["learn", "tree pose", "--out", "run"]
    for name in estimator_names():
        assert build_parser().parse_args([*learn, "--estimator", name]).estimator == name
    assert build_parser().parse_args(learn).estimator == "blazepose"
    with pytest.raises(SystemExit):
        build_parser().parse_args([*learn, "--estimator", "openpose"])


def test_registering_and_resolving_estimators():
    def factory():
        return None

    register_estimator("toy", factory, lambda: ("toy", "1"))
    try:
        assert get_estimator("toy") == ESTIMATORS["toy"] and "toy" in estimator_names()
        with pytest.raises(ValueError, match="registered already"):
            register_estimator("toy", factory)
    finally:
        ESTIMATORS.pop("toy")
    assert get_estimator(factory) == EstimatorEntry(factory, None)  # A bare factory.
    with pytest.raises(UnknownNameError, match="blazepose"):
        get_estimator("openpose")
    with pytest.raises(TypeError, match="factory"):
        get_estimator(3)
    for bad in ("", "Two Words"):
        with pytest.raises(ValueError, match="lower case"):
            register_estimator(bad, factory)
    with pytest.raises(ValueError, match="callable"):
        register_estimator("toy", factory, identity="not callable")
