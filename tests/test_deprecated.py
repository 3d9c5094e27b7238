"""Old import paths (names that modules handed out before each had one home).

Every moved name still resolves from its old module for one release, to the very
object of its new home, with a DeprecationWarning that names the new home; any
other missing name is an AttributeError as usual; and no module lists a moved name
in its ``__all__`` or imports its new home only to hand it out (test_layers checks
that no import loop is left).
"""

from __future__ import annotations

import importlib
import warnings

import pytest

from humanoid_pose._deprecated import MOVED_MODULES, REMOVED_IN, moved_names

_OLD_MODULES = (
    "consensus.clustering", "images.estimation", "images.extraction", "robot.physics",
    "pipeline", "pictures.render", "run.html", "run.folder", "lifting.people",
    "lifting.blazepose", "images.sources.http", "robot.registry",
    "consensus",  # The package that took the old module's name hands out its names.
)  # fmt: skip


def _moved(old: str) -> dict[str, str]:
    module = importlib.import_module(f"humanoid_pose.{old}")
    return module.__getattr__.moved


@pytest.mark.parametrize("old", _OLD_MODULES)
def test_every_old_path_resolves_to_its_new_home_with_a_warning(old):
    module = importlib.import_module(f"humanoid_pose.{old}")
    moved = _moved(old)
    assert moved
    for name, home in moved.items():
        assert name not in module.__all__, (old, name)
        target = getattr(importlib.import_module(home), name)
        with pytest.warns(DeprecationWarning, match=rf"import it from {home}.*{REMOVED_IN}"):
            value = getattr(module, name)
        assert value is target, (old, name)


def test_the_warning_points_at_the_caller():
    from humanoid_pose.consensus import clustering

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clustering.silhouette_samples  # noqa: B018
    assert caught and caught[0].filename == __file__


def test_other_missing_names_are_attribute_errors():
    from humanoid_pose.consensus import clustering

    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        clustering.no_such_name  # noqa: B018
    lookup = moved_names("some.module", {"a": "humanoid_pose.errors"})
    with pytest.raises(AttributeError, match="'some.module' has no attribute 'b'"):
        lookup("b")
    with pytest.warns(DeprecationWarning):
        with pytest.raises(AttributeError):  # The new home lacks the name: not hidden.
            lookup("a")


def test_the_package_itself_uses_no_old_path():
    """Importing and using the package's own modules raises no DeprecationWarning:
    every internal import names the new home (seen failing with consensus importing
    reference_median from clustering)."""
    import subprocess
    import sys

    code = (
        "import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
        "import importlib, pkgutil, humanoid_pose\n"
        "from humanoid_pose._deprecated import MOVED_MODULES\n"
        "for m in pkgutil.walk_packages(humanoid_pose.__path__, 'humanoid_pose.'):\n"
        "    if m.name.endswith('__main__') or m.name in MOVED_MODULES: continue\n"
        "    importlib.import_module(m.name)\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


@pytest.mark.parametrize("old", sorted(MOVED_MODULES))
def test_a_moved_module_s_old_path_is_the_new_module_with_a_warning(old):
    """``import humanoid_pose.run.folder`` (held by a user's code) gives the very module
    ``humanoid_pose.run.folder``, private names included, and says where it went."""
    import subprocess
    import sys

    new = MOVED_MODULES[old]
    code = (
        "import warnings, importlib, sys\n"
        "from humanoid_pose._deprecated import OLD_PACKAGES\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        f"    old = importlib.import_module({old!r})\n"
        f"new = importlib.import_module({new!r})\n"
        # An old package whose new home is a module is a package that hands out
        # the module's names (its old submodules import too).
        f"assert old is new or ({old!r} in OLD_PACKAGES and"
        " all(getattr(old, n) is getattr(new, n) for n in new.__all__)), (old, new)\n"
        f"assert any(issubclass(x.category, DeprecationWarning) and {new!r} in str(x.message)"
        " for x in w), [str(x.message) for x in w]\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_a_moved_module_s_warning_points_at_the_importer(tmp_path):
    """The warning names the line that imports the old path, through ``import`` and
    ``importlib.import_module`` alike, an old package's submodule too (seen failing
    with the import system's frozen frames counted: the warning said ``sys:1``)."""
    import subprocess
    import sys

    script = tmp_path / "user_code.py"
    script.write_text(
        "import importlib, warnings\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    import humanoid_pose.model\n"
        "    from humanoid_pose.sources import folder\n"
        "    importlib.import_module('humanoid_pose.retarget')\n"
        "print(sorted({(x.filename, x.lineno) for x in w}))\n"
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == str([(str(script), 4), (str(script), 5), (str(script), 6)])
