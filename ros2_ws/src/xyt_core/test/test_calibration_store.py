"""Calibration YAML store: round trip, atomic writes, history, clear errors."""

import math
import os

import numpy as np
import pytest
import yaml
from xyt_core.records.calibration import (
    Calibration,
    CalibrationFileError,
    read_calibration,
    write_calibration,
)
from xyt_core.records.store import CalibrationStore


def _classical() -> Calibration:
    cov = np.diag([1e-8, 4e-14, 1e-6, 1e-8, 0.01, 0.01])
    cov[0, 1] = cov[1, 0] = 1e-11
    return Calibration(
        method="classical",
        gamma=-0.006,
        length=17.027e-6,
        tau=2.530,
        scale=0.9379e-6,
        zeta=-0.025,
        u0=841.093,
        v0=157.548,
        parameter_names=("gamma", "length", "tau", "zeta", "u0", "v0"),
        std_dev=tuple(np.sqrt(np.diag(cov))),
        covariance=tuple(tuple(r) for r in cov),
        residual_rms_m=0.21e-6,
        residual_rms_px=0.22,
        measurement_count=1081,
        identifiability="ok",
        dataset_path="session/classical.csv",
        extra={"seed": 3, "cost": np.float64(12.5), "bounds": np.array([1.0, 2.0])},
    )


def test_round_trip_keeps_every_value(tmp_path):
    cal = _classical()
    path = write_calibration(tmp_path / "c.yaml", cal)
    back = read_calibration(path)
    assert back.method == "classical"
    for name, value in cal.parameters.items():
        assert getattr(back, name) == pytest.approx(value, rel=1e-15), name
    assert back.parameter_names == cal.parameter_names
    assert back.std_dev == pytest.approx(cal.std_dev)
    np.testing.assert_allclose(back.covariance_matrix(), cal.covariance_matrix())
    assert back.covariance_matrix()[0, 1] == pytest.approx(1e-11)
    assert back.measurement_count == 1081
    assert back.residual_rms_px == pytest.approx(0.22)
    assert back.identified_at == cal.identified_at
    assert back.extra == {"seed": 3, "cost": 12.5, "bounds": [1.0, 2.0]}
    assert back.sigma("length") == pytest.approx(2e-7)
    assert math.isnan(back.sigma("scale"))
    assert back.has_image and back.has_kinematics


def test_nan_parameters_survive_and_mean_unknown(tmp_path):
    cal = Calibration(
        method="self",
        gamma=-0.0096,
        length=86.9e-6,
        tau=4.31,
        scale=0.9379e-6,
        parameter_names=("gamma", "length", "tau"),
        std_dev=(1e-4, 1e-7, 1e-3),
        measurement_count=72,
    )
    back = read_calibration(write_calibration(tmp_path / "s.yaml", cal))
    assert math.isnan(back.zeta) and math.isnan(back.u0) and math.isnan(back.residual_rms_px)
    assert back.has_kinematics and not back.has_image
    assert back.covariance == ()


def test_store_keeps_history_and_loads_latest(tmp_path):
    store = CalibrationStore(tmp_path / "store")
    assert store.load() is None
    first = _classical()
    second = first.with_updates(gamma=-0.007)
    store.save(first)
    store.save(second)
    assert store.load().gamma == pytest.approx(-0.007)
    history = store.history()
    assert len(history) == 2
    assert read_calibration(history[0]).gamma == pytest.approx(-0.006)
    assert read_calibration(history[1]).gamma == pytest.approx(-0.007)
    leftovers = [p for p in os.listdir(store.directory) if p.endswith(".tmp")]
    assert leftovers == []


def test_failed_write_leaves_previous_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "c.yaml"
    write_calibration(path, _classical())
    before = path.read_text()

    def broken_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        write_calibration(path, _classical().with_updates(gamma=0.5))
    monkeypatch.undo()
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.yaml"]


def _doc(tmp_path):
    return yaml.safe_load(write_calibration(tmp_path / "c.yaml", _classical()).read_text())


@pytest.mark.parametrize(
    ("edit", "names"),
    [
        (lambda d: d.pop("parameters"), "parameters"),
        (lambda d: d["parameters"].pop("tau"), "parameters.tau"),
        (lambda d: d["parameters"].update(length="long"), "parameters.length"),
        (lambda d: d.update(method="magic"), "method"),
        (lambda d: d.update(format="other/9"), "format"),
        (lambda d: d["identified"]["std_dev"].pop(), "identified.std_dev"),
        (lambda d: d["identified"]["names"].append("wobble"), "identified.names"),
        (lambda d: d["identified"]["covariance"][2].pop(), "identified.covariance[2]"),
        (lambda d: d.update(measurement_count=-1), "measurement_count"),
        (lambda d: d["residuals"].pop("rms_m"), "residuals.rms_m"),
    ],
)
def test_malformed_file_names_the_key(tmp_path, edit, names):
    doc = _doc(tmp_path)
    edit(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationFileError) as err:
        read_calibration(path)
    assert names in str(err.value)
    assert str(path) in str(err.value)


def test_not_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("method: [unclosed\n")
    with pytest.raises(CalibrationFileError, match="not valid YAML"):
        read_calibration(bad)
    with pytest.raises(CalibrationFileError, match="no such calibration file"):
        read_calibration(tmp_path / "absent.yaml")
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(CalibrationFileError, match="mapping"):
        read_calibration(bad)


def test_store_load_raises_for_malformed_active_file(tmp_path):
    store = CalibrationStore(tmp_path)
    store.active_path.write_text("format: xyt_calibration/1\nmethod: self\n")
    with pytest.raises(CalibrationFileError, match="parameters"):
        store.load()


def test_invalid_record_is_refused():
    with pytest.raises(ValueError, match="std_dev"):
        Calibration(method="self", parameter_names=("gamma",), std_dev=())
    with pytest.raises(ValueError, match="method"):
        Calibration(method="bogus")


def test_from_identification_keeps_the_result(tmp_path):
    from xyt_core.identification.solver import identify_self_calibration
    from xyt_core.protocol.synthetic import self_calibration_dataset

    data = self_calibration_dataset(seed=4)
    result = identify_self_calibration(data.x, data.y, data.theta, seed=1)
    cal = Calibration.from_identification(result, scale=0.9379e-6, dataset_path="d.csv")
    assert cal.method == "self" and cal.parameter_names == ("gamma", "length", "tau")
    assert cal.length == pytest.approx(result.value("length"))
    assert cal.sigma("tau") == pytest.approx(float(result.std_dev[2]))
    assert cal.scale == 0.9379e-6 and math.isnan(cal.zeta)
    assert cal.measurement_count == 72 and cal.extra["seed"] == 1
    back = read_calibration(write_calibration(tmp_path / "c.yaml", cal))
    np.testing.assert_allclose(back.covariance_matrix(), result.covariance)
    # The truth lies within 3 sigma of the identified values.
    for name, true in (("gamma", -0.0096), ("length", 86.9e-6), ("tau", 4.310)):
        assert abs(getattr(back, name) - true) < 3 * back.sigma(name), name
