"""The motion contract (xyt_driver.motion) on both backends, without ROS.

Every test runs twice: on the simulated stage (a fast simulated clock) and on the
real controller clients against the byte-level emulators on pseudo-terminals
(faults injected into the emulators). Truth: the simulated model's own state
and settle time; the emulators' own positions and motion flags.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import pytest
from xyt_driver.controller_backend import ControllerStageBackend
from xyt_driver.driver_config import DriverConfig
from xyt_driver.motion import (
    CODE_NOT_REFERENCED,
    CODE_OUT_OF_LIMITS,
    CODE_STOPPED,
    MotionController,
    MoveFeedback,
    Outcome,
    SimClock,
    StageBackend,
    Status,
)
from xyt_driver.sim_backend import SimulatedStageBackend
from xyt_driver.sim_model import SimulatedStage, StageNoise
from xyt_driver.stage import Stage
from xyt_testing.wait import wait_for

from conftest import fresh_link_dir

SIM_SCALE = 4.0  # simulated seconds per wall second
LINEAR, ROTARY = 1.5e-3, 1.0  # [m/s], [rad/s] on both backends
LONG = (4e-3, 3e-3, 1.5)  # a move of >= 2.5 s of wall time on either backend
SHORT = (2e-4, -1e-4, 0.1)


@dataclass
class Rig:
    """A backend, its controller, and the backend's truth and fault injection."""

    kind: str
    backend: StageBackend
    controller: MotionController
    moving: Callable[[], bool]  # truth: does any stage move?
    travel_time: Callable[[tuple, tuple], float]  # truth: [s, clock] start → target, no settle
    stick_theta: Callable[[bool], None]
    fail_next_move: Callable[[], str]  # arm a refused move; the words its abort carries
    fault_mid_move: Callable[[], str]  # inject a fault now; the words the abort carries
    pool: ThreadPoolExecutor = field(default_factory=lambda: ThreadPoolExecutor(2))

    def position(self) -> tuple[float, ...]:
        return self.backend.read().positions

    def tolerance(self) -> tuple[float, ...]:
        return tuple(j.tolerance for j in self.backend.joints())

    def start(self, targets, timeout: float = 0.0, feedback=None, token=None) -> Future:
        return self.pool.submit(
            self.controller.move, targets, timeout, token=token, feedback=feedback
        )

    def wait_motion(self, start: tuple[float, ...]) -> None:
        tol = self.tolerance()
        wait_for(
            lambda: any(
                p is not None and abs(p - s) > 100 * t
                for p, s, t in zip(self.position(), start, tol, strict=True)
            ),
            what="motion",
        )


def _sim_rig() -> Rig:
    stage = SimulatedStage(
        velocity_m_s=LINEAR,
        velocity_rad_s=ROTARY,
        settle_s=0.05,
        noise=StageNoise(0.0, 0.0, 7e-9, math.radians(1e-6), 0.0),
    )
    backend = SimulatedStageBackend(stage, SimClock.running(SIM_SCALE, start=1000.0))

    def travel(start, target):
        velocities = (LINEAR, LINEAR, ROTARY)
        return max(abs(t - s) / v for s, t, v in zip(start, target, velocities, strict=True))

    def fail_next_move() -> str:
        backend.fail_next_move(1024)
        return "fault injection"

    def fault_mid_move() -> str:
        backend.inject_fault("stage_y_joint: simulated controller dropped out", 3)
        return "dropped out"

    return Rig(
        "sim",
        backend,
        MotionController(backend),
        moving=lambda: stage.moving(backend.clock.now()),
        travel_time=travel,
        stick_theta=lambda on: stage.set_stuck("theta", on),
        fail_next_move=fail_next_move,
        fault_mid_move=fault_mid_move,
    )


