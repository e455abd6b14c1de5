"""Launch files checked without running them (no launch wheels here).

Each `ros2_ws/src/*/launch/*.launch.py` is read with `ast`, never imported. For
every `Node(package=..., executable=...)` it names:

- the executable exists where `ros2 run` finds it: a prefix of AMENT_PREFIX_PATH
  (or of ros2_ws/install) with the package's ament index marker
  `share/ament_index/resource_index/packages/<pkg>` and `lib/<pkg>/<executable>`
  (as scripts/ros2run.sh resolves it);
- every parameter file (`PathJoinSubstitution([FindPackageShare(pkg), "config",
  "x.yaml"])` or `os.path.join(get_package_share_directory(pkg), ...)`, directly
  or as a launch argument's default) exists in the package's source tree and is
  YAML of the form `node: {ros__parameters: {...}}` with a section for that node;
- every parameter it sets (the `parameters=[{...}]` dicts and the file's keys) is
  one the node declares.

The declared parameters come from the executable's `--help`: every node lists its
ROS parameters there (`node_runner.parameter_help`: "Parameters (...): name
[default]: text; ..."), generated from the same table the node declares from. That
is the node's own answer, with no guessing at which module holds its table (a
static scan of `declare_parameter` calls would have to follow imports and loops).
`use_sim_time` is declared by rclpy on every node. The checks that need the built
workspace skip, saying so, when no xyt package is in the ament index.
"""

from __future__ import annotations

import ast
import functools
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "ros2_ws" / "src"
LAUNCH_FILES = sorted(SRC.glob("*/launch/*.launch.py"))

#: Declared by rclpy on every node.
IMPLICIT_PARAMETERS = {"use_sim_time"}
#: Where parameter_help's paragraph starts in `--help`.
HELP_MARKER = "Parameters (--ros-args -p name:=value, or --params-file FILE):"
HELP_TIMEOUT = 120.0  # [s] generous: imports on a loaded 2-core machine


@dataclass(frozen=True)
class ParamFile:
    """A parameter file in a package's share directory: (package, path parts)."""

    package: str
    parts: tuple[str, ...]

    def source_path(self) -> Path:
        return source_dirs()[self.package].joinpath(*self.parts)

    def __str__(self) -> str:
        return f"{self.package}/share/{'/'.join(self.parts)}"


@dataclass
class NodeSpec:
    """One `Node(...)` of a launch file, as far as it can be read statically."""

    line: int
    package: str | None
    executable: str | None
    name: str | None = None
    files: list[ParamFile] = field(default_factory=list)
    keys: set[str] = field(default_factory=set)
    unreadable: list[str] = field(default_factory=list)

    @property
    def node_name(self) -> str:
        """The node's name: `name=` if given, else the executable's (every xyt node's rule)."""
        return self.name or self.executable or "?"


def _call_name(node: ast.AST) -> str:
    """`Node` for Node(...) and launch_ros.actions.Node(...), `join` for os.path.join(...)."""
    if isinstance(node, ast.Call):
        func = node.func
        if isinstance(func, ast.Name):
            return func.id
        if isinstance(func, ast.Attribute):
            return func.attr
    return ""


def _const_str(node: ast.AST | None) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def _keyword(call: ast.Call, name: str) -> ast.AST | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


