"""The ROS-free core of driver_node (xyt_driver.stage) against the emulators."""

from __future__ import annotations

import time

import pytest
from xyt_driver.axes import AxisError
from xyt_driver.driver_config import DriverConfig
from xyt_driver.stage import Stage
from xyt_testing.wait import wait_for


def _config(bench, **extra) -> DriverConfig:
    params = {
        "x_port": bench.path("pi_x"),
        "y_port": bench.path("pi_y"),
        "theta_port": bench.path("mcs"),
        "x_velocity": 1.5e-3,
        "y_velocity": 1.5e-3,
        "theta_velocity": 1.0,
        "command_timeout": 0.5,  # generous: the emulator thread shares a loaded machine
        "reconnect_period": 0.05,
    }
    if bench.daisy_chain:
        params.update(x_address=1, y_address=2)
    return DriverConfig.from_parameters({**params, **extra})


@pytest.fixture
def stage(bench):
    stage = Stage(_config(bench, x_max=5e-3))
    stage.connect_due()
    yield stage
    stage.close()


def _referenced(stage: Stage) -> Stage:
    stage.start_reference([True, True, True])
    wait_for(lambda: all(stage.poll_referenced([True, True, True])))
    return stage


def test_connect_identifies_and_intersects_limits(stage):
    assert all(p.connected for p in stage.ports)
    x, y, theta = stage.joints
    assert "C-863.11,119000001" in x.identity and "ID3118000042" in theta.identity
    assert x.limits == (pytest.approx(-7.5e-3), pytest.approx(5e-3))  # config ∩ TMN/TMX
    assert y.limits == (pytest.approx(-7.5e-3), pytest.approx(7.5e-3))
    assert not any(j.referenced for j in stage.joints)


def test_move_sample_and_arrival(stage, bench):
    _referenced(stage)
    targets = (2e-4, -1e-4, 0.1)
    start = tuple(stage.sample().positions)
    assert stage.travel_time(start, targets) == pytest.approx(2e-4 / 1.5e-3)
    stage.move(targets)
    wait_for(lambda: stage.arrived(stage.sample(with_status=True), targets))
    sample = stage.sample(with_status=True)
    assert sample.positions == pytest.approx(list(targets), abs=1e-7)
    assert sample.velocities == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert bench.pi_y.position == pytest.approx(-0.1)  # mm on the controller


def test_daisy_chain_shares_one_port(chain_bench):
    stage = Stage(_config(chain_bench))
    try:
        stage.connect_due()
        assert len(stage.ports) == 2 and len(stage.ports[0].joints) == 2
        _referenced(stage)
        stage.move((1e-4, 2e-4, 0.0))
        wait_for(lambda: stage.arrived(stage.sample(with_status=True), (1e-4, 2e-4, 0.0)))
        assert chain_bench.pi_y.position == pytest.approx(0.2)
    finally:
        stage.close()


def test_lost_port_reconnects_and_halts_a_leftover_motion(stage, bench):
    _referenced(stage)
    stage.move((3e-3, 0.0, 0.0))
    wait_for(lambda: bench.pi_x.moving)
    bench.inject("pi_x", "disconnect")
    assert bench.port("pi_x").wait_connected(False)
    sample = stage.sample()
    assert sample.positions[0] is None and sample.positions[1] is not None
    assert sample.faults and "disconnected" in str(sample.faults[0])
    assert [j.name for j in stage.disconnected()] == ["stage_x_joint"]
    assert "not connected" in stage.stop_all()[0]
    stage.connect_due(now=time.monotonic() + 1.0)  # an attempt while the port is away fails
    assert not stage.ports[0].connected and "cannot open" in stage.ports[0].reason
    bench.reconnect("pi_x")
    assert bench.port("pi_x").wait_connected(True)
    wait_for(lambda: (stage.connect_due(), stage.ports[0].connected)[1])
    assert stage.ports[0].reconnects == 1
    assert not bench.pi_x.moving and bench.pi_x.position < 3.0  # halted short of 3 mm
    assert stage.sample().positions[0] == pytest.approx(bench.pi_x.position * 1e-3)


def test_port_failing_repeatedly_counts_as_lost(bench):
    stage = Stage(_config(bench, unresponsive_after=2))
    try:
        stage.connect_due()
        bench.inject("mcs", "no_reply", count=-1)
        stage.sample()
        assert stage.ports[2].connected and stage.joints[2].errors == 1
        stage.sample()
        assert not stage.ports[2].connected
        assert "not responding (2 failed replies in a row" in stage.ports[2].reason
        bench.clear("mcs")
        wait_for(lambda: (stage.connect_due(), stage.ports[2].connected)[1])
        assert stage.sample().positions[2] is not None
    finally:
        stage.close()


def test_controller_error_is_booked_not_counted_as_link_failure(stage, bench):
    _referenced(stage)
    bench.inject("pi_x", "error", code=1024)
    with pytest.raises(AxisError) as err:
        stage.move((1e-4, 0.0, 0.0))
    x = stage.joints[0]
    assert err.value.code == 1024 and x.last_error_code == 1024
    assert x.port.failures == 0 and x.port.connected
