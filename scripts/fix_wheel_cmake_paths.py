"""Point the ROS 2 wheels' exported CMake files at this interpreter.

The PyPI wheels were built on a manylinux machine and their `share/**/*.cmake`
files name that machine's Python include directory and numpy include
directory (``/opt/python/cpXY-cpXY/...``). `colcon build` of an interface
package needs them to name this interpreter's instead. Idempotent.
"""

from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

import numpy

BUILD_MACHINE_PYTHON = re.compile(r"/opt/python/cp3\d+-cp3\d+/include/python3\.\d+")
BUILD_MACHINE_NUMPY = re.compile(
    r"/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/(?:_?core)/include"
)


def main(argv: list[str]) -> int:
    """Rewrite the paths under ``<venv>/share``; print how many files changed."""
    venv = Path(argv[1]) if len(argv) > 1 else Path(sys.prefix)
    include = sysconfig.get_paths()["include"]
    numpy_include = numpy.get_include()
    changed = 0
    for path in (venv / "share").rglob("*.cmake"):
        text = path.read_text(encoding="utf-8", errors="surrogateescape")
        new = BUILD_MACHINE_NUMPY.sub(numpy_include, BUILD_MACHINE_PYTHON.sub(include, text))
        if new != text:
            path.write_text(new, encoding="utf-8", errors="surrogateescape")
            changed += 1
    print(f"rewrote {changed} CMake files: python include {include}, numpy include {numpy_include}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