class LaunchReader:
    """Resolves the names, launch arguments and parameter entries of one launch module."""

    def __init__(self, source: str, filename: str = "<launch>") -> None:
        self.tree = ast.parse(source, filename)
        self.assigned: dict[str, ast.AST] = {}
        self.arguments: dict[str, ast.AST | None] = {}
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Assign) and len(node.targets) == 1:
                target = node.targets[0]
                if isinstance(target, ast.Name):
                    self.assigned[target.id] = node.value
            if _call_name(node) == "DeclareLaunchArgument":
                arg = _const_str(node.args[0]) if node.args else _const_str(_keyword(node, "name"))
                if arg is not None:
                    self.arguments[arg] = _keyword(node, "default_value")

    def _resolve(self, node: ast.AST | None, depth: int = 0) -> ast.AST | None:
        """Follow variable names and LaunchConfiguration(arg) to what they stand for."""
        while depth < 20 and node is not None:
            depth += 1
            if isinstance(node, ast.Name) and node.id in self.assigned:
                node = self.assigned[node.id]
            elif _call_name(node) == "LaunchConfiguration" and node.args:
                arg = _const_str(node.args[0])
                if arg not in self.arguments:
                    return node
                node = self.arguments[arg]
            else:
                return node
        return node

    def _param_file(self, node: ast.AST) -> ParamFile | None:
        if _call_name(node) == "PathJoinSubstitution" and node.args:
            items = node.args[0]
            if not isinstance(items, (ast.List, ast.Tuple)) or not items.elts:
                return None
            head, rest = items.elts[0], items.elts[1:]
        elif _call_name(node) == "join" and node.args:
            head, rest = node.args[0], node.args[1:]
        else:
            return None
        head = self._resolve(head)
        if _call_name(head) not in ("FindPackageShare", "get_package_share_directory"):
            return None
        package = _const_str(head.args[0]) if head.args else None
        parts = [_const_str(self._resolve(part)) for part in rest]
        if package is None or None in parts:
            return None
        return ParamFile(package, tuple(parts))

    def _dict_keys(self, node: ast.Dict, spec: NodeSpec) -> None:
        for key, value in zip(node.keys, node.values, strict=True):
            if key is None:  # {**other}
                inner = self._resolve(value)
                if isinstance(inner, ast.Dict):
                    self._dict_keys(inner, spec)
                else:
                    spec.unreadable.append(f"**{ast.unparse(value)}")
            elif _const_str(key) is not None:
                spec.keys.add(_const_str(key))
            else:
                spec.unreadable.append(f"key {ast.unparse(key)}")

    def nodes(self) -> list[NodeSpec]:
        """Every Node(...) call with its package, executable, name and parameters."""
        found = []
        for call in ast.walk(self.tree):
            if _call_name(call) != "Node":
                continue
            spec = NodeSpec(
                line=call.lineno,
                package=_const_str(self._resolve(_keyword(call, "package"))),
                executable=_const_str(self._resolve(_keyword(call, "executable"))),
                name=_const_str(self._resolve(_keyword(call, "name"))),
            )
            entries = self._resolve(_keyword(call, "parameters"))
            if isinstance(entries, (ast.List, ast.Tuple)):
                for entry in entries.elts:
                    resolved = self._resolve(entry)
                    if isinstance(resolved, ast.Dict):
                        self._dict_keys(resolved, spec)
                    elif (file := self._param_file(resolved)) is not None:
                        spec.files.append(file)
                    else:
                        spec.unreadable.append(ast.unparse(entry))
            elif entries is not None:
                spec.unreadable.append(ast.unparse(entries))
            found.append(spec)
        return sorted(found, key=lambda s: s.line)


# --- the workspace: source packages, the ament index, declared parameters ---------------


@functools.cache
def source_dirs() -> dict[str, Path]:
    """Package name -> source directory, from every ros2_ws/src/*/package.xml."""
    dirs = {}
    for manifest in SRC.glob("*/package.xml"):
        name = ET.parse(manifest).getroot().findtext("name")
        if name:
            dirs[name.strip()] = manifest.parent
    return dirs


def _prefixes() -> list[Path]:
    """AMENT_PREFIX_PATH, then this repository's install (isolated or merged layout)."""
    paths = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    install = ROOT / "ros2_ws" / "install"
    if install.is_dir():
        paths += sorted(p for p in install.iterdir() if p.is_dir()) + [install]
    return paths


def _index_prefix(package: str) -> Path | None:
    marker = Path("share", "ament_index", "resource_index", "packages", package)
    return next((p for p in _prefixes() if (p / marker).is_file()), None)


def executable_path(package: str, executable: str) -> Path | None:
    """`<prefix>/lib/<package>/<executable>` of the first prefix indexing the package."""
    prefix = _index_prefix(package)
    if prefix is None:
        return None
    path = prefix / "lib" / package / executable
    return path if path.is_file() and os.access(path, os.X_OK) else None


def _require_built() -> None:
    if not any(_index_prefix(name) for name in source_dirs()):
        pytest.skip(
            "the workspace is not built (no package of ros2_ws/src in the ament index of "
            "AMENT_PREFIX_PATH or ros2_ws/install): build it and source install/setup.bash"
        )


def parse_parameter_help(text: str) -> set[str]:
    """Parameter names of a `--help` text holding node_runner.parameter_help's paragraph."""
    for paragraph in re.split(r"\n\s*\n", text):
        flat = " ".join(paragraph.split())  # undo argparse's wrapping
        start = flat.find(HELP_MARKER)
        if start >= 0:
            body = flat[start + len(HELP_MARKER) :]
            return set(re.findall(r"(?:^|; )([A-Za-z_][A-Za-z0-9_.]*) \[", body.strip()))
    return set()


@functools.cache
def declared_parameters(package: str, executable: str) -> frozenset[str]:
    """What the executable's `--help` says it declares (plus rclpy's own)."""
    path = executable_path(package, executable)
    assert path is not None, f"{package}/{executable}: not in the ament index"
    done = subprocess.run(
        [sys.executable, str(path), "--help"],
        capture_output=True,
        text=True,
        timeout=HELP_TIMEOUT,
    )
    assert done.returncode == 0, f"{package}/{executable} --help: exit {done.returncode}"
    names = parse_parameter_help(done.stdout)
    assert names, (
        f"{package}/{executable} --help lists no parameters (no '{HELP_MARKER}' paragraph): "
        "cannot tell which parameters it declares"
    )
    return frozenset(names | IMPLICIT_PARAMETERS)


