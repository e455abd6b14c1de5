"""Each package.xml declares exactly what its code uses, and dependencies point down.

The imports of every module (top level and inside functions), the workspace
packages a module or launch file names as a string (executables started by
package name), and the launch files' own imports are mapped to rosdep keys and
compared with the manifest: nothing used may be undeclared, nothing declared
may be unused. A package may only depend on packages of a lower layer.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parent.parent / "ros2_ws" / "src"

#: lower number = lower layer; a package depends only on packages of lower layers
LAYERS = {
    "xyt_interfaces": 0,
    "xyt_sim": 0,
    "xyt_core": 1,
    "xyt_common": 2,
    "xyt_testing": 3,
    "xyt_driver": 4,
    "xyt_vision": 4,
    "xyt_bags": 4,
    "xyt_calibration": 5,
    "xyt_bringup": 6,
}

#: Python import name -> rosdep key, for everything that is not a ROS package of the same name
PYTHON_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "cv2": "python3-opencv",
    "serial": "python3-serial",
    "rosbags": "python3-rosbags-pip",
    # the compressions of rosbags' MCAP chunks, installed with rosbags itself
    "lz4": "python3-rosbags-pip",
    "backports": "python3-rosbags-pip",  # backports.zstd (Python < 3.14)
    "compression": "python3-rosbags-pip",  # compression.zstd (Python >= 3.14)
    "mcap": "python3-mcap-pip",
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
    "yourdfpy": "python3-yourdfpy-pip",
    "harvesters": "python3-harvesters-pip",
    "genicam": "python3-genicam-pip",
    "xacro": "xacro",
}

#: packages that are ROS packages importable under their own name
ROS_PYTHON = re.compile(
    r"^(rclpy|launch|launch_ros|ament_index_python|builtin_interfaces|rosidl_runtime_py|"
    r"\w+_msgs|\w+_srvs|\w+_interfaces)$"
)

#: only the ROS-free packages: they may import none of these
ROS_ONLY = re.compile(r"^(rclpy|launch|launch_ros|rosidl\w*|builtin_interfaces|\w+_msgs|\w+_srvs)$")
ROS_FREE = ("xyt_core", "xyt_sim")


def packages() -> dict[str, Path]:
    return {p.parent.name: p.parent for p in sorted(SRC.glob("*/package.xml"))}


def declared(pkg_dir: Path, tags: tuple[str, ...]) -> set[str]:
    root = ET.parse(pkg_dir / "package.xml").getroot()
    return {el.text.strip() for tag in tags for el in root.iter(tag) if el.text}


def imports_of(path: Path) -> set[str]:
    """Top-level module names imported anywhere in a file (absolute imports only)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif (  # pytest.importorskip("module"): a dependency like any import
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "importorskip"
            and node.args
            and isinstance(node.args[0], ast.Constant)
        ):
            names.add(str(node.args[0].value).split(".")[0])
    return names


def named_packages(path: Path, workspace: set[str]) -> set[str]:
    """Workspace packages a file names as a string constant (executables by package)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    return {
        node.value
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant)
        and isinstance(node.value, str)
        and node.value in workspace
    }


def key_of(module: str, workspace: set[str]) -> str | None:
    if module in workspace:
        return module
    if module in sys.stdlib_module_names or module == "__future__":
        return None
    if module in PYTHON_KEYS:
        return PYTHON_KEYS[module]
    if ROS_PYTHON.match(module):
        return module
    return f"<unknown import {module}>"


def used_keys(pkg: str, pkg_dir: Path, workspace: set[str], *, tests: bool) -> set[str]:
    folder = pkg_dir / ("test" if tests else pkg)
    files = sorted(folder.rglob("*.py")) if folder.is_dir() else []
    if not tests:
        files += sorted((pkg_dir / "launch").glob("*.py"))
    keys: set[str] = set()
    own = {p.stem for p in files}
    for path in files:
        for module in imports_of(path):
            if module in own and tests:
                continue  # a test module importing a sibling helper (interface_suite)
            key = key_of(module, workspace)
            if key is not None:
                keys.add(key)
        keys |= named_packages(path, workspace)
    keys.discard(pkg)
    return keys


EXEC_TAGS = ("depend", "exec_depend")


@pytest.mark.parametrize("pkg", sorted(packages()))
def test_manifest_declares_exactly_what_the_code_uses(pkg):
    pkg_dir = packages()[pkg]
    if not (pkg_dir / "setup.py").exists():
        pytest.skip(f"{pkg} is not an ament_python package")
    workspace = set(packages())
    used = used_keys(pkg, pkg_dir, workspace, tests=False)
    have = declared(pkg_dir, EXEC_TAGS)
    assert not {k for k in used if k.startswith("<")}, f"{pkg}: imports no rosdep key covers"
    assert used - have == set(), f"{pkg}/package.xml does not declare {sorted(used - have)}"
    assert have - used == set(), f"{pkg}/package.xml declares unused {sorted(have - used)}"


@pytest.mark.parametrize("pkg", sorted(packages()))
def test_tests_use_only_declared_packages(pkg):
    pkg_dir = packages()[pkg]
    workspace = set(packages())
    used = used_keys(pkg, pkg_dir, workspace, tests=True)
    have = declared(pkg_dir, (*EXEC_TAGS, "test_depend"))
    assert not {k for k in used if k.startswith("<")}, f"{pkg} tests: imports no key covers"
    assert used - have == set(), f"{pkg}/package.xml lacks test_depend {sorted(used - have)}"


@pytest.mark.parametrize("pkg", sorted(packages()))
def test_dependencies_point_down(pkg):
    pkg_dir = packages()[pkg]
    assert pkg in LAYERS, f"{pkg} has no layer in LAYERS: place it"
    deps = declared(pkg_dir, (*EXEC_TAGS, "build_depend", "test_depend")) & set(LAYERS)
    upward = {d for d in deps if LAYERS[d] >= LAYERS[pkg]}
    assert not upward, f"{pkg} (layer {LAYERS[pkg]}) depends on {sorted(upward)} at or above it"


@pytest.mark.ros
@pytest.mark.parametrize("pkg", ROS_FREE)
def test_ros_free_packages_import_no_ros(pkg):
    pkg_dir = packages().get(pkg)
    if pkg_dir is None:
        pytest.skip(f"{pkg} not in this workspace")
    modules = sorted((pkg_dir / pkg).rglob("*.py"))
    for path in modules:
        bad = {m for m in imports_of(path) if ROS_ONLY.match(m)}
        assert not bad, f"{path.relative_to(SRC)} imports {sorted(bad)}"
    # and at run time: every module imports with rclpy and messages made unimportable
    names = [
        ".".join(p.relative_to(pkg_dir).with_suffix("").parts).removesuffix(".__init__")
        for p in modules
    ]
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        top = name.split('.')[0]\n"
        f"        if {ROS_ONLY.pattern!r} and __import__('re').match({ROS_ONLY.pattern!r}, top):\n"
        "            raise ImportError(f'ROS import {name} in a ROS-free package')\n"
        "sys.meta_path.insert(0, Block())\n"
        f"sys.path.insert(0, {str(pkg_dir)!r})\n"
        f"for m in {names!r}:\n"
        "    __import__(m)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
