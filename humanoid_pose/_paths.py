"""Where the files that ship with the package live.

The MJCF models sit at the top of the repository (``models/``) and ship inside
the wheel as ``humanoid_pose/models`` (``pyproject.toml`` maps the one onto the
other). They are found through the import system, which knows both layouts (a
wheel, and an editable install's mapping), never through the repository root.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

__all__ = ["DATA_DIR", "HUMANOID_XML", "MODELS_DIR", "PACKAGE_DIR", "SCENE_XML"]

PACKAGE_DIR = Path(__file__).resolve().parent
DATA_DIR = PACKAGE_DIR / "data"


def _models_dir() -> Path:
    spec = importlib.util.find_spec("humanoid_pose.models")
    locations = [] if spec is None else list(spec.submodule_search_locations or ())
    for location in locations:
        if (Path(location) / "humanoid.xml").is_file():
            return Path(location).resolve()
    raise ImportError(
        "humanoid_pose.models (the MJCF models) is not installed with the package; "
        f"searched {locations or 'nowhere'}. Reinstall humanoid-pose (pip install .)."
    )


MODELS_DIR = _models_dir()
HUMANOID_XML = MODELS_DIR / "humanoid.xml"
SCENE_XML = MODELS_DIR / "scene.xml"
