"""Where the files that ship beside the package live."""

from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_DIR = PACKAGE_DIR.parent
# MJCF models live at the top of the repository (``models/``), beside the package.
MODELS_DIR = REPO_DIR / "models"
DATA_DIR = PACKAGE_DIR / "data"
HUMANOID_XML = MODELS_DIR / "humanoid.xml"
SCENE_XML = MODELS_DIR / "scene.xml"
