"""The shipped JSON Schemas: generated from the models the package reads files with,
and checking files as an editor would (jsonschema, independent of pydantic)."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import jsonschema
import pytest

from humanoid_pose.errors import UnknownNameError
from humanoid_pose.robot import registry as robots
from humanoid_pose.robot.mapfile import RobotMapError, parse_robot_map
from humanoid_pose.run.schemas import SCHEMAS, json_schema, schema_text, shipped_schema_path
from tests.test_run_folder_hostile import _TAMPERED, _document, _edit


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_the_shipped_schema_is_the_generated_one(name):
    """Regenerate with: python -c "from humanoid_pose.run.schemas import *;
    [shipped_schema_path(n).write_text(schema_text(n)) for n in SCHEMAS]"."""
    assert shipped_schema_path(name).read_text() == schema_text(name)
    jsonschema.Draft202012Validator.check_schema(json_schema(name))


def test_the_cli_prints_the_schema():
    proc = subprocess.run(
        [sys.executable, "-m", "humanoid_pose.cli", "schema", "robot-map"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(proc.stdout) == json_schema("robot-map")
    with pytest.raises(UnknownNameError, match="Available: pose, robot-map"):
        json_schema("pose-of-the-day")


def _validator():
    return jsonschema.Draft202012Validator(json.loads(shipped_schema_path("robot-map").read_text()))


@pytest.mark.parametrize("name", sorted(robots.BUILTIN_ROBOTS))
def test_every_builtin_map_validates(name):
    doc = json.loads(robots.builtin_map_path(name).read_text())
    assert not list(_validator().iter_errors(doc))


_BROKEN = [
    (lambda d: d.pop("mjcf"), "mjcf"),
    (lambda d: d.update(version=2), "version"),
    (lambda d: d.update(colour="red"), "colour"),
    (lambda d: d["keypoints"].pop("left_knee"), "keypoints.left_knee"),
    (lambda d: d["keypoints"].update(tail={"body": "torso"}), "keypoints.tail"),
    (lambda d: d["keypoints"]["head"].update(offset=[0, 0]), "keypoints.head.offset"),
    (lambda d: d["keypoints"]["head"].update(offset=[0, 0, "1"]), "keypoints.head.offset[2]"),
    (lambda d: d.update(neutral={"joints": {"knee": 1e300}}), "neutral.joints.knee"),
    (lambda d: d.update(neutral={"joints": {"knee": True}}), "neutral.joints.knee"),
    (
        lambda d: d.update(actuators={"groups": [{"joints": [".*"], "kp": 0, "torque_limit": 1}]}),
        "actuators.groups[0].kp",
    ),
    (lambda d: d.update(balance={"phase_durations": {"land": 0}}), "balance.phase_durations.land"),
    (lambda d: d.update(balance={"phase_durations": {"jump": 1}}), "balance.phase_durations.jump"),
    (lambda d: d.update(existing_sites="maybe"), "existing_sites"),
    (lambda d: d.update(name=""), "name"),
]


@pytest.mark.parametrize("mutate,field", _BROKEN, ids=[b[1] for b in _BROKEN])
def test_a_broken_map_fails_the_schema_and_the_reader_alike(mutate, field):
    """The schema an editor checks against and the package's reader refuse the same
    files, the reader naming the field."""
    doc = json.loads(robots.builtin_map_path("dm_suite").read_text())
    doc = copy.deepcopy(doc)
    mutate(doc)
    assert list(_validator().iter_errors(doc)), field
    with pytest.raises(RobotMapError) as info:
        parse_robot_map(doc, "test")
    assert info.value.field == field


def _pose_validator():
    return jsonschema.Draft202012Validator(json.loads(shipped_schema_path("pose").read_text()))


# The tampered pose.json fields of the run-folder tests; the three whose fault is a
# NaN or a number past any float are left out: JSON Schema sees numbers, not floats.
_TAMPERED_FOR_SCHEMA = [
    t for t in _TAMPERED if not isinstance(t[1], int | float) or abs(t[1]) < 1e300
]
_TAMPERED_FOR_SCHEMA = [t for t in _TAMPERED_FOR_SCHEMA if t[1] == t[1]]


def test_a_saved_document_validates():
    assert not list(_pose_validator().iter_errors(_document()))
    assert not list(_pose_validator().iter_errors(_document(converged=False)))


@pytest.mark.parametrize(
    "path,value,named", _TAMPERED_FOR_SCHEMA, ids=[t[2] for t in _TAMPERED_FOR_SCHEMA]
)
def test_a_tampered_pose_json_fails_the_schema(path, value, named):
    """What the package's reader refuses (tests/test_run_folder_hostile.py), the shipped
    schema refuses too."""
    assert list(_pose_validator().iter_errors(_edit(_document(), path, value))), named