def _file_sections(file: ParamFile, node_name: str) -> dict:
    """The ros__parameters of `file` that apply to `node_name`; asserts the file's form."""
    path = file.source_path()
    assert path.is_file(), f"parameter file {file}: no {path.relative_to(ROOT)}"
    data = yaml.safe_load(path.read_text())
    assert isinstance(data, dict) and data, f"{file}: not a mapping of node names"
    applying: dict = {}
    for node, section in data.items():
        assert isinstance(section, dict) and set(section) == {"ros__parameters"}, (
            f"{file}: '{node}' must hold exactly ros__parameters, has {section!r:.80}"
        )
        assert isinstance(section["ros__parameters"], dict), f"{file}: '{node}' parameters"
        if str(node).strip("/") in ("**", node_name):
            applying.update(section["ros__parameters"])
    assert applying, f"{file}: no section for node '{node_name}' (nor '/**')"
    return applying


# --- the tests ---------------------------------------------------------------------------

LAUNCH_IDS = [str(p.relative_to(SRC)) for p in LAUNCH_FILES]


def _read(path: Path) -> list[NodeSpec]:
    return LaunchReader(path.read_text(), str(path)).nodes()


def test_the_reader_resolves_what_launch_files_write():
    source = """
sim = {"use_sim_time": True}
cfg = PathJoinSubstitution([FindPackageShare("pkg_a"), "config", "a.yaml"])
def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("params", default_value=cfg),
        Node(package="pkg_a", executable="exe_a", parameters=[LaunchConfiguration("params")]),
        Node(package="pkg_b", executable="exe_b", name="renamed",
             parameters=[{**sim, "rate": LaunchConfiguration("rate")},
                         os.path.join(get_package_share_directory("pkg_b"), "config", "b.yaml")]),
        launch_ros.actions.Node(package="pkg_c", executable="exe_c", parameters=[unknown]),
    ])
"""
    a, b, c = LaunchReader(source).nodes()
    assert (a.package, a.executable, a.files, a.keys) == (
        "pkg_a",
        "exe_a",
        [ParamFile("pkg_a", ("config", "a.yaml"))],
        set(),
    )
    assert b.node_name == "renamed" and b.keys == {"use_sim_time", "rate"}
    assert b.files == [ParamFile("pkg_b", ("config", "b.yaml"))]
    assert c.unreadable == ["unknown"]


def test_the_help_parser_reads_parameter_help():
    text = (
        "usage: x [-h]\n\nA node. Parameters (--ros-args -p name:=value, or --params-file\n"
        "FILE): rate [2.0]: [Hz] publish rate; 0 = off; frame_id ['camera']: frame\n"
        "of the images; dust\n[[]]: specks\n\noptions:\n  -h, --help  show this help message\n"
    )
    assert parse_parameter_help(text) == {"rate", "frame_id", "dust"}
    assert parse_parameter_help("usage: x [-h]\n\noptions:\n  -h, --help  help\n") == set()


def test_there_are_launch_files():
    assert LAUNCH_FILES, f"no launch file under {SRC.relative_to(ROOT)}/*/launch/"


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=LAUNCH_IDS)
def test_every_node_is_readable(path):
    nodes = _read(path)
    assert nodes, f"{path.name}: no Node(...)"
    for node in nodes:
        where = f"{path.name}:{node.line}"
        assert node.package and node.executable, f"{where}: package/executable not literal"
        assert not node.unreadable, (
            f"{where}: parameters not statically readable: {node.unreadable}"
        )


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=LAUNCH_IDS)
def test_parameter_files_exist_and_have_the_node_form(path):
    for node in _read(path):
        for file in node.files:
            assert file.package in source_dirs(), (
                f"{path.name}:{node.line}: {file}: no package '{file.package}' in ros2_ws/src"
            )
            _file_sections(file, node.node_name)


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=LAUNCH_IDS)
def test_executables_are_in_the_ament_index(path):
    _require_built()
    missing = [
        f"{path.name}:{n.line}: {n.package}/{n.executable}"
        for n in _read(path)
        if executable_path(n.package, n.executable) is None
    ]
    assert not missing, "not found the way `ros2 run` finds them:\n" + "\n".join(missing)


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=LAUNCH_IDS)
def test_every_parameter_set_is_declared(path):
    _require_built()
    problems = []
    for node in _read(path):
        if executable_path(node.package, node.executable) is None:
            problems.append(f"{node.package}/{node.executable}: no such executable")
            continue
        declared = declared_parameters(node.package, node.executable)
        sets = {name: "the launch file" for name in node.keys}
        for file in node.files:
            sets.update(dict.fromkeys(_file_sections(file, node.node_name), str(file)))
        problems += [
            f"{path.name}:{node.line}: {node.executable} does not declare '{name}' (set in {src})"
            for name, src in sorted(sets.items())
            if name not in declared
        ]
    assert not problems, "\n".join(problems)
