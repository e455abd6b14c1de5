"""pytest plugin of xyt's tests: one ROS domain per test process, the `ros` fixtures, and
the `ros` marker's guard.

Registered through the `pytest11` entry point of this package, so the tests of
every package run from an install (`colcon test`, or pytest on a package's
`test/` folder with the workspace sourced) exactly as from this repository.
Importing it needs no ROS; the fixtures import rclpy when used.

The `ros` marker: a test that starts a process (a node, an executable of the
workspace, `SimGraph`, any subprocess) or brings up rclpy in this process carries it,
so `pytest -m "not ros"` is a run in this process alone, without ROS. The guard
(`ProcessGuard`) enforces it where every such start passes: an unmarked test that starts
a process (Python's audit events of `subprocess`, `os.fork`, `os.exec*`, `os.spawn*`,
`os.system`, `os.posix_spawn`), initialises an rclpy context, imports rclpy, or asks for
the `ros` fixtures fails, naming what it started and the marker it lacks; also when the
test swallowed the guard's exception.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from typing import Any

import pytest
from xyt_common.ros_domain import claim_domain_id

ROS_MARKER = "ros"

#: audit events that start a process
PROCESS_EVENTS = frozenset(
    {
        "subprocess.Popen",
        "os.system",
        "os.exec",
        "os.fork",
        "os.forkpty",
        "os.posix_spawn",
        "os.spawn",
        "os.startfile",
    }
)

#: programs a library starts for itself, not for the test; each with the reason
ALLOWED_PROGRAMS = {
    # matplotlib lists the system's fonts once, to build its font cache (first use only)
    "fc-list": "matplotlib's font cache",
}


#: library modules that start a process of their own when imported; each with the reason
ALLOWED_CALLERS = {
    # harvesters' versioneer asks git for its version when the wheel sits inside a checkout
    "harvesters/_version.py": "harvesters' version look-up",
}


def _started_by_allowed_caller(depth: int = 40) -> bool:
    """Whether a module of `ALLOWED_CALLERS` is on the stack of this process start."""
    frame = sys._getframe(2)
    for _ in range(depth):
        if frame is None:
            return False
        name = frame.f_code.co_filename.replace("\\", "/")
        if any(name.endswith(caller) for caller in ALLOWED_CALLERS):
            return True
        frame = frame.f_back
    return False


class UnmarkedProcessError(RuntimeError):
    """A test without the `ros` marker started a process or brought up ROS."""


class ProcessGuard:
    """Refuses process starts and rclpy in tests without the `ros` marker.

    One per interpreter (an audit hook cannot be removed): `watching(item)` brackets a
    test's set-up, call and teardown; nested sessions (pytester) stack, and a start is
    refused while any test on the stack lacks the marker.
    """

    _installed: ProcessGuard | None = None

    def __init__(self) -> None:
        self._stack: list[str] = []  # test ids; "" for a marked test
        self._lock = threading.Lock()
        self.violations: list[str] = []
        self._patched_context = False

    @classmethod
    def install(cls) -> ProcessGuard:
        """The interpreter's guard, its audit hook added once."""
        if cls._installed is None:
            cls._installed = cls()
            sys.addaudithook(cls._installed._audit)
        return cls._installed

    def _unmarked(self) -> str:
        """The id of an unmarked test being watched, or ""."""
        return next((test for test in reversed(self._stack) if test), "")

    def _audit(self, event: str, args: tuple[Any, ...]) -> None:
        if not self._stack:  # cheap: most events come outside the watched phases
            return
        if event in PROCESS_EVENTS:
            what = _describe(event, args)
            if what.split()[0].rsplit("/", 1)[-1] in ALLOWED_PROGRAMS:
                return
            if _started_by_allowed_caller():
                return
            self._refuse(f"starts a process ({what})")
        elif (
            event == "import"
            and not self._patched_context
            and (str(args[0]) + ".").startswith("rclpy.")
        ):
            self._refuse(f"imports rclpy ({args[0]})")

    def _refuse(self, what: str) -> None:
        test = self._unmarked()
        if not test:
            return
        message = (
            f"{test} {what} without the `{ROS_MARKER}` marker: mark it "
            f"@pytest.mark.{ROS_MARKER} (or the module: pytestmark = pytest.mark.{ROS_MARKER}) "
            f'so that `pytest -m "not {ROS_MARKER}"` stays a run without processes and ROS'
        )
        with self._lock:
            self.violations.append(message)
        raise UnmarkedProcessError(message)

    def _patch_rclpy(self) -> None:
        """Wrap rclpy's Context.init (every rclpy.init goes through it) once rclpy is loaded."""
        if self._patched_context or "rclpy.context" not in sys.modules:
            return
        context_class = sys.modules["rclpy.context"].Context
        original = context_class.init
        guard = self

        def init(context: Any, *args: Any, **kwargs: Any) -> Any:
            guard._refuse("initialises rclpy (a DDS participant)")
            return original(context, *args, **kwargs)

        context_class.init = init
        self._patched_context = True

    class _Watch:
        def __init__(self, guard: ProcessGuard, item: pytest.Item) -> None:
            self.guard = guard
            marked = item.get_closest_marker(ROS_MARKER) is not None
            self.entry = "" if marked else item.nodeid

        def __enter__(self) -> None:
            self.guard._patch_rclpy()
            self.guard._stack.append(self.entry)

        def __exit__(self, *exc: object) -> None:
            self.guard._stack.pop()
            self.guard._patch_rclpy()

    def watching(self, item: pytest.Item) -> ProcessGuard._Watch:
        return self._Watch(self, item)

    def check(self, since: int) -> None:
        """Fail the test if it started something, even if it swallowed the exception."""
        found = self.violations[since:]
        if found:
            del self.violations[since:]
            pytest.fail(found[0], pytrace=False)


