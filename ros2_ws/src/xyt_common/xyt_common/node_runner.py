"""How every xyt node starts and stops (the `main()` of `ros2 run <package> <node>`).

One home for what each executable otherwise repeats: `--help` answered
without a ROS graph, a node whose constructor refuses bad parameters ending
start-up with exit code 2 and a one-line reason, a multi-threaded executor, and a
clean shutdown on Ctrl-C or an external shutdown, and (opt-in, ``XYT_EXIT_WITH_PARENT``)
on the death of the process that started it: a graph whose starter was killed
(SIGTERM or SIGKILL of `self_calib --sim`, a benchmark or a test run) ends instead of
burning the cores for nobody.

Nodes whose callbacks never block (a timer and a subscription or two) spin on a
single-threaded executor: in Jazzy's rclpy the multi-threaded executor costs
about ten times the CPU per callback, and with /clock at 200 Hz that overhead
alone took 40 % of a core in sim_camera (measured; see docs/development.md).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

#: exit code of a node that refused its parameters
EXIT_BAD_PARAMETERS = 2
#: environment variable: the PID whose death ends the node (set by whoever starts a graph)
PARENT_ENV = "XYT_EXIT_WITH_PARENT"
#: how often [s] the node looks for its starter
PARENT_POLL_S = 1.0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by another user
        return True
    return True


def watch_parent(
    on_orphaned: Callable[[], None], environ: Mapping[str, str] | None = None
) -> threading.Thread | None:
    """Call `on_orphaned` once the process named by ``XYT_EXIT_WITH_PARENT`` is gone.

    Gone: the PID no longer exists, or it was our parent and we were re-parented (a
    dead, unreaped parent still answers kill 0). A daemon thread polls every
    PARENT_POLL_S (the death of a non-parent has no event to wait on). Without the
    variable (a node started by hand or by launch) nothing is watched: None. A value
    that is not a positive integer is ignored with a warning on stderr.
    """
    raw = (os.environ if environ is None else environ).get(PARENT_ENV, "")
    if not raw:
        return None
    try:
        pid = int(raw)
        if pid <= 0:
            raise ValueError
    except ValueError:
        print(f"ignoring {PARENT_ENV}={raw!r}: not a process id", file=sys.stderr)
        return None
    was_parent = os.getppid() == pid
    stop = threading.Event()

    def loop() -> None:
        while True:
            if not _alive(pid) or (was_parent and os.getppid() != pid):
                on_orphaned()
                return
            if stop.wait(PARENT_POLL_S):
                return

    thread = threading.Thread(target=loop, name="watch-parent", daemon=True)
    thread.start()
    return thread


def _interrupt_self() -> None:
    """Ctrl-C to ourselves: the clean shutdown path (on_exit, stages stopped)."""
    print(f"{PARENT_ENV}: the process that started this node is gone; shutting down",
          file=sys.stderr)  # fmt: skip
    os.kill(os.getpid(), signal.SIGINT)


def parameter_help(parameters: Mapping[str, tuple[Any, ...]]) -> str:
    """A `--help` paragraph listing `name [default]: description` for each ROS parameter.

    `parameters` maps a name to (default, description, ...).
    """
    return "Parameters (--ros-args -p name:=value, or --params-file FILE): " + "; ".join(
        f"{name} [{spec[0]!r}]: {spec[1]}" for name, spec in parameters.items()
    )


def run_node(
    prog: str,
    description: str,
    make_node: Callable[[], Any],
    argv: Sequence[str] | None = None,
    *,
    threads: int = 2,
    single_threaded: bool = False,
    on_exit: Callable[[Any], None] | None = None,
    on_stop: Callable[[Any, str], None] | None = None,
) -> int:
    """Parse `--help`, build the node, spin it until Ctrl-C; return the exit code.

    `make_node` raising any exception (bad parameters, a port that cannot be
    opened, a resource another node holds) ends start-up with its message and exit
    code 2, never a traceback. `on_exit(node)` runs before the node is destroyed (stop
    stages, close files). `single_threaded` spins a SingleThreadedExecutor (callbacks
    that never block), else a MultiThreadedExecutor of `threads` threads.

    `on_stop(node, signal_name)`: on SIGINT or SIGTERM, called while the node still spins
    (its goals can still end and send their results; rclpy's own handlers, which shut
    the context down at once, are not installed): a node ends what runs, within its own
    bound. A second signal cuts it short.
    """
    import rclpy
    from rclpy.executors import (
        ExternalShutdownException,
        MultiThreadedExecutor,
        SingleThreadedExecutor,
    )
    from rclpy.signals import SignalHandlerOptions

    from xyt_common.rclpy_fixes import spin

    args = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.parse_args(rclpy.utilities.remove_ros_args(args)[1:])
    if on_stop is not None:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        return _run_stoppable(prog, make_node, threads, on_exit, on_stop)
    rclpy.init(args=args)
    try:
        node = make_node()
    except KeyboardInterrupt:  # Ctrl-C during start-up: nothing runs yet, a clean end
        rclpy.try_shutdown()
        return 0
    except Exception as exc:  # noqa: BLE001 - a refused start-up ends with its reason
        print(f"{prog}: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_BAD_PARAMETERS
    executor = None
    # from here on a Ctrl-C anywhere (a node logs "ready" before the spin starts, and
    # a test or a user may stop it at once) takes the clean path: on_exit, shutdown
    try:
        executor = (
            SingleThreadedExecutor()
            if single_threaded
            else MultiThreadedExecutor(num_threads=threads)
        )
        executor.add_node(node)
        watch_parent(_interrupt_self)
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            if on_exit is not None:
                on_exit(node)
        finally:
            if executor is not None:
                executor.shutdown(timeout_sec=2.0)
            node.destroy_node()
            rclpy.try_shutdown()
    return 0


def _run_stoppable(
    prog: str,
    make_node: Callable[[], Any],
    threads: int,
    on_exit: Callable[[Any], None] | None,
    on_stop: Callable[[Any, str], None],
) -> int:
    """`run_node` with `on_stop`: the executor spins on a thread, the main thread waits for
    SIGINT / SIGTERM (or the spin's end), then `on_stop`, then the usual clean-up."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor

    from xyt_common.rclpy_fixes import spin

    stop, received = threading.Event(), []

    def on_signal(signum: int, _frame: Any) -> None:
        if stop.is_set():  # a second signal: no more waiting
            raise KeyboardInterrupt
        received.append(signal.Signals(signum).name)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    try:
        node = make_node()
    except Exception as exc:  # noqa: BLE001 - a refused start-up ends with its reason
        print(f"{prog}: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_BAD_PARAMETERS
    executor = MultiThreadedExecutor(num_threads=threads)
    executor.add_node(node)
    spinner = threading.Thread(target=spin, args=(executor,), name="spin", daemon=True)
    spinner.start()
    watch_parent(_interrupt_self)
    try:
        while not stop.wait(0.5) and spinner.is_alive():
            pass
        if received and spinner.is_alive():
            on_stop(node, received[0])
    except KeyboardInterrupt:
        pass
    except Exception as exc:  # noqa: BLE001 - the clean-up below still runs
        print(f"{prog}: stopping failed: {exc!r}", file=sys.stderr)
    finally:
        try:
            if on_exit is not None:
                on_exit(node)
        finally:
            executor.shutdown(timeout_sec=2.0)
            node.destroy_node()
            rclpy.try_shutdown()
    return 0
