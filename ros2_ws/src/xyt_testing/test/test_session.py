"""CalibrationSession and its runs against the synthetic rig (`xyt_testing.rigs`, no ROS)."""

import math
import threading

import numpy as np
import pytest
from xyt_core.protocol.rig import Cancelled, MoveFailed
from xyt_core.protocol.run_classical import ClassicalRequest, run_classical
from xyt_core.protocol.run_common import DESIGN_OPTIMAL, target_sigma_pairs
from xyt_core.protocol.run_scale import ScaleRequest, run_scale
from xyt_core.protocol.run_self import SelfRequest, run_self
from xyt_core.protocol.run_validate import ValidateRequest, run_validate
from xyt_core.protocol.session import CalibrationSession, IdentificationRunner, SessionEvents
from xyt_core.protocol.state import CalibrationNotes, CalibrationState, Refused
from xyt_core.records.calibration import Calibration, read_calibration
from xyt_core.records.dataset import read_dataset
from xyt_core.records.store import CalibrationStore
from xyt_testing.rigs import CAMERA, TRUE, BenchClockedRig, FakeRig

RUNNER = IdentificationRunner()


class Bag:
    """A recording hook: the metadata a session bag would get."""

    def __init__(self):
        self.metadata = {}

    def set_metadata(self, key, value):
        self.metadata[key] = value


class Events(SessionEvents):
    def __init__(self):
        self.samples = []
        self.fitted = None
        self.validated_points = None

    def sample(self, sequence, sample):
        self.samples.append((sequence, sample))

    def self_fitted(self, fixed_point_m, length, gamma):
        self.fitted = (fixed_point_m, length, gamma)

    def validated(self, points, frame, camera):
        self.validated_points = (points, frame)


@pytest.fixture
def bench(tmp_path):
    changes = []
    state = CalibrationState(CalibrationStore(tmp_path / "store"), lambda c, p: changes.append(p))
    (tmp_path / "sessions").mkdir()
    (tmp_path / "reports").mkdir()

    def session(sequence, rig, **kw):
        return CalibrationSession(
            sequence, rig, state, RUNNER,
            sessions_dir=tmp_path / "sessions", reports_dir=tmp_path / "reports", **kw,
        )  # fmt: skip

    return state, session, changes


def with_known_scale(state):
    state.activate(Calibration(method="none", scale=CAMERA.scale))


def test_scale_run_measures_lambda_keeps_the_dataset_and_activates(bench):
    state, session, changes = bench
    bag, events, progress = Bag(), Events(), []
    s = session("scale", FakeRig(seed=1), recording=bag, events=events, progress=progress.append)
    out = s.run(run_scale, ScaleRequest(apply=True))
    assert out.scale.scale == pytest.approx(CAMERA.scale, rel=5e-4)
    assert out.zeta == pytest.approx(CAMERA.zeta, abs=2e-3)
    data = read_dataset(out.dataset_path)
    assert len(data.x) == out.measurements == 21 == len(events.samples)
    assert bag.metadata["scale.repetitions"] == 5 and "scale.width_m" in bag.metadata
    assert progress[-1].fraction == 1.0 and progress[-1].measurements == 21
    # active and stored, with the X axis direction as the YAML has always kept it
    active, path = state.snapshot()
    assert changes == [path] and active.scale == out.scale.scale
    assert read_calibration(path).extra["x_axis_zeta"] == pytest.approx(out.zeta)
    assert CalibrationNotes.of(active).x_axis_zeta == pytest.approx(out.zeta)
    assert state.scale_jacobian is not None and state.servo_jacobian() is state.scale_jacobian


def test_self_run_identifies_the_truth_and_validates_the_model(bench):
    state, session, _ = bench
    with_known_scale(state)
    events, progress = Events(), []
    rig = FakeRig(seed=1)
    out = session("self", rig, events=events, progress=progress.append).run(
        run_self, SelfRequest(poses=36, theta_step=math.radians(10), seed=1, apply=True)
    )
    cal = out.calibration
    for name in ("gamma", "length", "tau"):
        assert abs(getattr(cal, name) - getattr(TRUE, name)) < 3 * cal.sigma(name), name
    assert out.collected == 36 and out.saved_path and state.active is cal
    assert {p.stage for p in progress} == {"servo", "identify"}
    assert any(math.isfinite(p.cost) for p in progress if p.stage == "identify")
    assert events.fitted is not None and events.fitted[1] == cal.length
    # validating the self model locates its robot frame in the image and activates that
    v = session("validate", rig, events=events).run(run_validate, ValidateRequest(cycles=3))
    assert v.frame == "robot" and v.summary.ap_max_m < 1e-6
    assert state.active.extra["frame_located"] == "0/180 deg rotation centre"
    assert state.active.zeta == pytest.approx(CAMERA.zeta, abs=3e-3)
    assert events.validated_points[1] == "robot"


