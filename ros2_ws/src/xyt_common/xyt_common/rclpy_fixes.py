"""Workarounds for races in rclpy (Jazzy), in one place: every node, CLI and test uses these.

- `SafeActionClient`: an ActionClient that never loses a goal, result or cancel response.
- `SafeActionServer`: an ActionServer whose goal expiry cannot end the spin or drop a result.
  Both take the project's request queue (`serving.action_qos`) unless told otherwise.
- `spin`: `executor.spin()` that survives a subscription destroyed while spinning.
- `Spinner`: one node spun on a background thread that survives a failing callback.
- `take_over_clock`: a node's ROS clock set by the caller instead of by /clock.
- `SideNode`: high-rate subscriptions (and /clock) of a busy node on a light executor.
- `guard_lifecycle_transitions`: a lifecycle node that refuses an unavailable transition
  instead of ending its spin.

Each workaround names the upstream issue, the fix and the first rclpy that has it;
test/test_rclpy_canaries.py reproduces each bug without the workaround and fails
once the installed rclpy no longer has it. The installed wheel "ros-rclpy 7.1.6"
carries the 7.1.5 sources (its package.xml and egg-info say 7.1.5).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from rclpy.action import ActionClient, ActionServer
from rclpy.node import Node

from xyt_common.serving import action_qos


class SafeActionClient(ActionClient):
    """rclpy's ActionClient with its request bookkeeping serialised.

    In Jazzy's rclpy, `send_goal_async` sends the request *before* it registers the
    sequence number, so with a multi-threaded executor the response can be
    processed in between and is dropped ("Ignoring unexpected goal response"),
    leaving the future pending forever; the same holds for result and cancel
    requests. Sending and processing under one lock closes the gap.

    Upstream: ros2/rclpy#1123, fixed by ros2/rclpy#1308 (the same lock), in Jazzy as
    ros2/rclpy#1517 from rclpy 7.1.6. Canary: test_action_client_drops_a_goal_response_...
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        for key, qos in action_qos().items():  # the project's request queue (serving)
            kwargs.setdefault(key, qos)
        super().__init__(*args, **kwargs)
        self._xyt_lock = threading.RLock()

    def send_goal_async(self, *args: Any, **kwargs: Any) -> Any:
        with self._xyt_lock:
            return super().send_goal_async(*args, **kwargs)

    def _cancel_goal_async(self, goal_handle: Any) -> Any:
        with self._xyt_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle: Any) -> Any:
        with self._xyt_lock:
            return super()._get_result_async(goal_handle)

    async def execute(self, taken_data: Any) -> None:
        with self._xyt_lock:
            await super().execute(taken_data)


class SafeActionServer(ActionServer):
    """rclpy's ActionServer whose expiry of a goal waits for the goal's result to be set.

    rcl expires a goal that reached a terminal state once its result timeout passed, and
    Jazzy's server then drops the goal's result future on an executor task of its own.
    With a multi-threaded executor that task can run between the execute callback ending
    (the goal already terminal) and `_execute_goal` setting the result: the result is
    lost and the KeyError ends the node's spin. The timeout runs on the node's clock
    from the goal's acceptance stamp; under use_sim_time a goal accepted before the first
    /clock is stamped 0 and expires as it ends (the simulated clock is epoch-like): a
    calibration_node died so on a warm-up goal. Here an expired goal whose result is not
    set yet is forgotten only once it is (a result request meanwhile is answered), and
    the result timeout is an hour (RESULT_TIMEOUT_S) rather than 15 minutes. A goal
    stamped 0 (accepted before the node's clock ran) is kept RESULT_TIMEOUT_S of monotonic
    time after rcl expired it: forgotten as it ended, a result request that came a moment
    later (a warm-up goal refused at once, on a loaded machine) was answered
    STATUS_UNKNOWN with an empty result.

    Upstream: ros2/rclpy#1236 and #1667; fix proposed in ros2/rclpy#1668 (a lock over
    both registries), in no release. Canary: test_action_server_loses_the_result_...
    """

    RESULT_TIMEOUT_S = 3600

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("result_timeout", self.RESULT_TIMEOUT_S)
        for key, qos in action_qos().items():  # the project's request queue (serving)
            kwargs.setdefault(key, qos)
        #: goals stamped 0 that rcl expired: uuid -> monotonic time to forget them at
        self._xyt_unclocked: dict[bytes, float] = {}
        super().__init__(*args, **kwargs)

    async def _execute_expire_goals(self, expired_goals: Any) -> None:
        now = time.monotonic()
        for uuid, until in list(self._xyt_unclocked.items()):
            if now >= until:
                del self._xyt_unclocked[uuid]
                self._forget_when_done(uuid)
        for goal in expired_goals:
            uuid = bytes(goal.goal_id.uuid)
            if goal.stamp.sec == 0 and goal.stamp.nanosec == 0:
                self._xyt_unclocked[uuid] = now + self.RESULT_TIMEOUT_S
                continue
            self._forget_when_done(uuid)

    def _forget_when_done(self, uuid: bytes) -> None:
        """Forget a goal now if its result is set, else as soon as it is."""
        future = self._result_futures.get(uuid)
        if future is not None and not future.done():
            future.add_done_callback(lambda _f, u=uuid: self._forget_goal(u))
            return
        self._forget_goal(uuid)

    def _forget_goal(self, uuid: bytes) -> None:
        """Drop an expired goal's handle and result future (rclpy's expiry, tolerant)."""
        handle = self._goal_handles.pop(uuid, None)
        if handle is not None:
            handle.destroy()
        future = self._result_futures.pop(uuid, None)
        if future is not None:
            self.remove_future(future)


