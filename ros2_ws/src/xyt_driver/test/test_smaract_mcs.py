"""SmarAct MCS client against the MCS emulator over a real pty."""

from __future__ import annotations

import math
import time

import pytest
from xyt_driver.smaract_mcs import (
    HOLD_FOREVER,
    MCS_ERRORS,
    STATUS_HOLDING,
    STATUS_STOPPED,
    STATUS_TARGETING,
    McsChannel,
    McsConnection,
    McsError,
    mcs_angle_to_rad,
    rad_to_mcs_angle,
)
from xyt_testing.wait import wait_for

from conftest import TIMEOUT


@pytest.mark.parametrize(
    ("degrees", "wire"),
    [
        (0.0, (0, 0)),
        (90.0, (90_000_000, 0)),
        (-10.0, (350_000_000, -1)),  # negative: angle += 360e6, revolution -= 1
        (370.5, (10_500_000, 1)),
        (-360.0, (0, -1)),
        (-725.0, (355_000_000, -3)),
    ],
)
def test_angle_conversion(degrees, wire):
    assert rad_to_mcs_angle(math.radians(degrees)) == wire
    assert mcs_angle_to_rad(*wire) == pytest.approx(math.radians(degrees), abs=1e-12)


def test_angle_conversion_refuses_nan():
    with pytest.raises(ValueError, match="finite"):
        rad_to_mcs_angle(float("nan"))


@pytest.fixture
def theta(bench):
    conn = McsConnection(bench.path("mcs"), timeout=TIMEOUT)
    bench.mcs.communication_mode = 1  # the client must switch to synchronous mode itself
    conn.open()
    yield McsChannel(conn, 0)
    conn.close()


def test_system_queries(theta, bench):
    conn = theta.connection
    assert bench.mcs.communication_mode == 0 and conn.communication_mode() == 0
    assert conn.system_id() == "ID3118000042"
    assert conn.interface_version() == (1, 3, 9)
    assert conn.channel_count() == 1
    assert theta.sensor_type() == 2
    conn.set_sensor_mode(2)
    assert conn.sensor_mode() == 2


def test_reference_then_moves_with_hold(theta):
    theta.set_speed(math.radians(100.0))
    assert theta.speed() == pytest.approx(math.radians(100.0))
    assert not theta.physical_position_known()
    theta.find_reference(direction=0, auto_zero=True)
    wait_for(theta.physical_position_known)
    assert theta.angle() == pytest.approx(0.0)
    theta.move_absolute(math.radians(-5.0), HOLD_FOREVER)
    assert theta.status() == STATUS_TARGETING
    wait_for(lambda: theta.status() == STATUS_HOLDING)
    assert theta.angle() == pytest.approx(math.radians(-5.0), abs=1e-7)
    theta.move_relative(math.radians(7.5), hold_time_ms=0)
    wait_for(lambda: theta.status() == STATUS_STOPPED)
    assert theta.angle() == pytest.approx(math.radians(2.5), abs=1e-7)


def test_stop(theta):
    theta.set_speed(math.radians(20.0))
    theta.move_absolute(math.radians(30.0))
    time.sleep(0.05)
    theta.stop()
    assert theta.status() == STATUS_STOPPED
    stopped = theta.angle()
    assert 0 < stopped < math.radians(30.0)
    time.sleep(0.05)
    assert theta.angle() == stopped


@pytest.mark.parametrize(
    ("action", "code"),
    [
        (lambda ch: ch.connection.request("GP0", "P", 0), 143),  # rotary sensor
        (lambda ch: ch.connection.command("GS9"), 7),  # no such channel
        (lambda ch: ch.connection.command("XYZ"), 2),
    ],
)
def test_errors_carry_code_and_meaning(theta, action, code):
    with pytest.raises(McsError) as err:
        action(theta)
    assert err.value.code == code and err.value.meaning == MCS_ERRORS[code]
    assert MCS_ERRORS[code] in str(err.value)


def test_sensor_disabled(theta):
    theta.connection.set_sensor_mode(0)
    with pytest.raises(McsError) as err:
        theta.move_absolute(0.1)
    assert err.value.code == 140 and err.value.command.startswith("MAA0,")


def test_hold_time_checked(theta):
    with pytest.raises(ValueError, match="hold time"):
        theta.move_absolute(0.1, hold_time_ms=70000)
