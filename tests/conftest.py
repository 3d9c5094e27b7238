"""Shared test setup.

``MUJOCO_GL`` is read once, when mujoco is first imported, so it is set here,
before any test module imports mujoco.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import numpy as np  # noqa: E402
import pytest  # noqa: E402

REPO_DIR = Path(__file__).resolve().parents[1]
REAL_PEOPLE_DIR = Path(
    os.environ.get("HUMANOID_POSE_REAL_PEOPLE", REPO_DIR.parent / "shared" / "data" / "real_people")
)


# Where no test may skip (CI sets HUMANOID_POSE_REQUIRE_NO_SKIPS=1), a skip from any
# cause (a missing GL, photo, browser, wheel or module; pytest.skip, importorskip,
# skipif) is reported as a failure, so nothing can vanish into the skip summary.
NO_SKIPS = bool(os.environ.get("HUMANOID_POSE_REQUIRE_NO_SKIPS"))


def _no_skip(report) -> None:
    if NO_SKIPS and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[-1] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = f"Skipped, and HUMANOID_POSE_REQUIRE_NO_SKIPS forbids skips: {reason}"


SLOW_SECONDS = 10.0  # A test this long (setup, call and teardown) must be marked slow.
_unmarked_time: dict[str, float] = {}


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    report = (yield).get_result()
    _no_skip(report)
    if item.get_closest_marker("slow") is None:
        _unmarked_time[item.nodeid] = _unmarked_time.get(item.nodeid, 0.0) + report.duration


def pytest_terminal_summary(terminalreporter):
    """Name the tests over :data:`SLOW_SECONDS` that are not marked slow, so that
    ``-m "not slow"`` keeps its promise (a test's time varies with the machine's load:
    listed, not failed)."""
    slow = sorted(((t, n) for n, t in _unmarked_time.items() if t >= SLOW_SECONDS), reverse=True)
    if slow:
        terminalreporter.section(f"tests over {SLOW_SECONDS:g} s not marked slow")
        for t, name in slow:
            terminalreporter.write_line(f"{t:7.1f} s  {name}")


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    _no_skip((yield).get_result())  # A module skipped whole (importorskip at its top).


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def real_people_dir() -> Path:
    """The folder of real photographs; missing data fails in CI instead of skipping."""
    if not any(REAL_PEOPLE_DIR.glob("*.jpg")):
        if os.environ.get("HUMANOID_POSE_REQUIRE_DATA"):
            pytest.fail(f"No real photographs under {REAL_PEOPLE_DIR}.")
        pytest.skip(f"No real photographs under {REAL_PEOPLE_DIR}.")
    return REAL_PEOPLE_DIR


@pytest.fixture(autouse=True)
def _no_proxies(monkeypatch):
    # Loopback only: a proxy from the environment must never see the tests' requests.
    for name in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1")


@pytest.fixture
def web():
    """A fake web server on 127.0.0.1 (see tests/fake_web.py)."""
    from tests.fake_web import FakeWeb

    with FakeWeb() as server:
        yield server