def keep_spinning(
    executor: Any,
    *,
    stop: threading.Event | None = None,
    on_error: Callable[[BaseException], None] | None = None,
) -> None:
    """Spin `executor` until its context ends, it is shut down, or `stop` is set.

        The one keep-spinning loop of the project (`spin`, `Spinner`, the test
        harness). It is `Executor.spin()`'s own loop (spin_once while the context is
        ok and the executor not shut down) that also survives rclpy's destroy race:
    `executor.spin()` that survives rclpy's destroy race.

        rclpy (Jazzy) raises InvalidHandle out of `spin()` when a subscription (or
        its event handler) is destroyed while another executor thread is building
        its wait set; the executor itself is intact, so spinning simply resumes.

        Upstream: ros2/rclpy#1284 (a waitable whose handle is invalid is still added to
        the wait set), fixed by ros2/rclpy#1590 in rolling; not in Jazzy as of rclpy
        7.1.9. (The take-side race, ros2/rclpy#1147, was fixed by #1150 in 5.1.0.)
        Canary: test_spin_once_raises_invalid_handle_...

        An exception from a callback ends the loop (as `spin()` does) unless
        `on_error` is given: it is then reported there and spinning goes on.
    """
    import rclpy
    from rclpy.exceptions import InvalidHandle
    from rclpy.executors import ExternalShutdownException, ShutdownException

    def running() -> bool:
        return (
            not (stop is not None and stop.is_set())
            and rclpy.ok(context=executor.context)
            and not getattr(executor, "_is_shutdown", False)
        )

    while running():
        try:
            executor.spin_once(timeout_sec=0.1)
        except InvalidHandle:
            continue
        except (ExternalShutdownException, ShutdownException):
            return
        except Exception as exc:
            if not running():
                return
            if on_error is None:
                raise
            on_error(exc)


def spin(executor: Any) -> None:
    """`executor.spin()` that survives rclpy's destroy race (`keep_spinning`)."""
    keep_spinning(executor)


class Spinner:
    """Spin one node in a background thread with a single-threaded executor.

    One thread waits, takes and executes, so responses and their bookkeeping never
    race (the goal sends from other threads are serialised by SafeActionClient).
    An exception in a callback is reported and spinning goes on, instead of
    silently ending the executor (rclpy's design: `spin_once` re-raises it); rclpy's
    destroy race (see `spin`, ros2/rclpy#1284) is not reported.
    """

    def __init__(self, node: Any, context: Any = None) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self.node = node
        self.executor = SingleThreadedExecutor(context=context or node.context)
        self.executor.add_node(node)
        self._stop = threading.Event()
        name = f"{node.get_name()}-spin"
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        def report(exc: BaseException) -> None:
            print(f"{self.node.get_name()}: callback failed: {exc!r}", file=sys.stderr)

        keep_spinning(self.executor, stop=self._stop, on_error=report)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)


def take_over_clock(node: Node) -> None:
    """Make `node`'s ROS clock the caller's to set (`node.get_clock().set_ros_time_override`).

    Turns use_sim_time off (rclpy's TimeSource would otherwise subscribe the node
    to /clock) and makes the clock report the override, as TimeSource does for a
    node with use_sim_time. Call before the node registers a set-parameters
    callback that would refuse turning use_sim_time off.

    Not a bug workaround: rclpy has no public API for a ROS time override without
    use_sim_time; this uses the private `Clock._set_ros_time_is_active`, as TimeSource
    does (its disappearance would fail loudly, with AttributeError).
    """
    from rclpy.parameter import Parameter

    if node.get_parameter("use_sim_time").value:
        done = node.set_parameters([Parameter("use_sim_time", value=False)])[0]
        if not done.successful:
            raise RuntimeError(f"cannot take over the clock of {node.get_name()}: {done.reason}")
    node.get_clock()._set_ros_time_is_active(True)  # noqa: SLF001 - as TimeSource does


