"""One cache root (issue 13, point 5): every module that keeps a cache agrees on it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import humanoid_pose
from humanoid_pose import pipeline
from humanoid_pose.cache import cache_root
from humanoid_pose.images.sources.http_cache import default_cache_dir as web_cache_dir
from humanoid_pose.lifting import corpus
from humanoid_pose.robot.fetch import robots_cache_dir

PACKAGE = Path(humanoid_pose.__file__).parent
ENV_NAMES = ("XDG_CACHE_HOME", "HUMANOID_POSE_CACHE")

# Modules that still compute a cache root of their own (none left; pipeline.py and
# robots/fetch.py call cache_root() now).
NOT_YET: set[str] = set()


def _settings(tmp_path: Path) -> dict[str, dict[str, str | None]]:
    return {
        "none": {"HUMANOID_POSE_CACHE": None, "XDG_CACHE_HOME": None},
        "empty": {"HUMANOID_POSE_CACHE": "", "XDG_CACHE_HOME": ""},
        "env": {"HUMANOID_POSE_CACHE": str(tmp_path / "env"), "XDG_CACHE_HOME": None},
        "xdg": {"HUMANOID_POSE_CACHE": None, "XDG_CACHE_HOME": str(tmp_path / "xdg")},
        "both": {
            "HUMANOID_POSE_CACHE": str(tmp_path / "env"),
            "XDG_CACHE_HOME": str(tmp_path / "xdg"),
        },
    }


EXPECTED = {
    "none": lambda tmp, home: home / ".cache" / "humanoid-pose",
    "empty": lambda tmp, home: home / ".cache" / "humanoid-pose",
    "env": lambda tmp, home: tmp / "env",
    "xdg": lambda tmp, home: tmp / "xdg" / "humanoid-pose",
    "both": lambda tmp, home: tmp / "env",
}


def _apply(monkeypatch, values: dict[str, str | None], home: Path) -> None:
    monkeypatch.setenv("HOME", str(home))
    for name, value in values.items():
        if value is None:
            monkeypatch.delenv(name, raising=False)
        else:
            monkeypatch.setenv(name, value)


@pytest.mark.parametrize("setting", sorted(EXPECTED))
def test_every_cache_agrees_on_the_root(monkeypatch, tmp_path, setting):
    home = tmp_path / "home"
    _apply(monkeypatch, _settings(tmp_path)[setting], home)
    root = EXPECTED[setting](tmp_path, home)
    assert cache_root() == root
    assert corpus.cache_dir() == root
    assert web_cache_dir() == root / "web"
    assert pipeline.default_cache_dir() == root
    assert robots_cache_dir() == root / "robots"


@pytest.mark.parametrize("setting", sorted(EXPECTED))
def test_explicit_folder_wins_over_the_environment(monkeypatch, tmp_path, setting):
    _apply(monkeypatch, _settings(tmp_path)[setting], tmp_path / "home")
    given = tmp_path / "given"
    assert cache_root(given) == given and cache_root(str(given)) == given
    with corpus.use_cache_dir(given) as where:
        assert where == given and corpus.cache_dir() == given
    assert robots_cache_dir(given) == given / "robots"
    assert corpus.cache_dir() == cache_root()  # Restored after use_cache_dir.


def test_leading_tilde_is_expanded(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("HUMANOID_POSE_CACHE", "~/env")
    assert cache_root() == tmp_path / "env"
    assert corpus.cache_dir() == tmp_path / "env" and web_cache_dir() == tmp_path / "env" / "web"
    monkeypatch.delenv("HUMANOID_POSE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", "~/xdg")
    assert cache_root() == tmp_path / "xdg" / "humanoid-pose"
    assert cache_root("~/given") == tmp_path / "given"


def _names_cache_variable(path: Path) -> list[str]:
    """The cache variables named by a string constant in ``path`` (docstrings aside)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docstrings = {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }
    found = []
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and id(node) not in docstrings
        ):
            found += [name for name in ENV_NAMES if name in node.value]
    return found


def test_no_other_module_computes_a_cache_root():
    offenders = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel == "cache.py" or rel in NOT_YET:
            continue
        found = _names_cache_variable(path)
        if found:
            offenders[rel] = found
    assert offenders == {}, (
        f"compute the cache root with humanoid_pose.cache.cache_root: {offenders}"
    )


def test_the_scan_sees_a_computed_root(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text('"""Uses XDG_CACHE_HOME."""\nimport os\nos.environ.get("XDG_CACHE_HOME")\n')
    assert _names_cache_variable(probe) == ["XDG_CACHE_HOME"]
