"""The `ros` marker's guard (xyt_testing.pytest_plugin): a test without the marker that
starts a process or brings up rclpy fails, naming what it started, so `-m "not ros"` is a
run without processes and ROS. Each case runs an inner pytest session in this process
(pytester), where the same guard watches the inner tests."""

from __future__ import annotations

import pytest

pytest_plugins = ["pytester"]

#: the inner session loads the plugin the way the repository's conftest.py does
CONFTEST = """
def pytest_configure(config):
    if not config.pluginmanager.has_plugin("xyt_testing"):
        config.pluginmanager.import_plugin("xyt_testing.pytest_plugin")
"""

UNMARKED = """
import os, subprocess, sys
import pytest

def test_starts_python():
    subprocess.run([sys.executable, "-c", "pass"], check=True)

def test_hides_it():
    try:
        os.system("true")
    except Exception:
        pass

@pytest.fixture(scope="module")
def graph():
    return subprocess.Popen(["true"])

def test_uses_a_fixture_that_starts_one(graph):
    pass

def test_wants_ros(ros):
    pass

def test_wants_sim_time(ros_sim_time):
    pass

def test_plain():
    assert sum([1, 2]) == 3

@pytest.mark.ros
def test_marked():
    subprocess.run(["true"])
"""


def _run(pytester: pytest.Pytester, source: str, *args: str) -> pytest.RunResult:
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile(source)
    # hypothesis's plugin would import all of hypothesis for its summary (seconds)
    return pytester.runpytest_inprocess(
        "-p", "no:cacheprovider", "-p", "no:hypothesispytest", "-rfE", *args
    )


def test_unmarked_tests_that_start_processes_or_ask_for_ros_fail_naming_it(pytester):
    """Under -m "not ros": the marked test is deselected, the plain one passes, each
    other fails (call) or errors (set-up) with what it started and the marker."""
    result = _run(pytester, UNMARKED, "-m", "not ros")
    result.assert_outcomes(passed=1, failed=2, errors=3, deselected=1)
    result.stdout.fnmatch_lines_random(
        [
            "*::test_starts_python starts a process (*python* -c pass) without the `ros` "
            "marker: mark it @pytest.mark.ros*",
            # the refusal's exception swallowed by the test: failed all the same
            "*::test_hides_it starts a process (true) without the `ros` marker*",
            "*::test_uses_a_fixture_that_starts_one starts a process (true)*",
            "*fixture `ros` brings up rclpy: mark *::test_wants_ros @pytest.mark.ros*",
            "*fixture `ros_sim_time` brings up rclpy*",
        ]
    )


@pytest.mark.ros
def test_an_unmarked_test_cannot_bring_up_rclpy(pytester):
    pytest.importorskip("rclpy", reason="needs the ROS wheels (scripts/setup.sh)")
    import rclpy.context  # noqa: F401 - loaded, so the guard wraps Context.init

    result = _run(
        pytester,
        """
        import rclpy
        from rclpy.context import Context

        def test_inits_rclpy():
            context = Context()
            try:
                rclpy.init(context=context)
            finally:
                if context.ok():
                    rclpy.shutdown(context=context)
        """,
    )
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*::test_inits_rclpy initialises rclpy*"])


@pytest.mark.ros
def test_a_marked_test_may_start_processes(pytester):
    result = _run(
        pytester,
        """
        import subprocess, pytest

        pytestmark = pytest.mark.ros

        @pytest.fixture(scope="module")
        def child():
            proc = subprocess.Popen(["sleep", "30"])
            yield proc
            proc.kill()
            proc.wait()

        def test_one(child):
            assert child.poll() is None
            assert subprocess.run(["true"]).returncode == 0
        """,
    )
    result.assert_outcomes(passed=1)


def test_a_marked_test_inside_an_unmarked_one_is_still_refused(pytester):
    """Nested sessions stack: the outer, unmarked test is the one starting the process."""
    result = _run(
        pytester,
        """
        import subprocess, pytest

        @pytest.mark.ros
        def test_marked_inside():
            subprocess.run(["true"])
        """,
    )
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(
        ["*::test_a_marked_test_inside_an_unmarked_one_is_still_refused starts a process*"]
    )