def _controller_rig(bench) -> Rig:
    config = DriverConfig.from_parameters(
        {
            "x_port": bench.path("pi_x"),
            "y_port": bench.path("pi_y"),
            "theta_port": bench.path("mcs"),
            "x_velocity": LINEAR,
            "y_velocity": LINEAR,
            "theta_velocity": ROTARY,
            "command_timeout": 1.0,  # generous: the emulator threads share a loaded machine
            "reconnect_period": 0.2,
            "move_timeout_margin": 1.0,
        }
    )
    stage = Stage(config)
    stage.connect_due()
    assert all(p.connected for p in stage.ports)
    stage.start_reference([True] * 3)
    wait_for(lambda: all(stage.poll_referenced([True] * 3)), what="the reference moves")
    backend = ControllerStageBackend(stage)

    def moving() -> bool:
        bench.pi_x.update(), bench.pi_y.update(), bench.mcs.update()
        return bench.pi_x.moving or bench.pi_y.moving or bench.mcs.channels[0].motion is not None

    def fail_next_move() -> str:
        bench.inject("pi_x", "error", code=1024)  # refuses the next set command: the MOV
        return "motion error"

    def fault_mid_move() -> str:
        bench.inject("pi_y", "no_reply")
        return "no reply"

    return Rig(
        "controllers",
        backend,
        MotionController(backend),
        moving=moving,
        travel_time=stage.travel_time,
        stick_theta=lambda on: bench.inject("mcs", "stuck", count=-1) if on else bench.clear("mcs"),
        fail_next_move=fail_next_move,
        fault_mid_move=fault_mid_move,
    )


@pytest.fixture(params=["sim", "controllers"])
def rig(request):
    if request.param == "sim":
        rig = _sim_rig()
        yield rig
        rig.pool.shutdown(wait=True, cancel_futures=True)
        return
    from xyt_driver.emulators.bench import ControllerBench

    with ControllerBench(fresh_link_dir()) as bench:
        rig = _controller_rig(bench)
        try:
            yield rig
        finally:
            rig.controller.stop()
            rig.pool.shutdown(wait=True, cancel_futures=True)
            rig.backend.stage.close()


def _offset(start, delta) -> tuple[float, ...]:
    """`start` moved by `delta` towards (or through) zero."""
    return tuple(s - d if s > 0 else s + d for s, d in zip(start, delta, strict=True))


def _result(future: Future) -> Outcome:
    return future.result(timeout=60)


def _assert_still(rig: Rig) -> None:
    """No stage moves (the backend's truth), and a fresh reading agrees with the last."""
    assert not rig.moving()
    before = rig.position()
    again = rig.backend.read(since=rig.backend.clock.now()).positions
    assert again == pytest.approx(before, abs=max(rig.tolerance()))


# -- the contract -------------------------------------------------------------------------


def test_move_reaches_its_target_and_reports_when_it_settled(rig):
    start = rig.position()
    target = _offset(start, (1e-3, -1e-3, 0.5))  # 0.67 s of travel: several feedbacks
    feedback: list[MoveFeedback] = []
    out = _result(rig.start(target, feedback=feedback.append))
    returned = rig.backend.clock.now()
    assert out.status is Status.SUCCEEDED and out.message == "on target", out.message
    assert out.error_code == 0 and not out.refused
    assert out.joints == pytest.approx(target, abs=max(rig.tolerance()))
    assert rig.position() == pytest.approx(target, abs=max(rig.tolerance()))
    # settled no earlier than the travel allows, no later than the goal ended
    travel = rig.travel_time(start, target)
    # the controllers' first commands leave a little before started_at (the last one's)
    slack = 0.0 if rig.kind == "sim" else 0.1
    assert out.started_at + travel - slack <= out.settled_at <= returned
    if rig.kind == "sim":  # the model's exact settle time: travel + settle_s
        assert out.settled_at == pytest.approx(out.started_at + travel + 0.05, abs=1e-6)
    assert feedback, "no feedback during a move"
    assert all(0.0 <= f.remaining <= 1.0 for f in feedback)
    assert feedback[0].remaining > feedback[-1].remaining


