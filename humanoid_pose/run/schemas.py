"""JSON Schemas of the files users write and read, generated from their one description.

Each file format is described once, as a pydantic model that the package reads the
file with: the robot map (:class:`humanoid_pose.robot.mapfile.RobotMapDoc`) and a
run's ``pose.json`` (:class:`humanoid_pose.run.schema.PoseDocument`, which its writer
checks against too). The
JSON Schema generated from it ships in ``humanoid_pose/data/schemas`` (a test keeps
the shipped file equal to the generated one), so an editor can check a file as it is
typed: point the file's ``"$schema"`` at it, or ``humanoid-pose schema robot-map``
(``pose``) prints it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from humanoid_pose._paths import DATA_DIR
from humanoid_pose.errors import UnknownNameError

__all__ = ["SCHEMAS", "json_schema", "schema_text", "shipped_schema_path"]

_DATA = DATA_DIR / "schemas"


def _robot_map() -> dict[str, Any]:
    from humanoid_pose.robot.mapfile import robot_map_json_schema

    return robot_map_json_schema()


def _pose() -> dict[str, Any]:
    from humanoid_pose.run.schema import pose_json_schema

    return pose_json_schema()


SCHEMAS: dict[str, Callable[[], dict[str, Any]]] = {"robot-map": _robot_map, "pose": _pose}
"""Schema name -> the function that generates it."""


def json_schema(name: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of the file format ``name`` (see :data:`SCHEMAS`).

    Raises:
        UnknownNameError: On a name not in :data:`SCHEMAS`.
    """
    if name not in SCHEMAS:
        raise UnknownNameError("schema", name, SCHEMAS)
    return SCHEMAS[name]()


def schema_text(name: str) -> str:
    """The schema as the shipped file holds it (2-space indent, a final newline)."""
    return json.dumps(json_schema(name), indent=2, ensure_ascii=False) + "\n"


def shipped_schema_path(name: str) -> Path:
    """Where the package ships the schema ``name``."""
    json_schema(name)  # Refuses an unknown name.
    return _DATA / f"{name}.schema.json"
