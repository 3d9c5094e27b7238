"""The house map of CONTRIBUTING.md, checked: which layer may import which.

Every ``import humanoid_pose...`` of every module (at any depth in the module, lazy
imports included) is read with :mod:`ast`; a module may import from its own layer and
the layers below. The upward imports that exist today are listed with their reason; a
new one fails here, as does any import loop.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "humanoid_pose"

LAYERS = {  # Bottom first, as CONTRIBUTING.md draws them top first.
    "base": [
        "errors", "skeleton", "cache", "native_logs", "_arrays", "_files", "_json", "_paths",
        "_gl", "_deprecated",
    ],
    # One package per stage, in the order of the pipeline (the README's diagram).
    "images": ["images"],
    "consensus": ["consensus"],
    "lifting": ["lifting"],
    "robot": ["robot"],
    "pictures": ["pictures"],
    "run": ["run"],
    "entry": ["pipeline", "cli"],
}  # fmt: skip

# (importer, imported) upward imports that exist today (issue 27 removes them).
KNOWN_UPWARD = {
    # The rendered library draws the catalog postures on the humanoid.
    ("images.sources.library", "pictures.camera"),
    ("images.sources.library", "robot.catalog"),
    ("images.sources.library", "robot.humanoid"),
    ("images.sources.library", "robot.model"),
    ("images.sources.library", "pictures.render"),
    # The kinematic fit's skeleton and joint-range priors are the Humanoid's.
    ("lifting.corpus", "robot.model"),
    ("lifting.corpus", "robot.humanoid"),
    ("lifting.initializer", "robot.humanoid"),
    ("lifting.kinematic", "robot.model"),
    ("lifting.kinematic", "robot.humanoid"),
    ("lifting.lifter", "robot.humanoid"),
    ("lifting.skeleton_fit", "robot.humanoid"),
    ("lifting.views", "robot.model"),
    ("lifting.views", "robot.humanoid"),
    ("lifting.lifters", "robot.humanoid"),  # LiftInputs carries that Humanoid (an annotation).
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if name:
            out[name] = path
    return out


def _imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            found = []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [f"{node.module}.{a.name}" for a in node.names]
                found += names
                # ``from humanoid_pose.robot import model`` imports the package's
                # module, not a name of the package's __init__.
                if not all(n.removeprefix("humanoid_pose.") in modules for n in names):
                    found.append(node.module)
            elif isinstance(node, ast.Import):
                found += [a.name for a in node.names]
            for full in found:
                if full.startswith("humanoid_pose."):
                    target = full.removeprefix("humanoid_pose.")
                    if target in modules and target != name:
                        edges[name].add(target)
    return edges


def _layer(module: str) -> int:
    top = module.split(".")[0]
    for k, (_, members) in enumerate(LAYERS.items()):
        if top in members:
            return k
    raise AssertionError(f"{module} is in no layer of CONTRIBUTING.md's house map")


def test_every_module_has_a_layer():
    for module in _modules():
        _layer(module)


def test_no_new_upward_import():
    edges = _imports(_modules())
    upward = {(m, t) for m, ts in edges.items() for t in ts if _layer(t) > _layer(m)}
    assert upward - KNOWN_UPWARD == set(), sorted(upward - KNOWN_UPWARD)
    assert KNOWN_UPWARD - upward == set(), f"gone, remove from the list: {KNOWN_UPWARD - upward}"


def test_the_import_graph_is_acyclic():
    """No module imports another that imports it back, at any depth (lazy and
    annotation-only imports included). Seen failing with run.schema's annotation
    importing learned.LearnedPose again (learned imports run.schema)."""
    edges = _imports(_modules())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    loops: list[set[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components.
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                loops.append(component)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not loops, loops


_MUJOCO_USERS = ("mujoco", "mink", "dm_control")  # mink and dm_control import mujoco.


def test_the_gl_choice_comes_before_every_mujoco_import():
    """MuJoCo reads MUJOCO_GL when first imported: every module that imports it (or
    mink, dm_control) at its top imports humanoid_pose._gl before, so the backend is
    chosen whichever module is imported first; seen failing with the _gl block moved
    below ``import mujoco`` in model.py."""
    late = []
    for name, path in _modules().items():
        if name == "_gl":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        gl_at = None
        for node in tree.body:
            if (
                isinstance(node, ast.ImportFrom)
                and node.module == "humanoid_pose"
                and any(a.name == "_gl" for a in node.names)
            ):
                gl_at = node.lineno if gl_at is None else gl_at
            roots = []
            if isinstance(node, ast.Import):
                roots = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots = [node.module.split(".")[0]]
            if any(r in _MUJOCO_USERS for r in roots) and (gl_at is None or gl_at > node.lineno):
                late.append(f"{name}:{node.lineno}")
    assert not late, late


def test_importing_the_package_starts_no_process_and_changes_no_environment():
    """``import humanoid_pose`` has no side effects (issue 27): no subprocess (the GL
    probe), no environment variable set, no MuJoCo loaded; the first module that
    needs MuJoCo makes the choice."""
    import os
    import subprocess
    import sys

    code = (
        "import os, subprocess, sys\n"
        "env = dict(os.environ)\n"
        "started = []\n"
        "real = subprocess.Popen.__init__\n"
        "def spy(self, *a, **k):\n"
        "    started.append(a[0] if a else k.get('args'))\n"
        "    real(self, *a, **k)\n"
        "subprocess.Popen.__init__ = spy\n"
        "import humanoid_pose\n"
        "print(started, dict(os.environ) == env, 'mujoco' in sys.modules)\n"
        "import humanoid_pose.robot.model\n"
        "print(bool(started), os.environ.get('MUJOCO_GL'))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    first, then = proc.stdout.strip().splitlines()
    assert first == "[] True False", proc.stdout
    assert then.startswith("True "), proc.stdout  # The probe ran, with the model.


def test_the_run_folder_protocol_is_the_result_s_fields():
    """The run folder's writers take run.records.RunResult instead of importing the
    result classes (which import them): the protocol names exactly their fields, each
    stage as the union of the live result (LearnedPose) and its saved record
    (SavedRun), each other field as both classes annotate it."""
    import dataclasses

    from humanoid_pose.run.learned import LearnedPose, SavedRun
    from humanoid_pose.run.records import RunResult

    live = {f.name: f.type for f in dataclasses.fields(LearnedPose)}
    saved = {f.name: f.type for f in dataclasses.fields(SavedRun)}
    assert set(RunResult.__annotations__) == set(live) == set(saved)
    for name, text in RunResult.__annotations__.items():
        if live[name] == saved[name]:
            assert text == live[name], name  # Same annotation text.
        else:
            stage = (live[name].removesuffix(" | None"), saved[name].removesuffix(" | None"))
            assert text == f"{stage[0]} | {stage[1]} | None", name
            assert saved[name].startswith("Saved"), name


def test_no_test_imports_benchmark_code():
    """Shared helpers of tests and benchmarks live in tests/ (bodies, real_photos,
    real_views) and the benchmarks import them from there, never the other way
    round (issue 27, point 9): seen failing with test_bodies.py's old sys.path line
    into benchmarks/."""
    tests = Path(__file__).resolve().parent
    benchmarks = {p.stem for p in (tests.parent / "benchmarks").glob("*.py")}
    found = []
    for path in sorted(tests.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if path != Path(__file__).resolve() and re.search(
            r"sys\.path\.(insert|append)\(.*benchmarks", text
        ):
            found.append(f"{path.name}: puts benchmarks/ on sys.path")
        for node in ast.walk(ast.parse(text)):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module.split(".")[0]]
            banned = benchmarks | {"benchmarks"}
            found += [f"{path.name}: imports {n}" for n in names if n in banned]
    assert not found, found


def test_every_module_has_its_tests_in_the_file_of_its_name_or_in_the_readme_map():
    """tests/README.md's "Where each module is tested" maps every module without a
    test_<name>.py to the files that test it, and names only files that exist
    (issue 27, point 9; seen failing with humanoid_pose/robot/support.py unmapped)."""
    tests = Path(__file__).resolve().parent
    readme = (tests / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Where each module is tested", 1)[1].split("\n## ", 1)[0]
    mapped = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 2 and cells[0].startswith("`"):
            mapped[cells[0].strip("`")] = re.findall(r"`(test_\w+\.py)`", cells[1])
    own = {p.stem.removeprefix("test_") for p in tests.glob("test_*.py")}
    missing = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).with_suffix("").as_posix()
        stem = rel.rsplit("/", 1)[-1]
        if stem == "__init__" and "/" in rel:  # A sub-package: test_<package>.py.
            stem = rel.rsplit("/", 2)[-2]
        if stem not in own and rel not in mapped:
            missing.append(rel)
    assert not missing, f"no test file of its name and not in tests/README.md: {missing}"
    for module, files in mapped.items():
        assert files, module
        for f in files:
            assert (tests / f).is_file(), (module, f)


def test_the_docs_name_files_that_exist():
    """Every ``path.py`` README.md and CONTRIBUTING.md name in backticks is a file of the
    repository (a module path may leave out the folders above it): seen failing with the
    README's table still naming ``robots/mapfile.py`` after the move into ``robot/``."""
    root = PACKAGE.parent
    files = [
        p.relative_to(root).as_posix()
        for top in ("humanoid_pose", "tests", "benchmarks", "examples")
        for p in (root / top).rglob("*.py")
    ]
    missing = []
    for doc in ("README.md", "CONTRIBUTING.md"):
        for name in re.findall(r"`([\w./]+\.py)`", (root / doc).read_text(encoding="utf-8")):
            if not any(f == name or f.endswith("/" + name) for f in files):
                missing.append(f"{doc}: {name}")
    assert not missing, missing