def test_a_second_goal_while_one_runs_is_refused_and_cancel_stops_short(rig):
    start = rig.position()
    target = _offset(start, LONG)
    token = object()
    running = rig.start(target, token=token)
    rig.wait_motion(start)
    second = rig.controller.move(start)
    assert second.status is Status.ABORTED and second.refused
    assert second.message == "refused: busy: another move is running"
    ref = rig.controller.reference([True, True, True])
    assert ref.message == "refused: busy: another move is running"
    assert rig.moving() and not running.done()  # the running goal was not disturbed
    assert not rig.controller.cancel(object())  # another goal's token: nothing happens
    assert rig.controller.cancel(token)
    out = _result(running)
    assert out.status is Status.CANCELED, out.message
    took_ms = float(out.message.split("stopped ")[1].split(" ms")[0])
    assert out.message.startswith("canceled: stages stopped") and took_ms >= 0
    assert out.joints != pytest.approx(target, abs=max(rig.tolerance()))  # stopped short
    assert out.joints == pytest.approx(rig.position(), abs=max(rig.tolerance()))
    _assert_still(rig)
    assert rig.controller.busy == ""


def test_stop_aborts_the_running_move_and_stops_the_stages(rig):
    start = rig.position()
    target = _offset(start, LONG)
    running = rig.start(target)
    rig.wait_motion(start)
    assert rig.controller.stop() == (True, "all axes stopped")
    out = _result(running)
    assert out.status is Status.ABORTED and out.error_code == CODE_STOPPED
    assert out.message == "stopped by /xyt/stop (stages stopped)"
    assert out.joints != pytest.approx(target, abs=max(rig.tolerance()))
    _assert_still(rig)


def test_disable_aborts_the_running_move_and_refuses_goals_until_enabled(rig):
    start = rig.position()
    running = rig.start(_offset(start, LONG))
    rig.wait_motion(start)
    assert rig.controller.disable("driver_node deactivated") == []
    out = _result(running)
    assert out.status is Status.ABORTED and out.error_code == CODE_STOPPED
    assert out.message == "driver_node deactivated (stages stopped)"
    _assert_still(rig)
    refused = rig.controller.move(rig.position())
    assert refused.refused and refused.message == "refused: motion is disabled"
    assert rig.controller.reference([True, False, False]).message == "refused: motion is disabled"
    rig.controller.enable()
    assert _result(rig.start(_offset(rig.position(), SHORT))).status is Status.SUCCEEDED


@pytest.mark.parametrize(
    ("goal", "timeout", "message", "code"),
    [
        ((math.nan, 0.0, 0.0), 0.0, "refused: non-finite goal (nan, 0.0, 0.0), timeout 0.0", 0),
        ((0.0, math.inf, 0.0), 0.0, "refused: non-finite goal (0.0, inf, 0.0), timeout 0.0", 0),
        ((0.0, 0.0, 0.0), math.nan, "refused: non-finite goal (0.0, 0.0, 0.0), timeout nan", 0),
        ((0.0, 0.0, 0.0), -1.0, "refused: negative timeout -1.0 s", 0),
        ((0.02, 0.0, 0.0), 0.0, "X joint", CODE_OUT_OF_LIMITS),
        ((0.0, -0.02, 0.0), 0.0, "Y joint", CODE_OUT_OF_LIMITS),
        ((0.0, 0.0, 7.0), 0.0, "Theta joint", CODE_OUT_OF_LIMITS),
    ],
)
def test_invalid_goals_are_refused_before_any_motion(rig, goal, timeout, message, code):
    before = rig.position()
    out = rig.controller.move(goal, timeout)
    assert out.status is Status.ABORTED and out.refused and out.error_code == code
    assert out.message.startswith("refused: ") and message in out.message, out.message
    assert out.started_at is None
    _assert_still(rig)
    assert rig.position() == pytest.approx(before, abs=max(rig.tolerance()))