def _describe(event: str, args: tuple[Any, ...]) -> str:
    """The program an audit event starts, as text."""
    args = tuple(a.decode(errors="replace") if isinstance(a, bytes) else a for a in args)
    try:
        if event == "subprocess.Popen":
            executable, argv = args[0], args[1]
            if isinstance(argv, (str, bytes)):
                return str(argv)
            words = [str(a) for a in (argv or [executable])]
            return " ".join(words)[:200]
        if event == "os.system":
            return str(args[0])[:200]
        if event in ("os.exec", "os.posix_spawn"):
            return " ".join(str(a) for a in (args[1] or [args[0]]))[:200]
        if event == "os.spawn":
            return " ".join(str(a) for a in (args[2] or [args[1]]))[:200]
    except (IndexError, TypeError):
        pass
    return event


_GUARD: ProcessGuard | None = None


def pytest_configure(config: pytest.Config) -> None:
    """Claim a private ROS domain before any test imports rclpy (children inherit it);
    install the `ros` marker's guard."""
    global _GUARD
    config.addinivalue_line(
        "markers",
        f"{ROS_MARKER}: starts a process or ROS (nodes, executables, tools, rclpy); "
        f'`-m "not {ROS_MARKER}"` runs the tests that need neither',
    )
    if os.environ.get("PYTEST_XDIST_WORKER"):
        # a pytest-xdist worker inherits its controller's claim: each worker claims a
        # domain of its own, so that two workers' graphs never answer each other's goals
        os.environ.pop("XYT_DOMAIN_CLAIMED_BY", None)
        os.environ.pop("ROS_DOMAIN_ID", None)
    claim_domain_id()
    _GUARD = ProcessGuard.install()


def _phase(item: pytest.Item) -> Iterator[None]:
    assert _GUARD is not None
    with _GUARD.watching(item):
        since = len(_GUARD.violations)
        try:
            outcome = yield
        except BaseException:
            del _GUARD.violations[since:]  # the phase fails already (maybe with the refusal)
            raise
    _GUARD.check(since)
    return outcome


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item: pytest.Item) -> Iterator[None]:
    return (yield from _phase(item))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Iterator[None]:
    return (yield from _phase(item))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    del nextitem
    return (yield from _phase(item))


def _require_marker(request: pytest.FixtureRequest, fixture: str) -> None:
    if request.node.get_closest_marker(ROS_MARKER) is None:
        raise UnmarkedProcessError(
            f"fixture `{fixture}` brings up rclpy: mark {request.node.nodeid} "
            f"@pytest.mark.{ROS_MARKER}"
        )


@pytest.fixture
def ros(request: pytest.FixtureRequest) -> Iterator[Any]:
    """An in-process rclpy node spinning in a background thread (see xyt_testing.ros)."""
    _require_marker(request, "ros")
    from xyt_testing.ros import RosHarness

    harness = RosHarness()
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture
def ros_sim_time(request: pytest.FixtureRequest) -> Iterator[Any]:
    """Like `ros`, but the test node uses the simulated clock (/clock)."""
    _require_marker(request, "ros_sim_time")
    from xyt_testing.ros import RosHarness

    harness = RosHarness(use_sim_time=True)
    try:
        yield harness
    finally:
        harness.close()
