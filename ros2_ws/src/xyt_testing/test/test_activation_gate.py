"""The one activation gate (`state.activation_refusal`): a calibration its data did not
determine is never made active, by any path, and every path says so the same way."""

import math

import pytest
from xyt_core.protocol.run_self import SelfRequest, run_self
from xyt_core.protocol.session import CalibrationSession, IdentificationRunner
from xyt_core.protocol.state import (
    CalibrationState,
    NotDetermined,
    activation_refusal,
)
from xyt_core.records.calibration import Calibration, calibration_yaml
from xyt_core.records.store import CalibrationStore
from xyt_testing.rigs import CAMERA, FakeRig

RUNNER = IdentificationRunner()
VERDICT = "not identifiable: the data cannot separate length and tau"


def _undetermined() -> Calibration:
    return Calibration(
        method="self", gamma=0.01, length=427e-6, tau=1.0, scale=CAMERA.scale,
        identifiability=VERDICT, extra={"identifiable": False},
    )  # fmt: skip


@pytest.fixture
def state(tmp_path):
    state = CalibrationState(CalibrationStore(tmp_path / "store"))
    state.activate(Calibration(method="none", scale=CAMERA.scale))
    return state


def test_the_gate_refuses_what_an_identification_found_undetermined():
    assert activation_refusal(_undetermined()) == f"refused to apply: {VERDICT}"
    ok = Calibration(method="self", gamma=0.0, length=1e-4, tau=0.0, identifiability="ok")
    assert activation_refusal(ok) == ""
    assert activation_refusal(Calibration(method="none", scale=1e-6)) == ""  # a scale only
    flagged = ok.with_updates(identifiability="poorly determined: tau", extra={})
    assert activation_refusal(flagged).startswith("refused to apply: poorly determined")


def test_activate_and_load_refuse_it_and_change_nothing(state, tmp_path):
    before = state.snapshot()
    stored = sorted(p.name for p in (tmp_path / "store").rglob("*"))
    with pytest.raises(NotDetermined, match=f"^refused to apply: {VERDICT}$"):
        state.activate(_undetermined())
    with pytest.raises(NotDetermined, match="^refused to apply: not identifiable"):
        state.activate(_undetermined(), "named.yaml")  # Load's path: a file named
    assert state.snapshot() == before
    assert sorted(p.name for p in (tmp_path / "store").rglob("*")) == stored
    # the stored calibration at start goes through the same gate
    state.store.active_path.write_text(calibration_yaml(_undetermined()))
    fresh = CalibrationState(CalibrationStore(tmp_path / "store"))
    with pytest.raises(NotDetermined, match="^refused to apply: not identifiable"):
        fresh.load()
    assert fresh.snapshot() == (None, "")


def test_a_self_calibration_with_no_theta_span_is_not_applied(state, tmp_path):
    """SelfCalibrate(theta_step=1e-12, poses=6, apply=True): identified, reported, refused."""
    (tmp_path / "sessions").mkdir()
    (tmp_path / "reports").mkdir()
    before = state.snapshot()
    session = CalibrationSession(
        "self", FakeRig(seed=1), state, RUNNER,
        sessions_dir=tmp_path / "sessions", reports_dir=tmp_path / "reports",
    )  # fmt: skip
    out = session.run(run_self, SelfRequest(poses=6, theta_step=1e-12, seed=1, apply=True))
    assert out.not_applied.startswith("refused to apply: not identifiable"), out.not_applied
    assert out.message.startswith(out.not_applied)
    assert out.saved_path == "" and state.snapshot() == before
    assert out.calibration.identifiability.startswith("not identifiable")
    assert state.latest["self"] is out.calibration  # remembered, as Identify does
    assert math.isfinite(out.calibration.length)
