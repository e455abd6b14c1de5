"""PI GCS client against the C-863 emulator over real ptys."""

from __future__ import annotations

import time

import pytest
from xyt_driver.pi_gcs import GCS_ERRORS, GcsConnection, GcsDevice, GcsError
from xyt_testing.wait import wait_for

from conftest import TIMEOUT


@pytest.fixture
def x(bench):
    conn = GcsConnection(bench.path("pi_x"), timeout=TIMEOUT)
    conn.open()
    yield GcsDevice(conn)
    conn.close()


def _referenced(device: GcsDevice) -> GcsDevice:
    device.set_reference_mode(True)
    device.set_servo(True)
    device.start_reference("FRF")
    wait_for(device.is_referenced)
    return device


def test_identity_and_info(x, bench):
    assert x.identify() == bench.pi_x.config.identity
    assert x.axes() == ["1"]
    assert x.syntax_version() == "2.0"
    assert x.stage_type() == "M-111.1DG"
    assert x.error() == 0


def test_servo_and_reference_moves(x, bench):
    assert not x.servo()
    x.set_servo(True)
    assert x.servo()
    assert x.reference_mode()
    assert not x.is_referenced()
    x.start_reference("FRF")
    assert not x.is_ready()  # #7 busy while referencing
    assert x.status_register() & (1 << 14)
    wait_for(x.is_referenced)
    assert x.is_ready()
    assert x.position() == pytest.approx(0.0)  # reference switch at 0 mm
    x.set_parameter(0x0A, 50.0)  # raise the velocity limit so the test is quick
    x.set_velocity(50e-3)
    x.start_reference("FNL")
    wait_for(x.is_referenced)
    assert x.position() == pytest.approx(-7.5e-3)
    assert x.status_register() & 1  # negative limit switch


def test_set_position_needs_reference_mode_off(x):
    x.set_servo(True)
    with pytest.raises(GcsError) as err:
        x.set_position(1e-3)
    assert err.value.code == 88 and "POS" in str(err.value)
    x.set_reference_mode(False)
    x.set_position(1e-3)
    assert x.is_referenced()
    assert x.position() == pytest.approx(1e-3)


def test_moves_in_si_units_with_mm_on_the_wire(x, bench):
    _referenced(x)
    x.set_velocity(1.5e-3)
    assert x.velocity() == pytest.approx(1.5e-3)
    x.move_absolute(2.5e-4)
    assert x.target() == pytest.approx(2.5e-4)
    assert bench.pi_x.target == pytest.approx(0.25)  # the controller holds mm
    assert x.is_moving() and not x.on_target()
    wait_for(x.on_target)
    assert x.position() == pytest.approx(2.5e-4, abs=1e-10)
    x.move_relative(-1e-4)
    wait_for(x.on_target)
    assert x.position() == pytest.approx(1.5e-4, abs=1e-10)
    assert x.motion_status() == 0
    assert x.soft_limits() == (pytest.approx(-7.5e-3), pytest.approx(7.5e-3))


@pytest.mark.parametrize(
    ("action", "code"),
    [
        (lambda d: d.move_absolute(1e-3), 5),  # unreferenced
        (lambda d: d.set_velocity(5e-3), 8),
        (lambda d: d.parameter(0x777), 54),
    ],
)
def test_errors_carry_code_meaning_and_command(x, action, code):
    with pytest.raises(GcsError) as err:
        action(x)
    assert err.value.code == code
    assert err.value.meaning == GCS_ERRORS[code]
    assert GCS_ERRORS[code] in str(err.value)
    assert x.error() == 0  # the client read (and so cleared) it


def test_out_of_limits_refused(x):
    _referenced(x)
    with pytest.raises(GcsError) as err:
        x.move_absolute(8e-3)
    assert err.value.code == 7
    assert err.value.command.startswith("MOV 1 8.0")
    assert x.target() == pytest.approx(0.0)


@pytest.mark.parametrize("stop", ["stop", "halt", "stop_all"])
def test_stops_clear_error_10(x, stop):
    _referenced(x)
    x.move_absolute(5e-3)
    time.sleep(0.05)
    getattr(x, stop)()
    assert not x.is_moving() and x.error() == 0
    stopped = x.position()
    assert 0 < stopped < 5e-3
    time.sleep(0.05)
    assert x.position() == stopped


def test_parameters(x):
    assert float(x.parameter(0x15)) == pytest.approx(7.5)
    x.set_parameter(0x15, 5.0)
    assert x.soft_limits()[1] == pytest.approx(5e-3)


def test_daisy_chain_two_devices_one_port(chain_bench):
    conn = GcsConnection(chain_bench.path("pi_x"), timeout=TIMEOUT)
    conn.open()
    try:
        x, y = GcsDevice(conn, 1), GcsDevice(conn, 2)
        assert "119000001" in x.identify() and "119000002" in y.identify()
        for device in (x, y):
            _referenced(device)
        x.move_absolute(1e-4)
        y.move_absolute(-2e-4)
        wait_for(lambda: x.on_target() and y.on_target())
        assert x.position() == pytest.approx(1e-4, abs=1e-10)
        assert y.position() == pytest.approx(-2e-4, abs=1e-10)
        assert chain_bench.pi_y.position == pytest.approx(-0.2)
        assert x.is_ready() and y.motion_status() == 0
        with pytest.raises(GcsError) as err:
            y.move_absolute(1.0)
        assert err.value.code == 7 and x.error() == 0
    finally:
        conn.close()


def test_address_range_checked():
    with pytest.raises(ValueError, match="1..16"):
        GcsDevice(GcsConnection("/dev/null"), 17)
