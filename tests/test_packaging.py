"""The package as a user installs it: a wheel that carries its models.

``models/`` (MJCF) sits at the top of the repository and ships inside the wheel
as ``humanoid_pose/models``; nothing in the package may find files through the
repository root. ``.ci/run`` goes further: it installs the wheel into a fresh
virtual environment and runs ``humanoid-pose learn`` from outside the checkout.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "humanoid_pose"


def _pyproject() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)


def test_every_package_is_listed():
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in PACKAGE.rglob("__init__.py")}
    assert listed == on_disk | {"humanoid_pose.models"}


def test_no_module_finds_files_through_the_repository_root():
    # A path built from the package's own location upwards (Path(__file__).parent.parent,
    # .parents[1]) is the repository root in a checkout and site-packages in a wheel.
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr == "parent":
                inner = node.value
                if isinstance(inner, ast.Attribute) and inner.attr == "parent":
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
            if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Attribute):
                if node.value.attr == "parents":
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
            if isinstance(node, ast.Name) and node.id == "REPO_DIR":
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # The installed setuptools builds it (no download): the tests run offline.
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
            str(ROOT),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    (whl,) = out.glob("humanoid_pose-*.whl")
    return whl


def test_the_wheel_carries_the_models_and_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for model in (ROOT / "models").glob("*.xml"):
        assert f"humanoid_pose/models/{model.name}" in names
    assert "humanoid_pose/data/postures.json" in names
    for robot in (PACKAGE / "data" / "robots").glob("*.json"):
        assert f"humanoid_pose/data/robots/{robot.name}" in names
    sources = {str(p.relative_to(ROOT)) for p in PACKAGE.rglob("*.py")}
    assert sources <= names


def test_the_installed_wheel_loads_its_humanoid_outside_the_checkout(wheel, tmp_path):
    target = tmp_path / "site"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--target",
            str(target),
            str(wheel),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    code = (
        "import humanoid_pose, humanoid_pose._paths as p\n"
        "from humanoid_pose.robot.model import load_humanoid\n"
        "from humanoid_pose.robot.catalog import CATALOG\n"
        "h = load_humanoid()\n"
        "print(humanoid_pose.__file__, p.MODELS_DIR, len(h.joint_names), len(CATALOG))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(target))  # Before the editable install's finder.
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    module, models, joints, postures = proc.stdout.split()
    assert Path(module).is_relative_to(target) and Path(models) == target / "humanoid_pose/models"
    assert int(joints) > 20 and int(postures) == 14  # 9 on feet or seat, 5 on the floor.


# Names with a leading underscore that are public API of the standard library.
_PUBLIC_UNDERSCORE = {"_exit", "_asdict", "_replace", "_fields", "_make"}


def _private_uses(path: Path) -> list[str]:
    """Private names of other modules that ``path`` uses: ``x._name`` where the module
    defines no ``_name`` itself, and ``from humanoid_pose... import _name`` of a name
    that is not a module of the package (``_json``, ``_gl``: modules kept internal)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    own: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            own.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.keyword) and node.arg:
            own.add(node.arg)  # dataclasses.replace(x, _field=...) and the like
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_"):
            name = node.attr
            if name.startswith("__") or name in own or name in _PUBLIC_UNDERSCORE:
                continue
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            found.append(f"{node.lineno}: {ast.unparse(node)}")
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("humanoid_pose"):
            base = ROOT.joinpath(*node.module.split("."))
            for alias in node.names:
                is_module = (base / f"{alias.name}.py").is_file() or (base / alias.name).is_dir()
                dunder = alias.name.startswith("__")
                if alias.name.startswith("_") and not dunder and not is_module:
                    found.append(f"{node.lineno}: from {node.module} import {alias.name}")
    return found


def test_no_module_uses_another_modules_private_names():
    offenders = {
        str(p.relative_to(ROOT)): uses for p in PACKAGE.rglob("*.py") if (uses := _private_uses(p))
    }
    assert offenders == {}, offenders