def test_classical_run_without_apply_is_remembered_not_active(bench):
    state, session, _ = bench
    with_known_scale(state)
    active = state.active
    out = session("classical", FakeRig(seed=5)).run(
        run_classical, ClassicalRequest(measurements=200, seed=2)
    )
    assert out.collected == 200 and len(read_dataset(out.dataset_path).x) == 200
    assert abs(out.calibration.u0 - CAMERA.u0) < 3 * out.calibration.sigma("u0")
    assert state.active is active and state.latest["classical"] is out.calibration
    assert state.model("classical") is out.calibration


def test_refused_before_anything_is_collected(bench):
    state, session, _ = bench
    s = session("classical", FakeRig())
    with pytest.raises(Refused, match="lambda is unknown"):
        s.run(run_classical, ClassicalRequest(measurements=50))
    assert s.partial is None and s.dataset_path == ""
    with pytest.raises(Refused, match="no active self or classical"):
        session("validate", FakeRig()).run(run_validate, ValidateRequest())
    with pytest.raises(Refused, match="points_b"):
        ValidateRequest.from_lists("self", [1e-6, 2e-6], [1e-6], 3, 0.0)


def test_cancel_keeps_and_reports_what_was_collected(bench):
    state, session, _ = bench
    with_known_scale(state)
    rig = FakeRig(seed=8)
    rig.cancel_after = 7
    s = session("classical", rig)
    with pytest.raises(Cancelled) as err:
        s.run(run_classical, ClassicalRequest(measurements=50))
    kept = s.partial.collected
    assert s.partial.cancelled and 0 < kept < 7  # the unidirectional rig's approaches count
    assert str(err.value) == f"cancelled: {kept} samples kept in {s.partial.dataset_path}"
    assert len(read_dataset(s.partial.dataset_path).x) == kept


def test_a_driver_abort_keeps_the_partial_dataset(bench):
    state, session, _ = bench
    with_known_scale(state)
    rig = FakeRig(seed=8)
    rig.abort_move = 4
    s = session("classical", rig)
    with pytest.raises(MoveFailed, match=r"axis x stuck \(\d samples kept in .*\.csv\)"):
        s.run(run_classical, ClassicalRequest(measurements=50))
    kept = s.partial.collected
    assert not s.partial.cancelled and 0 < kept < 4
    assert len(read_dataset(s.partial.dataset_path).x) == kept


def test_cancel_during_identification_stops_the_de(bench):
    state, session, _ = bench
    with_known_scale(state)
    rig = FakeRig(seed=5)
    progress = []

    def on_progress(event):
        progress.append(event)
        if event.stage == "identify":
            rig.cancel_after = 0  # cancelled once the DE runs

    s = session("classical", rig, progress=on_progress)
    with pytest.raises(Cancelled, match="cancelled: 100 samples kept"):
        s.run(run_classical, ClassicalRequest(measurements=100))
    assert s.partial.collected == 100
    assert sum(p.stage == "identify" for p in progress) < 50  # stopped, not run to the end


def test_one_sequence_at_a_time(bench):
    state, _, _ = bench
    entered, release = threading.Event(), threading.Event()

    def hold():
        with state.running("SelfCalibrate"):
            entered.set()
            release.wait(30)

    worker = threading.Thread(target=hold)
    worker.start()
    assert entered.wait(30)
    with pytest.raises(Refused, match="SelfCalibrate is running"):
        with state.running("Validate"):
            pass
    release.set()
    worker.join(30)
    with state.running("Validate"):
        assert state.busy == "Validate"
    assert state.busy is None


def test_notes_read_only_finite_values():
    cal = Calibration(method="self", gamma=0.0, length=1e-4, tau=0.0,
                      extra={"x_axis_zeta": "nan", "fixed_point_m": [1e-4, "x"]})  # fmt: skip
    notes = CalibrationNotes.of(cal)
    assert notes.x_axis_zeta is None and notes.fixed_point_m is None
    good = CalibrationNotes.of(cal.with_updates(extra={"fixed_point_m": [1e-4, 2e-4]}))
    assert good.fixed_point_m == (1e-4, 2e-4)
    assert good.extra() == {"fixed_point_m": [1e-4, 2e-4]}
    assert np.isfinite(TRUE.length)


# -- designed runs, the one-step servo, bench time -------------------------------------------


def with_prior(state):
    """An active calibration a little off the truth, with the image relation: the prior."""
    state.activate(Calibration(
        method="classical", gamma=TRUE.gamma + 1e-3, length=TRUE.length + 0.5e-6,
        tau=TRUE.tau + 5e-3, scale=CAMERA.scale, zeta=CAMERA.zeta + 1e-3, u0=CAMERA.u0 + 2.0,
        v0=CAMERA.v0 - 1.0,
    ))  # fmt: skip


def test_designed_self_run_uses_the_one_step_servo_and_recovers_the_truth(bench):
    state, session, _ = bench
    with_prior(state)
    rig, events = BenchClockedRig(seed=3), []

    def progress(e):
        events.append((e, rig.moves))

    out = session("self", rig, progress=progress).run(
        run_self, SelfRequest(poses=24, design=DESIGN_OPTIMAL, seed=2)
    )
    first, moves_then = events[0]
    assert first.stage == "design" and moves_then == 0
    assert dict(first.predicted) == out.bench.predicted_sigma
    assert set(out.bench.predicted_sigma) == {"gamma", "length", "tau"}
    cal = out.calibration
    for name in ("gamma", "length", "tau"):
        assert abs(getattr(cal, name) - getattr(TRUE, name)) < 3 * cal.sigma(name), name
    assert out.collected == 24 and out.bench.frames == rig.frames
    assert out.bench.frames_per_pose <= 2.0
    assert 0 < out.bench.bench_s < 2 * out.bench.predicted_bench_s
    assert read_dataset(out.dataset_path).metadata["servo"] == "one-step"