def test_unreferenced_axes_are_refused_and_referencing_them_again_works(rig):
    # away from the X reference switch (0 m), so that X's reference move takes a while
    assert _result(rig.start((3e-3, 0.0, 0.0))).status is Status.SUCCEEDED
    token = object()
    referencing = rig.pool.submit(rig.controller.reference, [True, False, False], token=token)
    wait_for(lambda: rig.controller.busy == "reference", what="the reference goal")
    second = rig.controller.reference([False, True, False])
    assert second.message == "refused: busy: another reference move is running"
    assert rig.controller.cancel(token)
    out = _result(referencing)
    assert out.status is Status.CANCELED, out.message
    assert out.referenced == (False, True, True)
    refused = rig.controller.move(rig.position())
    assert refused.refused and refused.error_code == CODE_NOT_REFERENCED
    assert refused.message == "refused: axes not referenced: stage_x_joint (use /xyt/reference)"
    _assert_still(rig)
    feedback: list[str] = []
    out = _result(
        rig.pool.submit(rig.controller.reference, [True, False, False], feedback=feedback.append)
    )
    assert out.status is Status.SUCCEEDED and out.message == "referenced: stage_x_joint"
    assert out.referenced == (True, True, True) and feedback == ["referencing stage_x_joint"]
    assert rig.controller.reference([False, False, False]).message == "refused: no axis selected"
    assert _result(rig.start(_offset(rig.position(), SHORT))).status is Status.SUCCEEDED


def test_a_refused_move_command_aborts_with_the_controllers_code(rig):
    words = rig.fail_next_move()
    out = _result(rig.start(_offset(rig.position(), SHORT)))
    assert out.status is Status.ABORTED and not out.refused and out.error_code == 1024
    assert words in out.message and out.message.endswith("(stages stopped)"), out.message
    _assert_still(rig)
    assert _result(rig.start(_offset(rig.position(), SHORT))).status is Status.SUCCEEDED


def test_a_backend_fault_mid_move_aborts_naming_it_and_stops_the_stages(rig):
    start = rig.position()
    target = _offset(start, LONG)
    running = rig.start(target)
    rig.wait_motion(start)
    words = rig.fault_mid_move()
    out = _result(running)
    assert out.status is Status.ABORTED, out.message
    assert words in out.message and out.message.endswith("(stages stopped)"), out.message
    _assert_still(rig)
    assert out.joints[0] != pytest.approx(target[0], abs=max(rig.tolerance()))
    # the fault is over: the next move works
    assert _result(rig.start(_offset(rig.position(), SHORT))).status is Status.SUCCEEDED


def test_a_stuck_axis_times_out_naming_it_and_the_stages_are_stopped(rig):
    rig.stick_theta(True)
    try:
        target = _offset(rig.position(), SHORT)
        out = _result(rig.start(target, timeout=1.0))
        assert out.status is Status.ABORTED and out.error_code == 0
        assert out.message.startswith("timeout: not on target after 1.00 s: stage_theta_joint at ")
        assert "stage_x_joint" not in out.message  # X and Y arrived
        assert out.message.endswith("(stages stopped)")
        _assert_still(rig)
        assert out.joints[:2] == pytest.approx(target[:2], abs=max(rig.tolerance()))
    finally:
        rig.stick_theta(False)
    assert _result(rig.start(_offset(rig.position(), SHORT))).status is Status.SUCCEEDED


def test_cancel_seen_only_on_the_goal_handle_still_stops_the_stages(rig):
    """A node that only sets the handle's flag (no cancel() call): the loop stops the stages."""
    start = rig.position()
    requested = []
    running = rig.pool.submit(
        rig.controller.move, _offset(start, LONG), cancel_requested=lambda: bool(requested)
    )
    rig.wait_motion(start)
    requested.append(True)
    out = _result(running)
    assert out.status is Status.CANCELED and out.message.startswith("canceled: stages stopped")
    _assert_still(rig)


def test_a_fault_met_by_another_reader_ends_the_goal(rig):
    """The node's joint-state poll may be the one to meet the fault: it is latched."""
    start = rig.position()
    running = rig.start(_offset(start, LONG))
    rig.wait_motion(start)
    words = rig.fault_mid_move()
    seen = rig.backend.read(since=rig.backend.clock.now(), status=False)  # as the node's poll
    assert seen.fault is not None and words in str(seen.fault)
    out = _result(running)
    assert out.status is Status.ABORTED and words in out.message, out.message
    _assert_still(rig)
