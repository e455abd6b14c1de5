"""A session's measurements and calibration in a bag equal its dataset CSV."""

from __future__ import annotations

import math

import numpy as np
import pytest
from xyt_bags.bag_dataset import (
    CALIBRATION_TOPIC,
    MEASUREMENT_TOPIC,
    calibration_from_bag,
    measurements_from_bag,
    read_session,
    write_session_bag,
)
from xyt_bags.bag_format import BagError
from xyt_bags.bag_writer import BagWriter
from xyt_core.protocol.synthetic import classical_dataset, self_calibration_dataset
from xyt_core.records.calibration import Calibration
from xyt_core.records.dataset import DatasetWriter, read_dataset

ARRAYS = ("index", "pose", "cycle", "x", "y", "theta", "u", "v", "servo_error", "stamp")


def session_csv(tmp_path):
    """A mixed session CSV: self-calibration samples, then some without a centroid."""
    syn = self_calibration_dataset(seed=3)
    path = tmp_path / "session.csv"
    with DatasetWriter(path, sequence="self", scale_m_per_px=float(syn.camera.scale)) as w:
        for n in range(len(syn)):
            w.append(
                pose=n,
                x=float(syn.x[n]),
                y=float(syn.y[n]),
                theta=float(syn.theta[n]),
                u=float(syn.u[n]) if n % 10 else None,  # some samples without centroid
                v=float(syn.v[n]) if n % 10 else None,
                servo_error=float(syn.servo_error[n]),
                stamp=1_700_000_000.0 + 0.25 * n,
            )
        w.append(pose=0, cycle=2, x=1e-3, y=2e-3, theta=0.5, sequence="validate")
    return path


def calibration() -> Calibration:
    return Calibration(
        method="self",
        gamma=-0.0096,
        length=86.9e-6,
        tau=4.31,
        scale=0.9379e-6,
        parameter_names=("gamma", "length", "tau"),
        std_dev=(1e-4, 2e-7, 3e-3),
        covariance=((1e-8, 0.0, 0.0), (0.0, 4e-14, 0.0), (0.0, 0.0, 9e-6)),
        residual_rms_m=1.2e-7,
        measurement_count=72,
        identifiability="ok",
        dataset_path="/runs/x/session.csv",
    )


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_measurements_from_bag_equal_the_csv(tmp_path, storage):
    csv = read_dataset(session_csv(tmp_path))
    path = write_session_bag(
        tmp_path / "bag", csv, calibration(), storage=storage, custom_data={"seed": "17"}
    )
    got = measurements_from_bag(path)
    assert len(got) == len(csv) == 73
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(got, name), getattr(csv, name), err_msg=name)
    assert got.sequence.tolist() == csv.sequence.tolist()
    assert got.has_centroid.sum() == csv.has_centroid.sum() == 73 - 8 - 1
    assert got.scale_m_per_px == csv.scale_m_per_px
    assert got.metadata["seed"] == "17"
    assert got.sequences == ["self", "validate"]
    only_self = measurements_from_bag(path, sequence="self")
    assert len(only_self) == 72 and only_self.metadata["sequence"] == "self"
    assert only_self.select(only_self.has_centroid).x.size == 72 - 8


def test_calibration_and_seed_from_bag(tmp_path):
    csv = read_dataset(session_csv(tmp_path))
    path = write_session_bag(
        tmp_path / "bag", csv, calibration(), custom_data={"seed": "17", "self.seed": "5"}
    )
    cal = calibration_from_bag(path)
    want = calibration()
    for name in ("method", "gamma", "length", "tau", "scale", "parameter_names", "std_dev"):
        assert getattr(cal, name) == getattr(want, name), name
    assert cal.covariance == want.covariance
    assert math.isnan(cal.zeta)
    assert cal.extra["seed"] == 5  # the method-specific seed wins
    session = read_session(path)
    assert session.seed() == 17 and session.seed("self") == 5
    assert session.calibration_of("classical") is None
    assert calibration_from_bag(path, method="classical") is None


def test_classical_session_round_trip(tmp_path):
    syn = classical_dataset(seed=1)
    csv = read_dataset(syn.write_csv(tmp_path / "c.csv"))
    path = write_session_bag(tmp_path / "bag", csv)
    got = measurements_from_bag(path)
    assert len(got) == 1081
    np.testing.assert_array_equal(got.u, syn.u)
    np.testing.assert_array_equal(got.theta, syn.theta)
    assert calibration_from_bag(path) is None


