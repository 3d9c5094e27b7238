"""Robots: built-in robot map files, user map files, and fetched robot models.

Every humanoid the pipeline drives is described by a robot map file
(:mod:`humanoid_pose.robot.mapfile`): the project's own humanoid, dm_control's
suite and CMU humanoids, and the Unitree G1, whose MJCF and meshes are fetched
once from a pinned registry wheel (:mod:`humanoid_pose.robot.fetch`).
"""

from __future__ import annotations

from pathlib import Path

from humanoid_pose._deprecated import moved_names
from humanoid_pose._paths import DATA_DIR
from humanoid_pose.errors import UnknownNameError

# As modules: this one holds none of their names, so each old path through it warns.
from humanoid_pose.robot import fetch, mapfile

__all__ = ["BUILTIN_MAPS_DIR", "BUILTIN_ROBOTS", "builtin_map", "builtin_map_path", "robot_status"]

# Before 0.2 this was the package humanoid_pose.robots, whose __init__ handed out the
# names of its fetch and mapfile modules; they live there.
__getattr__ = moved_names(
    __name__,
    {
        "ROBOT_PACKAGES": "humanoid_pose.robot.fetch",
        "FetchError": "humanoid_pose.robot.fetch",
        "RobotPackage": "humanoid_pose.robot.fetch",
        "fetch_robot": "humanoid_pose.robot.fetch",
        "fetched_dir": "humanoid_pose.robot.fetch",
        "is_fetched": "humanoid_pose.robot.fetch",
        "robots_cache_dir": "humanoid_pose.robot.fetch",
        "MAP_FORMAT": "humanoid_pose.robot.mapfile",
        "MAP_VERSION": "humanoid_pose.robot.mapfile",
        "ActuatorGroup": "humanoid_pose.robot.mapfile",
        "FootEntry": "humanoid_pose.robot.mapfile",
        "KeypointEntry": "humanoid_pose.robot.mapfile",
        "RobotMap": "humanoid_pose.robot.mapfile",
        "RobotMapError": "humanoid_pose.robot.mapfile",
        "SelfCollision": "humanoid_pose.robot.mapfile",
        "load_robot_map": "humanoid_pose.robot.mapfile",
        "parse_robot_map": "humanoid_pose.robot.mapfile",
    },
)

BUILTIN_MAPS_DIR = DATA_DIR / "robots"
"""Where the built-in robot map files are (``humanoid_pose/data/robots/*.json``)."""

BUILTIN_ROBOTS = ("humanoid", "dm_suite", "cmu", "g1")
"""Names of the built-in robot maps, in the order ``robots list`` shows them."""


def builtin_map_path(name: str) -> Path:
    """Path of a built-in robot map file.

    Raises:
        UnknownNameError: For a name that is not built in.
    """
    if name not in BUILTIN_ROBOTS:
        raise UnknownNameError(
            "robot", name, BUILTIN_ROBOTS, hint="Or give a robot map file (.json)."
        )
    return BUILTIN_MAPS_DIR / f"{name}.json"


def builtin_map(name: str) -> mapfile.RobotMap:
    """The parsed built-in robot map ``name``."""
    return mapfile.load_robot_map(builtin_map_path(name))


def robot_status(name: str) -> dict[str, str]:
    """What ``robots list`` says of a built-in robot: its MJCF, and whether it is there.

    Returns:
        ``{"name", "mjcf", "status", "map"}``: status is "built in" (shipped or
        installed with a dependency), "fetched", "not fetched" or "missing".
    """
    m = builtin_map(name)
    if name in fetch.ROBOT_PACKAGES:
        status = "fetched" if fetch.is_fetched(name) else "not fetched"
    else:
        status = "built in" if m.mjcf.is_file() else "missing"
    return {"name": name, "mjcf": str(m.mjcf), "status": status, "map": str(m.path)}