def guard_lifecycle_transitions(node: Any) -> None:
    """Make a `LifecycleNode` answer an unavailable transition with success=false.

    rclpy (Jazzy 7.1) raises RCLError out of the executor when a ChangeState request
    names a transition the current state does not have (`activate` while unconfigured,
    say): the node's spin ends and the node dies on a client's mistake. The guarded
    service checks the request against the current state's transitions first, logs
    what was refused and why, and answers success=false.

    Upstream: ros2/rclpy#1209, fixed by ros2/rclpy#1319 in rolling (released with
    Kilted, rclpy 9.x); not backported: unfixed as of Jazzy's rclpy 7.1.9.
    Canary: test_lifecycle_change_state_with_an_unavailable_transition_raises.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    service = node._service_change_state
    original = service.callback

    def change_state(request: Any, response: Any) -> Any:
        machine = node._state_machine
        state = machine.current_state[1]
        available = [(t[0], t[1]) for t in machine.available_transitions]
        tid, label = request.transition.id, request.transition.label
        wanted = label or str(tid)
        if not any((label == name) if label else (tid == i) for i, name in available):
            names = ", ".join(sorted({name for _, name in available})) or "none"
            node.get_logger().warning(
                f"lifecycle transition '{wanted}' refused: the '{state}' state has only {names}"
            )
            response.success = False
            return response
        try:
            return original(request, response)
        except _rclpy.RCLError as exc:
            node.get_logger().error(f"lifecycle transition '{wanted}' failed: {exc}")
            response.success = False
            return response

    service.callback = change_state


class SideNode:
    """A small second node of a process, spun by a single-threaded executor of its own.

    Jazzy's MultiThreadedExecutor rebuilds the wait set of every entity of its
    nodes (a calibration node has well over a hundred: action servers, services,
    parameter services) two or three times per callback. A 200 Hz /clock or a
    50 Hz joint state subscription then takes most of the process's GIL and the
    node's action and service answers come tens of milliseconds late. Their
    callbacks only store a value, so they belong on a node of a few entities
    spun apart: this one.

    With `follow_clock()` the side node subscribes to /clock and drives the ROS
    clocks of `main` and of itself, as rclpy's TimeSource does for a node with
    use_sim_time (which `main` must then not have: `follow_clock` turns it off).
    Callbacks run on the side node's thread; they must be thread-safe.

    Upstream: ros2/rclpy#1452 (a task queued in the thread pool but not yet started
    is yielded again, so the executor rebuilds its wait set instead of waiting; see
    also ros2/rclpy#1223), fixed by ros2/rclpy#1547 in rolling (after 10.0.4); not in
    Jazzy as of rclpy 7.1.9. No canary: a cost, not a wrong result (no timed tests);
    docs/development.md ("CPU and latency in rclpy") gives the measured effect.
    """

    def __init__(self, main: Node, suffix: str = "_io") -> None:
        self.main = main
        self.node = Node(
            main.get_name() + suffix,
            namespace=main.get_namespace(),
            context=main.context,
            start_parameter_services=False,
        )
        self._time_source: Any = None
        self._spinner: Spinner | None = None

    def follow_clock(self) -> bool:
        """Run both nodes' clocks on /clock if `main` has use_sim_time; True if so.

        Call before `main` registers a set-parameters callback that would refuse
        turning its use_sim_time off.
        """
        from rclpy.time_source import TimeSource

        if not self.main.get_parameter("use_sim_time").value:
            return False
        # the side node too: a global `-p use_sim_time:=true` reaches it, and its own
        # TimeSource would subscribe to /clock a second time
        for node in (self.main, self.node):
            take_over_clock(node)
        source = TimeSource()
        source.attach_node(self.node)
        source.attach_clock(self.main.get_clock())
        source.attach_clock(self.node.get_clock())
        source.ros_time_is_active = True  # subscribes the side node to /clock
        self._time_source = source
        return True

    def start(self) -> SideNode:
        """Start spinning on the side node's thread."""
        self._spinner = Spinner(self.node)
        return self

    def stop(self) -> None:
        """Stop spinning and destroy the side node."""
        if self._spinner is not None:
            self._spinner.stop()
        if self._time_source is not None:
            self._time_source.detach_node()
        self.node.destroy_node()