def test_bag_without_measurements(tmp_path):
    path = tmp_path / "b"
    with BagWriter(path) as w:
        w.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
    with pytest.raises(BagError, match=MEASUREMENT_TOPIC):
        measurements_from_bag(path)


def test_wrong_type_on_measurement_topic(tmp_path):
    path = tmp_path / "b"
    with BagWriter(path) as w:
        w.add_topic(MEASUREMENT_TOPIC, "sensor_msgs/msg/JointState")
        w.add_topic(CALIBRATION_TOPIC, "xyt_interfaces/msg/Calibration")
    with pytest.raises(BagError, match="JointState.*expected xyt_interfaces/msg/Measurement"):
        measurements_from_bag(path)


def live_calibration(result, scale: float = math.nan) -> Calibration:
    """An identification result as the calibration the node publishes."""
    values = dict(zip(result.names, (float(v) for v in result.values), strict=True))
    return Calibration(
        method=result.method,
        scale=scale,
        parameter_names=tuple(result.names),
        std_dev=tuple(float(s) for s in result.std_dev),
        covariance=tuple(tuple(float(v) for v in row) for row in result.covariance),
        residual_rms_m=float(result.residual_rms_m),
        measurement_count=result.n_measurements,
        **values,
    )


def test_reidentify_self_calibration_reproduces_the_live_result(tmp_path):
    from xyt_bags.bag_dataset import reidentify_from_bag
    from xyt_core.identification.solver import identify_self_calibration

    syn = self_calibration_dataset(seed=5)
    csv = read_dataset(syn.write_csv(tmp_path / "self.csv"))
    live = identify_self_calibration(csv.x, csv.y, csv.theta, seed=23)
    path = write_session_bag(
        tmp_path / "bag", csv, live_calibration(live), custom_data={"self.seed": "23"}
    )
    again = reidentify_from_bag(path)  # method and seed from the bag
    assert again.method == "self" and again.seed == 23
    np.testing.assert_array_equal(again.values, live.values)
    recorded = calibration_from_bag(path)
    assert (recorded.gamma, recorded.length, recorded.tau) == tuple(float(v) for v in again.values)
    other = reidentify_from_bag(path, seed=24)
    assert other.seed == 24
    np.testing.assert_allclose(other.values, live.values, rtol=1e-5)  # same optimum


def test_reidentify_classical_uses_the_recorded_scale(tmp_path):
    from xyt_bags.bag_dataset import reidentify_from_bag
    from xyt_core.identification.solver import identify_classical

    syn = classical_dataset(seed=2)
    csv = read_dataset(syn.write_csv(tmp_path / "c.csv"))
    scale = float(syn.camera.scale)
    live = identify_classical(csv.x, csv.y, csv.theta, csv.u, csv.v, scale, seed=4)
    path = write_session_bag(tmp_path / "bag", csv, live_calibration(live, scale))
    again = reidentify_from_bag(path, seed=4)
    np.testing.assert_array_equal(again.values, live.values)
    assert again.camera.scale == scale
    with pytest.raises(BagError, match="no 'self' measurements"):
        reidentify_from_bag(path, method="self")


def test_reidentify_needs_to_know_what(tmp_path):
    from xyt_bags.bag_dataset import reidentify_from_bag

    csv = read_dataset(session_csv(tmp_path))  # self + validate, no calibration
    path = write_session_bag(tmp_path / "bag", csv)
    assert reidentify_from_bag(path, seed=1).method == "self"  # the only identifiable one
    syn = classical_dataset(seed=2, n_measurements=200)
    both = tmp_path / "both.csv"
    with DatasetWriter(both, sequence="self") as w:
        for n in range(len(syn)):
            for seq in ("self", "classical"):
                w.append(pose=n, x=float(syn.x[n]), y=float(syn.y[n]), theta=float(syn.theta[n]),
                         u=float(syn.u[n]), v=float(syn.v[n]), sequence=seq)  # fmt: skip
    path2 = write_session_bag(tmp_path / "bag2", read_dataset(both))
    with pytest.raises(BagError, match="say which method"):
        reidentify_from_bag(path2)
    with pytest.raises(BagError, match="no scale"):
        reidentify_from_bag(path2, method="classical")