def test_unreachable_target_sigma_is_refused_before_any_motion(bench):
    state, session, _ = bench
    with_prior(state)
    rig = BenchClockedRig()
    s = session("self", rig)
    request = SelfRequest(design=DESIGN_OPTIMAL, target_sigma=(("length", 1e-12),))
    with pytest.raises(Refused, match="best achievable") as refused:
        s.run(run_self, request)
    assert "length" in str(refused.value)
    assert rig.moves == 0 and s.dataset_path == "" and s.partial is None


def test_a_sigma_the_camera_rate_excludes_is_refused_as_such(bench):
    # the paper protocol's sigma within 60 bench s: 451 camera frames cannot reach tau
    from xyt_core.design.optimal import paper_classical_design
    from xyt_core.model.kinematics import KinematicParameters

    state, session, _ = bench
    with_prior(state)
    preset = paper_classical_design(KinematicParameters(TRUE.gamma, TRUE.length, TRUE.tau), CAMERA)
    rig = BenchClockedRig()
    request = ClassicalRequest(
        design=DESIGN_OPTIMAL, max_bench_s=60.0, target_sigma=tuple(preset.sigma.items())
    )
    with pytest.raises(Refused, match=r"^no design within 60 bench s can \(") as refused:
        session("classical", rig).run(run_classical, request)
    assert "tau >=" in str(refused.value) and "best achievable sigma" in str(refused.value)
    assert rig.moves == 0


def test_design_requests_that_cannot_run_are_refused(bench):
    state, session, _ = bench
    with pytest.raises(Refused, match="needs an active calibration"):
        session("self", FakeRig()).run(run_self, SelfRequest(design=DESIGN_OPTIMAL))
    with_prior(state)
    with pytest.raises(Refused, match="design must be"):
        session("self", FakeRig()).run(run_self, SelfRequest(design="fastest"))
    with pytest.raises(Refused, match="need design 'optimal'"):
        session("classical", FakeRig()).run(run_classical, ClassicalRequest(max_bench_s=10.0))
    with pytest.raises(Refused, match="unknown parameters"):
        session("self", FakeRig()).run(
            run_self, SelfRequest(design=DESIGN_OPTIMAL, target_sigma=(("zeta", 1e-4),))
        )
    with pytest.raises(Refused, match="2 target_sigma_names but 1"):
        target_sigma_pairs(["gamma", "tau"], [1e-4])


def test_a_designed_classical_run_with_the_extended_model_spreads_theta_for_it(bench):
    """With error_model "extended" the design keeps at least MIN_EXTENDED_THETAS distinct Θ,
    so the extended model is identified: a 90 bench s design chose 3 Θ levels, and the
    commissioning's classical model stayed plain with a note in extra."""
    import numpy as np
    from xyt_core.identification.extended_basis import MIN_EXTENDED_THETAS
    from xyt_core.protocol.session import SessionSettings
    from xyt_core.records.dataset import read_dataset

    def thetas(outcome):
        return len(np.unique(read_dataset(outcome.dataset_path).theta))

    state, session, _ = bench
    with_prior(state)
    request = ClassicalRequest(design=DESIGN_OPTIMAL, max_bench_s=30.0, seed=1)
    plain = session("classical", BenchClockedRig(seed=4)).run(run_classical, request)
    assert thetas(plain) < MIN_EXTENDED_THETAS  # the plain design's few
    extended = session(
        "classical", BenchClockedRig(seed=4), settings=SessionSettings(error_model="extended")
    ).run(run_classical, request)
    assert thetas(extended) >= MIN_EXTENDED_THETAS
    cal = extended.calibration
    assert cal.extended() is not None, cal.extra.get("extended_model_note")
    assert 0 < extended.bench.predicted_bench_s <= 30.0


def test_designed_classical_run_within_a_bench_time_budget(bench):
    state, session, _ = bench
    with_prior(state)
    rig = BenchClockedRig(seed=4)
    out = session("classical", rig).run(
        run_classical, ClassicalRequest(design=DESIGN_OPTIMAL, max_bench_s=15.0, seed=1)
    )
    record = out.bench
    assert 0 < record.predicted_bench_s <= 15.0 and out.collected == rig.frames == record.frames
    assert record.frames_per_pose == 1.0 and 0 < record.bench_s < 2 * record.predicted_bench_s
    cal = out.calibration
    for name in ("gamma", "length", "tau"):
        assert abs(getattr(cal, name) - getattr(TRUE, name)) < 3 * cal.sigma(name), name
    for name in ("zeta", "u0", "v0"):
        assert abs(getattr(cal, name) - getattr(CAMERA, name)) < 3 * cal.sigma(name), name