def test_the_private_name_check_catches_a_planted_use(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from humanoid_pose.robot.model import _robot_map_for\n"
        "def f(h):\n    return h._root_body_id\n"
    )
    assert [u.split(": ")[1] for u in _private_uses(probe)] == [
        "from humanoid_pose.robot.model import _robot_map_for",
        "h._root_body_id",
    ]


def test_every_third_party_import_is_declared():
    """Each module the package imports from outside itself and the standard library
    is one of pyproject.toml's dependencies (by its distribution's name), so a
    fresh install cannot miss one that happens to come with another package."""
    import importlib.metadata
    import re

    project = _pyproject()["project"]
    # The optional extras count (their imports are guarded: Dask is used only when
    # installed); the test tools do not.
    extras = [d for k, v in project["optional-dependencies"].items() if k not in ("test", "dev")
              for d in v]  # fmt: skip
    declared = {
        re.split(r"[<>=\[ ;]", d, maxsplit=1)[0].lower().replace("_", "-")
        for d in project["dependencies"] + extras
    }
    imported = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                imported |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                imported.add(node.module.split(".")[0])
    third_party = imported - set(sys.stdlib_module_names) - {"humanoid_pose", "__future__"}
    dists = importlib.metadata.packages_distributions()
    missing = {}
    for name in sorted(third_party):
        owners = {d.lower().replace("_", "-") for d in dists.get(name, [name])}
        if not owners & declared:
            missing[name] = sorted(owners)
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"


def test_one_opencv_and_no_jax():
    """The README's setup drops what the estimator's fork requires and nothing uses:
    one OpenCV distribution (two install one ``cv2`` over the other) and no jax,
    which every ``import mink`` would otherwise load (qpsolvers probes its jaxopt
    solver): seen failing in a venv set up without that step."""
    from importlib import metadata

    opencv = sorted(
        d.metadata["Name"].lower()
        for d in metadata.distributions()
        if d.metadata["Name"] and d.metadata["Name"].lower().startswith("opencv")
    )
    assert opencv == ["opencv-python-headless"], opencv
    names = {(d.metadata["Name"] or "").lower().replace("_", "-") for d in metadata.distributions()}
    unused = {"jax", "jaxlib", "ml-dtypes", "opt-einsum", "sentencepiece", "sounddevice"}
    assert not names & unused, sorted(names & unused)
    code = "import sys, mink, humanoid_pose.robot.retarget; print('jax' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "False", proc.stdout


def test_the_estimator_opens_no_internet_socket(tmp_path, real_people_dir):
    """BlazePose as the package runs it makes no network connection: traced at the
    system-call level, since MediaPipe's native code bypasses Python's sockets.
    Official ``mediapipe`` 1.5 (its tasks API, the same bundle) fails this: it
    resolves play.googleapis.com for its usage metrics (README, "Quick start"); the
    fork this package uses opens no internet socket at all."""
    import shutil

    strace = shutil.which("strace")
    if strace is None:
        pytest.skip("strace is not installed (CI installs it)")
    photo = sorted(real_people_dir.glob("*.jpg"))[0]
    code = (
        "import time, cv2, numpy as np\n"
        "from humanoid_pose.images.estimation import BlazePoseEstimator\n"
        f"image = np.ascontiguousarray(cv2.imread({str(photo)!r})[:, :, ::-1])\n"
        "with BlazePoseEstimator() as e:\n"
        "    found = [len(e.estimate(image)) for _ in range(10)]\n"
        "    time.sleep(2.0)\n"
        "print(sum(found))\n"
    )
    log = tmp_path / "trace.txt"
    proc = subprocess.run(
        [
            strace,
            "-f",
            "-qq",
            "-e",
            "trace=socket,connect",
            "-o",
            str(log),
            sys.executable,
            "-c",
            code,
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    assert proc.stdout.strip() == "10", proc.stdout  # The estimator did run.
    internet = [c for c in log.read_text().splitlines() if "AF_INET" in c]
    assert not internet, internet[:5]
