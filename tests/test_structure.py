"""The shape of the code: small science modules, no import circles, one home per concept.

Each rule is its own test, so that a failure names the rule it breaks:

- no module of the ROS-free science core (``xyt_core``) is over ``MAX_CORE_LINES`` lines;
- no import circle between the modules of the workspace's packages (imports at top
  level and inside functions alike: a lazy import hides a circle, it does not break it);
- benchmarks import installed packages: no ``sys.path`` edit;
- no benchmark and no package imports a module of a test folder, and no benchmark imports
  another (what two share lives in a package);
- YAML is parsed by ``xyt_core.records.yaml_files.load_yaml`` only (xyt_sim's budgets
  aside: layer 0 imports nothing above it);
- ``Repeatability`` is built in its home only (``xyt_core.model.uncertainty``: the class
  and ``Repeatability.from_settings``), so every run and node reads the stage's
  repeatability from the settings the same way;
- every service and action server of the packages takes requests through
  ``xyt_common.serving`` (its queue policy: docs/conventions.md, "Load"): no bare
  ``node.create_service`` and no plain rclpy ``ActionServer`` / ``ActionClient``;
- no reference to a tracker's issue by number in code or docs (the tracker is not part of
  the repository: the text says the reason itself). An upstream reference that names its
  repository (``owner/repo#123``) is fine.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "ros2_ws" / "src"
CORE = SRC / "xyt_core" / "xyt_core"
BENCHMARKS = ROOT / "benchmarks"

#: the longest a module of xyt_core may be, in lines
MAX_CORE_LINES = 600
#: where Repeatability may be constructed
REPEATABILITY_HOME = CORE / "model" / "uncertainty.py"
#: test folders' names
TEST_DIRS = ("test", "tests")


#: folders that are not the project's source (build output, environments, caches, runs)
NOT_SOURCE = {
    ".git",
    ".venv",
    "build",
    "install",
    "log",
    "__pycache__",
    ".pytest_cache",
    ".ruff_cache",
    ".hypothesis",
    "runs",
    "reports",
    "node_modules",
}


def _tracked() -> list[Path]:
    """The repository's source files: a walk of the tree without build output (no git,
    which would be a process: this test runs in the ROS-free ``-m "not ros"`` set)."""
    found = []
    stack = [ROOT]
    while stack:
        folder = stack.pop()
        for entry in folder.iterdir():
            if entry.is_dir() and not entry.is_symlink():
                if entry.name not in NOT_SOURCE and not entry.name.endswith(".egg-info"):
                    stack.append(entry)
            elif entry.is_file():
                found.append(entry)
    return sorted(found)


def _in_test_dir(path: Path) -> bool:
    return any(part in TEST_DIRS for part in path.relative_to(ROOT).parts[:-1])


def _package_modules() -> dict[str, Path]:
    """Dotted name -> file, for every module of every Python package under ros2_ws/src."""
    modules: dict[str, Path] = {}
    for pkg_dir in sorted(SRC.iterdir()):
        top = pkg_dir / pkg_dir.name
        if not (top / "__init__.py").is_file():
            continue
        for path in top.rglob("*.py"):
            rel = path.relative_to(pkg_dir).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            modules[".".join(parts)] = path
    return modules


def _imports(path: Path, module: str) -> list[tuple[str, int]]:
    """Every module name imported by ``path`` (``from m import n`` gives ``m`` and ``m.n``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[tuple[str, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            found.append((base, node.lineno))
            found += [(f"{base}.{alias.name}", node.lineno) for alias in node.names]
    return found


def _graph() -> dict[str, set[str]]:
    modules = _package_modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        for target, _ in _imports(path, name):
            if target in modules and target != name and modules[target].name != "__init__.py":
                graph[name].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_core_module_over_the_limit() -> None:
    long = []
    for path in sorted(CORE.rglob("*.py")):
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > MAX_CORE_LINES:
            long.append(f"{path.relative_to(ROOT)}: {n} lines")
    assert not long, f"xyt_core modules over {MAX_CORE_LINES} lines (split by concern): {long}"


def test_no_import_circle() -> None:
    cycles = _cycles(_graph())
    assert not cycles, (
        "modules that import each other (directly or through others); the caller should "
        f"hold what both need: {cycles}"
    )


def test_the_circle_finder_finds_a_circle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def _benchmarks() -> list[Path]:
    return sorted(BENCHMARKS.glob("*.py"))


def test_benchmarks_do_not_edit_sys_path() -> None:
    edits = []
    for path in _benchmarks():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and node.attr == "path"
                and isinstance(node.value, ast.Name)
                and node.value.id == "sys"
            ):
                edits.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not edits, f"benchmarks import installed packages, never a sys.path edit: {edits}"


def _test_module_names() -> set[str]:
    names = set()
    for path in SRC.rglob("*.py"):
        if _in_test_dir(path):
            names.add(path.stem)
    names.update(p.stem for p in (ROOT / "tests").glob("*.py"))
    names.discard("__init__")
    return names


def test_no_benchmark_or_package_imports_a_test_folder() -> None:
    test_names = _test_module_names() | set(TEST_DIRS)
    modules = _package_modules()
    sources = [(p, name) for name, p in modules.items()] + [(p, p.stem) for p in _benchmarks()]
    bad = []
    for path, name in sources:
        for target, line in _imports(path, name):
            if target in modules:
                continue
            head = target.split(".")[0]
            if head in test_names or any(part in TEST_DIRS for part in target.split(".")):
                where = f"{path.relative_to(ROOT)}:{line}"
                if not any(b.startswith(where + " ") for b in bad):
                    bad.append(f"{where} imports {target}")
    assert not bad, f"test folders are not importable code (move it to a package): {bad}"


def test_no_benchmark_imports_another() -> None:
    scripts = {p.stem for p in _benchmarks()}
    bad = [
        f"{path.relative_to(ROOT)}:{line} imports {target}"
        for path in _benchmarks()
        for target, line in _imports(path, path.stem)
        if target.split(".")[0] in scripts - {path.stem}
    ]
    assert not bad, f"a benchmark runs alone: what two share lives in a package: {bad}"


def test_repeatability_is_built_in_its_home_only() -> None:
    construct = re.compile(r"(?<![\w.])Repeatability\(")
    bad = []
    for path in _tracked():
        if path.suffix != ".py" or path == REPEATABILITY_HOME or _in_test_dir(path):
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if construct.search(line) and not line.lstrip().startswith("class "):
                bad.append(f"{path.relative_to(ROOT)}:{n}")
    assert not bad, (
        "build Repeatability with Repeatability.from_settings (xyt_core.model.uncertainty), "
        f"not by hand: {bad}"
    )


#: the modules that may create servers and action clients with rclpy's own calls
SERVING_HOMES = {SRC / "xyt_common" / "xyt_common" / n for n in ("serving.py", "rclpy_fixes.py")}
BARE_SERVER = re.compile(r"\.create_service\(|(?<![\w.])Action(Server|Client)\(")


def test_every_server_takes_the_one_request_policy() -> None:
    bad = []
    for path in _package_modules().values():
        if path in SERVING_HOMES or _in_test_dir(path):
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if BARE_SERVER.search(line) and not line.lstrip().startswith(("class ", "#")):
                bad.append(f"{path.relative_to(ROOT)}:{n}")
    assert not bad, (
        "create services with xyt_common.serving.create_service and action servers / clients "
        f"with rclpy_fixes.SafeActionServer / SafeActionClient (the request queue): {bad}"
    )


#: the one YAML loader, and xyt_sim's budgets (layer 0 imports nothing above it)
YAML_HOMES = (CORE / "records" / "yaml_files.py", SRC / "xyt_sim" / "xyt_sim" / "budget.py")


def test_yaml_files_are_parsed_by_the_one_loader_only() -> None:
    parse = re.compile(r"\byaml\.(safe_load|load|full_load|unsafe_load)(_all)?\(")
    bad = []
    for path in _tracked():
        if path.suffix != ".py" or path in YAML_HOMES or _in_test_dir(path):
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if parse.search(line):
                bad.append(f"{path.relative_to(ROOT)}:{n}")
    assert not bad, (
        "parse YAML with xyt_core.records.yaml_files.load_yaml (duplicate keys refused, "
        f"aliases bounded, no file text in errors), not PyYAML directly: {bad}"
    )


#: "issue 12", "Issues #3", "issue#4"; not "ros2/rclpy#1234" (an upstream reference)
ISSUE_REFERENCE = re.compile(r"(?<![\w/])issues?[ \t]*#?[ \t]*\d+", re.IGNORECASE)
TEXT_SUFFIXES = {".py", ".md", ".txt", ".rst", ".yaml", ".yml", ".xml", ".cfg", ".toml", ".sh"}


def test_no_reference_to_the_tracker_by_number() -> None:
    bad = []
    for path in _tracked():
        if path.suffix not in TEXT_SUFFIXES and path.name not in ("run", "Dockerfile"):
            continue
        if path == Path(__file__).resolve():  # the pattern's own examples
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if ISSUE_REFERENCE.search(line):
                bad.append(f"{path.relative_to(ROOT)}:{n}")
    assert not bad, f"write the reason or the doc section, not the tracker's number: {bad}"


def test_the_issue_pattern() -> None:
    for text in ("issue 23", "Issue #7", "issues 3 and 4", "(issue#12)"):
        assert ISSUE_REFERENCE.search(text), text
    for text in ("ros2/rmw_fastrtps#390", "rosdep#978", "an issue with 3 poses", "tissue 3"):
        assert not ISSUE_REFERENCE.search(text), text
