"""The SI axis layer and every injected fault kind, over real ptys.

Each fault must surface as the right AxisError subclass with a message naming
it, and the axis must work again (correct values, no stale replies) afterwards.
"""

from __future__ import annotations

import math
import time

import pytest
from xyt_driver.axes import (
    AxisDisconnected,
    AxisError,
    AxisProtocolError,
    AxisTimeout,
    LinearAxis,
    RotaryAxis,
)
from xyt_driver.emulators.faults import ControlError, send_control
from xyt_driver.pi_gcs import GcsConnection, GcsDevice
from xyt_driver.smaract_mcs import McsChannel, McsConnection
from xyt_testing.wait import wait_for

from conftest import TIMEOUT


def _make_axis(bench, target: str):
    if target == "mcs":
        conn = McsConnection(bench.path("mcs"), timeout=TIMEOUT)
        axis = RotaryAxis(McsChannel(conn, 0), "stage_theta_joint", velocity=math.radians(90))
    else:
        conn = GcsConnection(bench.path(target), timeout=TIMEOUT)
        axis = LinearAxis(GcsDevice(conn), f"stage_{target[-1]}_joint", velocity=1.5e-3)
    axis.connect()
    axis.reference()
    wait_for(axis.is_referenced)
    return axis


def _truth(bench, target: str) -> float:
    """The emulator's own position, in SI."""
    if target == "mcs":
        bench.mcs.update()
        return math.radians(bench.mcs.channels[0].position * 1e-6)
    device = bench.pi_x if target == "pi_x" else bench.pi_y
    device.update()
    return device.position * 1e-3


@pytest.fixture(params=["pi_x", "mcs"])
def target(request):
    return request.param


@pytest.fixture
def axis(bench, target):
    axis = _make_axis(bench, target)
    yield axis
    axis.close()


def _still_works(axis, bench, target):
    axis.move_to(1e-4)
    wait_for(axis.on_target)
    assert axis.position() == pytest.approx(1e-4, abs=1e-7)
    assert axis.position() == pytest.approx(_truth(bench, target), abs=1e-7)


def test_move_and_identity(axis, bench, target):
    assert axis.identity()
    lower, upper = axis.limits()
    assert lower < 0 < upper
    _still_works(axis, bench, target)


@pytest.mark.parametrize(
    ("kind", "options", "exc", "words"),
    [
        ("no_reply", {}, AxisTimeout, "no reply"),
        ("garbled", {}, AxisProtocolError, "garbled reply"),
        ("truncated", {}, AxisTimeout, "truncated reply"),
        ("delay", {"seconds": 3 * TIMEOUT}, AxisTimeout, "slow reply"),
    ],
)
def test_reply_faults_raise_named_errors_then_recover(
    axis, bench, target, kind, options, exc, words
):
    bench.inject(target, kind, **options)
    with pytest.raises(exc) as err:
        axis.position()
    assert words in str(err.value)
    assert err.value.axis == axis.name and err.value.meaning == words
    assert axis.on_target() is True  # the next exchange is back in step (no stale reply)
    assert axis.position() == pytest.approx(_truth(bench, target), abs=1e-7)
    _still_works(axis, bench, target)


def test_short_delay_is_only_slow(axis, bench, target):
    bench.inject(target, "delay", seconds=TIMEOUT / 4)
    assert axis.position() == pytest.approx(_truth(bench, target), abs=1e-7)


def test_no_reply_to_a_set_command_names_the_command(axis, bench, target):
    bench.inject(target, "no_reply")
    with pytest.raises(AxisTimeout, match="no reply") as err:
        axis.move_to(2e-4)
    assert ("MOV 1" if target != "mcs" else "MAA0") in str(err.value)


@pytest.mark.parametrize(
    ("target", "code", "meaning"), [("pi_x", 1024, "motion error"), ("mcs", 146, "movement locked")]
)
def test_error_fault_refuses_the_next_command(bench, target, code, meaning):
    axis = _make_axis(bench, target)
    try:
        before = axis.position()
        bench.inject(target, "error", code=code)
        axis.position()  # queries are not affected
        with pytest.raises(AxisError) as err:
            axis.move_to(before + 1e-4)
        assert err.value.code == code and meaning in err.value.meaning
        assert meaning in str(err.value) and str(code) in str(err.value)
        assert axis.position() == pytest.approx(before)
        _still_works(axis, bench, target)  # one-shot
    finally:
        axis.close()


def test_stuck_axis_never_reaches_target(axis, bench, target):
    bench.inject(target, "stuck")
    start = axis.position()
    axis.move_to(start + 2e-4)
    time.sleep(0.3)
    assert not axis.on_target() and axis.is_moving()
    assert axis.position() == pytest.approx(start)
    axis.stop()
    assert not axis.is_moving()
    bench.clear(target)
    _still_works(axis, bench, target)


def test_disconnect_then_port_returns_at_the_same_path(axis, bench, target):
    port = bench.port(target)
    bench.inject(target, "disconnect", seconds=0.3)
    assert port.wait_connected(False)
    with pytest.raises(AxisDisconnected, match="disconnected|not open|cannot open") as err:
        axis.position()
        axis.position()
    assert err.value.meaning == "disconnected"
    with pytest.raises(AxisDisconnected, match="cannot open"):
        axis.connect()  # the path is gone while the port is away
    assert port.wait_connected(True)
    axis.connect()
    assert axis.is_referenced()  # the controller kept its state
    _still_works(axis, bench, target)


def test_daisy_chain_faults_hit_one_device_only(chain_bench):
    conn = GcsConnection(chain_bench.path("pi_x"), timeout=TIMEOUT)
    x = LinearAxis(GcsDevice(conn, 1), "stage_x_joint")
    y = LinearAxis(GcsDevice(conn, 2), "stage_y_joint")
    try:
        x.connect()
        y.connect()
        chain_bench.inject("pi_y", "garbled")
        assert x.position() == pytest.approx(0.0)
        with pytest.raises(AxisProtocolError):
            y.position()
        assert y.position() == pytest.approx(0.0) and x.position() == pytest.approx(0.0)
    finally:
        conn.close()


def test_control_socket(bench):
    axis = _make_axis(bench, "pi_y")
    try:
        send_control(bench.control_path, {"op": "inject", "target": "pi_y", "kind": "no_reply"})
        status = send_control(bench.control_path, {"op": "status"})
        assert status["pi_y"]["faults"][0]["kind"] == "no_reply"
        with pytest.raises(AxisTimeout):
            axis.position()
        with pytest.raises(ControlError, match="unknown fault kind"):
            send_control(bench.control_path, {"op": "inject", "target": "pi_y", "kind": "x"})
        with pytest.raises(ControlError, match="unknown controller"):
            send_control(bench.control_path, {"op": "clear", "target": "pi_z"})
        send_control(
            bench.control_path, {"op": "inject", "target": "pi_y", "kind": "stuck", "count": -1}
        )
        assert bench.pi_y.faults.stuck
        send_control(bench.control_path, {"op": "clear", "target": "pi_y"})
        assert not bench.pi_y.faults.stuck
    finally:
        axis.close()


def test_rotary_limits_checked_locally(bench):
    conn = McsConnection(bench.path("mcs"), timeout=TIMEOUT)
    axis = RotaryAxis(McsChannel(conn), "stage_theta_joint", limits=(-1.0, 1.0))
    try:
        axis.connect()
        with pytest.raises(AxisError, match="outside the limits"):
            axis.move_to(1.5)
    finally:
        axis.close()
