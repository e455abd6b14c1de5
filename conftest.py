"""Repository-wide pytest set-up: the source tree as a fallback, xyt_testing's plugin.

With the workspace built and sourced (`./run test`), the packages and the
`xyt_testing` pytest plugin (entry point `pytest11`) come from the install.
Without it, the ROS-free modules still import from the source tree (last on
the path: an installed workspace wins) and the plugin is loaded from there.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent
sys.path += [
    str(p) for p in sorted((ROOT / "ros2_ws" / "src").glob("xyt_*")) if (p / p.name).is_dir()
]


def pytest_configure(config: pytest.Config) -> None:
    """Load xyt_testing's plugin when the workspace is not installed to register it."""
    if not config.pluginmanager.has_plugin("xyt_testing"):
        config.pluginmanager.import_plugin("xyt_testing.pytest_plugin")


#: modules that start first: the benchmarks' short modes are the suite's longest module
#: (its runner starts them all at its first test); run in parallel (pytest-xdist,
#: `--dist loadfile`) it then shares the cores with the many short modules, not the tail
FIRST = ("tests/test_benchmarks.py",)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Put the FIRST modules' tests at the front of the run, in their own order."""

    def first(item: pytest.Item) -> bool:
        return item.nodeid.split("::", 1)[0] in FIRST

    items[:] = [i for i in items if first(i)] + [i for i in items if not first(i)]
