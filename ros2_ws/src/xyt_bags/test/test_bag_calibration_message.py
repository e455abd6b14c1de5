"""A calibration written to a bag keeps its extended model and drift fields.

The bag's Calibration message is built by the one Calibration -> message conversion
(`xyt_common.calibration_msg.calibration_fields`), as the node's published message is:
a bag written from an extended-model calibration reads back with model_version, the
terms and the drift fields, compared here with values known by construction.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from xyt_bags.bag_dataset import CALIBRATION_TOPIC, calibration_from_bag, write_session_bag
from xyt_bags.bag_reader import BagReader
from xyt_core.identification.extended_basis import MODEL_VERSION, ModelReference
from xyt_core.identification.extended_model import ExtendedModel
from xyt_core.protocol.drift import DRIFT_COMPONENTS, DriftModel, DriftObservation
from xyt_core.protocol.synthetic import classical_dataset
from xyt_core.records.calibration import Calibration
from xyt_core.records.dataset import read_dataset

BASE = (-0.0096, 86.9e-6, 4.31, 0.012, 512.25, 380.75)  # gamma, L, tau, zeta, u0, v0
BASE_SIGMA = (1e-5, 1e-8, 1e-5, 1e-5, 0.01, 0.02)
K1, K1_SIGMA = 2.5e-3, 4e-4  # lens_k1.k1 [1]
REFERENCE = ModelReference(250e-6, 200e-6, 100e-6)
SCALE = 0.9379e-6  # [m/px]
OFFSET = (0.2e-6, 0.1e-6, 0.8, -0.4)  # drift estimate d_x, d_y [m], du0, dv0 [px]
DRIFT_COV = np.diag([4e-16, 9e-16, 1e-2, 4e-2])


def measurements(tmp_path):
    """A short classical session's samples (what the bag holds besides the calibration)."""
    return read_dataset(classical_dataset(seed=4, n_measurements=20).write_csv(tmp_path / "c.csv"))


def extended_calibration() -> Calibration:
    sigma = (*BASE_SIGMA, K1_SIGMA)
    cov = tuple(tuple(r) for r in np.diag(np.square(sigma)))
    model = ExtendedModel(
        base=BASE, scale=SCALE, reference=REFERENCE, terms=("lens_k1",), coefficients=(K1,),
        covariance=cov, std_dev=sigma,
    )  # fmt: skip
    drift = DriftModel(t_ref_s=0.0, temperature_ref_k=293.15)
    for t in (3600.0, 7200.0):
        drift.add(DriftObservation(t, OFFSET, tuple(tuple(r) for r in DRIFT_COV), 295.15))
    plain = BASE_SIGMA
    return Calibration(
        method="classical", gamma=BASE[0], length=BASE[1], tau=BASE[2], scale=SCALE,
        zeta=BASE[3], u0=BASE[4], v0=BASE[5],
        parameter_names=("gamma", "length", "tau", "zeta", "u0", "v0"), std_dev=plain,
        covariance=tuple(tuple(r) for r in np.diag(np.square(plain))),
        residual_rms_px=0.05, measurement_count=1081, identifiability="ok",
        extended_model=model.to_dict(), drift_model=drift.to_dict(),
    )  # fmt: skip


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_an_extended_model_calibration_reads_back_with_its_terms_and_drift(tmp_path, storage):
    path = write_session_bag(
        tmp_path / "bag", measurements(tmp_path), extended_calibration(), storage=storage,
        drift=(np.array(OFFSET), DRIFT_COV),
    )  # fmt: skip
    with BagReader(path) as reader:
        (msg,) = [m.message for m in reader.messages([CALIBRATION_TOPIC])]
    assert msg.method == "classical"
    assert msg.model_version == MODEL_VERSION != ""
    names = ["base.gamma", "base.length", "base.tau", "base.zeta", "base.u0", "base.v0"]
    names += [f"reference.{k}" for k in ("x_ref", "y_ref", "half_range_m", "cu", "cv", "r_ref_px")]
    names.append("lens_k1.k1")
    assert list(msg.term_names) == names
    reference = (REFERENCE.x_ref, REFERENCE.y_ref, REFERENCE.half_range_m, REFERENCE.cu,
                 REFERENCE.cv, REFERENCE.r_ref_px)  # fmt: skip
    np.testing.assert_array_equal(msg.term_values, [*BASE, *reference, K1])
    np.testing.assert_allclose(msg.term_std_dev, [*BASE_SIGMA, *[0.0] * 6, K1_SIGMA], rtol=1e-12)
    assert list(msg.drift_components) == list(DRIFT_COMPONENTS)
    assert msg.drift_observations == 2
    np.testing.assert_array_equal(msg.drift_offset, OFFSET)
    np.testing.assert_array_equal(msg.drift_covariance, DRIFT_COV.ravel())
    # the plain fields as before, and the record reads back from the bag
    back = calibration_from_bag(path)
    assert (back.method, back.gamma, back.u0, back.measurement_count) == (
        "classical", BASE[0], BASE[4], 1081,
    )  # fmt: skip
    assert back.std_dev == BASE_SIGMA


def test_a_plain_calibration_has_empty_extension_fields(tmp_path):
    cal = extended_calibration().with_updates(extended_model=None, drift_model=None)
    path = write_session_bag(tmp_path / "bag", measurements(tmp_path), cal)
    with BagReader(path) as reader:
        (msg,) = [m.message for m in reader.messages([CALIBRATION_TOPIC])]
    assert msg.model_version == "" and list(msg.term_names) == [] and len(msg.term_values) == 0
    assert list(msg.drift_components) == [] and msg.drift_observations == 0
    assert math.isclose(msg.scale, SCALE)
