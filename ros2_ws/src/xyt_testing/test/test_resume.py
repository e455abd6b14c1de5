"""Resuming an interrupted self-calibration from its dataset (xyt_core.resume)."""

from __future__ import annotations

import numpy as np
import pytest
from xyt_core.identification.solver import identify_self_calibration
from xyt_core.protocol.resume import ResumeError, plan_classical_resume, plan_self_resume
from xyt_core.protocol.rig import MoveFailed, Recorder, UnidirectionalRig
from xyt_core.protocol.self_collection import collect_self_calibration
from xyt_core.protocol.sequences import self_calibration_poses
from xyt_core.protocol.servo import image_jacobian, jacobian_to_text, servoed_joints
from xyt_core.records.dataset import DatasetWriter, read_dataset
from xyt_testing.rigs import CAMERA, CENTRE, TRUE, FakeRig

START = (300e-6, 210e-6)
JAC = image_jacobian(CAMERA.scale, CAMERA.zeta)
META = {
    "target_u_px": str(CENTRE[0]),
    "target_v_px": str(CENTRE[1]),
    "servo_jacobian_px_per_m": jacobian_to_text(JAC),
}


class BreaksAfter(FakeRig):
    """A rig whose driver goes away after `moves` moves (as a crash or a lost port would)."""

    def __init__(self, moves: int, **kw):
        super().__init__(**kw)
        self.limit = moves

    def move(self, x, y, theta):
        if self.moves >= self.limit:
            raise MoveFailed("the driver went away")
        return super().move(x, y, theta)


def _writer_recorder(path):
    writer = DatasetWriter(path, sequence="self", metadata=META)

    def sink(s):
        writer.append(
            pose=s["pose"], x=s["x"], y=s["y"], theta=s["theta"], u=s["u"], v=s["v"],
            servo_error=s["servo_error"], cycle=s["cycle"],
        )  # fmt: skip

    return writer, Recorder("self", sink)


def _identify(x, y, theta, u, v):
    xs, ys, _ = servoed_joints(np.asarray(x), np.asarray(y), np.asarray(u), np.asarray(v), META)
    return identify_self_calibration(xs, ys, np.asarray(theta), seed=2)


def test_a_resumed_self_calibration_collects_only_the_rest_and_equals_a_whole_run(tmp_path):
    thetas = self_calibration_poses(24)
    whole_writer, whole_rec = _writer_recorder(tmp_path / "whole.csv")
    whole = collect_self_calibration(
        UnidirectionalRig(FakeRig(seed=8, position_sigma=0.1e-6)), thetas, CENTRE, START,
        whole_rec, jacobian=JAC,
    )  # fmt: skip
    whole_writer.close()
    full = _identify(whole.x, whole.y, whole.theta, whole.u, whole.v)

    broken = BreaksAfter(40, seed=9, position_sigma=0.1e-6)
    writer, rec = _writer_recorder(tmp_path / "interrupted.csv")
    with pytest.raises(MoveFailed):
        collect_self_calibration(
            UnidirectionalRig(broken), thetas, CENTRE, START, rec, jacobian=JAC
        )
    writer.close()
    data = read_dataset(tmp_path / "interrupted.csv")
    plan = plan_self_resume(data, thetas, CENTRE)
    assert 0 < plan.collected < len(thetas)
    assert plan.collected + len(plan.remaining) == len(thetas)
    assert plan.start == (data.x[-1], data.y[-1])

    rig = FakeRig(seed=10, position_sigma=0.1e-6, start=(plan.start[0], plan.start[1], 0.0))
    rest_rec = Recorder("self")
    rest = collect_self_calibration(
        UnidirectionalRig(rig), [thetas[i] for i in plan.remaining], CENTRE, plan.start,
        rest_rec, jacobian=JAC,
    )  # fmt: skip
    assert len(rest) == len(plan.remaining)  # nothing collected twice
    cat = [np.concatenate([a, np.asarray(b)]) for a, b in (
        (plan.done.x, rest.x), (plan.done.y, rest.y), (plan.done.theta, rest.theta),
        (plan.done.u, rest.u), (plan.done.v, rest.v),
    )]  # fmt: skip
    resumed = _identify(*cat)
    for name in ("gamma", "length", "tau"):
        i = full.names.index(name)
        sigma = np.hypot(full.std_dev[i], resumed.std_dev[i])
        assert abs(resumed.value(name) - full.value(name)) < 3 * sigma, name
        assert abs(resumed.value(name) - getattr(TRUE, name)) < 3 * resumed.std_dev[i], name


def test_a_dataset_for_another_target_or_sequence_is_refused(tmp_path):
    thetas = self_calibration_poses(6)
    writer, rec = _writer_recorder(tmp_path / "d.csv")
    collect_self_calibration(FakeRig(seed=3), thetas[:3], CENTRE, START, rec, jacobian=JAC)
    writer.close()
    data = read_dataset(tmp_path / "d.csv")
    with pytest.raises(ResumeError, match="not on this circle"):
        plan_self_resume(data, thetas, (CENTRE[0] + 5.0, CENTRE[1]))
    with pytest.raises(ResumeError, match="none of the dataset"):
        plan_self_resume(data, [t + 0.01 for t in thetas], CENTRE)
    done = plan_self_resume(data, thetas, CENTRE)
    assert done.remaining == (3, 4, 5)
    # a self-calibration dataset holds no classical measurement: all of it remains
    fresh = plan_classical_resume(data, [(0, 0), (0, 1)])
    assert fresh.collected == 0 and fresh.remaining == (0, 1) and fresh.start is None


# -- a run resumed on a session (session_runs), and what is refused --------------------------


@pytest.fixture
def bench(tmp_path):
    from xyt_core.protocol.session import CalibrationSession, IdentificationRunner
    from xyt_core.protocol.state import CalibrationState
    from xyt_core.records.calibration import Calibration
    from xyt_core.records.store import CalibrationStore

    state = CalibrationState(CalibrationStore(tmp_path / "store"), lambda c, p: None)
    state.activate(Calibration(method="none", scale=CAMERA.scale))
    state.scale_jacobian = JAC  # as after a scale run: every run corrects its servo residuals
    (tmp_path / "sessions").mkdir()
    (tmp_path / "reports").mkdir()
    runner = IdentificationRunner()

    def session(sequence, rig):
        return CalibrationSession(
            sequence, rig, state, runner,
            sessions_dir=tmp_path / "sessions", reports_dir=tmp_path / "reports",
        )  # fmt: skip

    yield session
    runner.shutdown()


def _interrupted(session, sequence, run, request, after):
    """A run whose driver fails at move `after`: its partial dataset."""
    rig = FakeRig(seed=21)
    rig.abort_move = after
    s = session(sequence, rig)
    with pytest.raises(MoveFailed):
        s.run(run, request)
    return read_dataset(s.partial.dataset_path)


def test_a_resumed_self_run_copies_the_kept_poses_and_collects_only_the_rest(bench):
    from dataclasses import replace

    from xyt_core.protocol.run_self import SelfRequest, run_self

    request = SelfRequest(poses=24, theta_step=np.radians(15.0), seed=1)
    thetas = self_calibration_poses(24, np.radians(15.0))
    # λ and ζ known, no model: the one-step servo from the circle fitted on line, about a
    # move per pose after the first two; the resumed run learns the kept poses first
    partial = _interrupted(bench, "self", run_self, request, after=12)
    assert 0 < len(partial) < 24
    rig = FakeRig(seed=22)
    out = bench("self", rig).run(run_self, replace(request, resume=partial))
    assert out.resumed == len(partial) and out.collected == 24
    data = read_dataset(out.dataset_path)
    # the kept rows first, as they were; then each remaining planned Θ exactly once
    assert np.array_equal(data.x[: len(partial)], partial.x)
    assert np.array_equal(data.u[: len(partial)], partial.u)
    assert np.allclose(np.sort(data.theta), thetas, atol=1e-9)
    assert list(data.pose) == list(partial.pose) + [
        i for i in range(24) if i not in set(partial.pose)
    ]
    assert data.metadata["resumed_samples"] == str(len(partial))
    # the uninterrupted run: the same rig (seed) as the interrupted one, so the kept
    # poses are the same samples; only the resumed poses' noise differs
    whole = bench("self", FakeRig(seed=21)).run(run_self, request).calibration
    cal = out.calibration
    for name in ("gamma", "length", "tau"):
        # the resumed poses' noise is their own: equal to the uninterrupted run within
        # 3 combined sigma (printed: the difference in sigma), and to the truth within 3 sigma
        sigma = np.hypot(cal.sigma(name), whole.sigma(name))
        diff = getattr(cal, name) - getattr(whole, name)
        print(f"{name}: resumed - uninterrupted = {diff / whole.sigma(name):+.2f} sigma")
        assert abs(diff) < 3 * sigma, name
        assert abs(getattr(cal, name) - getattr(TRUE, name)) < 3 * cal.sigma(name), name


def test_a_resumed_classical_run_measures_only_the_rest(bench):
    from dataclasses import replace

    from xyt_core.protocol.run_classical import ClassicalRequest, run_classical

    request = ClassicalRequest(measurements=120, seed=2)
    partial = _interrupted(bench, "classical", run_classical, request, after=50)
    assert 0 < len(partial) < 120
    out = bench("classical", FakeRig(seed=23)).run(run_classical, replace(request, resume=partial))
    assert out.resumed == len(partial) and out.collected == 120
    data = read_dataset(out.dataset_path)
    places = list(zip(data.pose, data.cycle, strict=True))
    assert len(set(places)) == 120  # every planned place exactly once
    assert abs(out.calibration.u0 - CAMERA.u0) < 3 * out.calibration.sigma("u0")


def test_what_cannot_be_resumed_is_refused_before_anything_moves(bench):
    from dataclasses import replace

    from xyt_core.protocol.run_classical import ClassicalRequest, run_classical
    from xyt_core.protocol.run_self import SelfRequest, run_self
    from xyt_core.protocol.state import Refused

    self_req = SelfRequest(poses=12, theta_step=np.radians(30.0))
    classical_req = ClassicalRequest(measurements=60)
    self_data = _interrupted(bench, "self", run_self, self_req, after=20)
    classical_data = _interrupted(bench, "classical", run_classical, classical_req, after=20)
    cases = [
        (run_self, replace(self_req, resume=classical_data), "holds no self samples"),
        (run_self, replace(self_req, target=(CENTRE[0] + 4, CENTRE[1]), resume=self_data),
         "not on this circle"),
        (run_self, replace(self_req, poses=6, theta_step=np.radians(60.0), resume=self_data),
         "are not in the planned sequence"),
        (run_classical, replace(classical_req, resume=self_data), "holds no classical"),
        (run_classical, replace(classical_req, measurements=90, resume=classical_data),
         "not at the planned trajectory's pose"),
    ]  # fmt: skip
    for run, request, reason in cases:
        rig = FakeRig(seed=5)
        s = bench(run.__name__, rig)
        with pytest.raises(Refused, match=reason):
            s.run(run, request)
        assert rig.moves == 0 and s.dataset_path == "", reason
    done = bench("self", FakeRig(seed=6)).run(run_self, self_req)
    with pytest.raises(Refused, match="nothing to resume: the dataset already holds all 12"):
        bench("self", FakeRig()).run(run_self, replace(self_req, resume=read_dataset(
            done.dataset_path)))  # fmt: skip


def test_the_resume_dataset_is_read_inside_the_data_roots_only(tmp_path):
    import os

    from xyt_core.protocol.resume import read_resume_dataset
    from xyt_core.records.data_roots import DataRoots

    sessions = tmp_path / "sessions"
    sessions.mkdir()
    roots = DataRoots({"store": tmp_path / "store", "sessions": sessions}, create=True)
    writer, rec = _writer_recorder(sessions / "ok.csv")
    collect_self_calibration(FakeRig(seed=3), self_calibration_poses(6)[:2], CENTRE, START, rec,
                             jacobian=JAC)  # fmt: skip
    writer.close()
    assert len(read_resume_dataset(roots, "ok.csv")) == 2  # relative: in the sessions root
    (tmp_path / "outside.csv").write_text((sessions / "ok.csv").read_text())
    (sessions / "bad.csv").write_text("index,x_m\n0,zz\n1,2\n")
    os.mkfifo(sessions / "fifo.csv")
    for requested, reason in (
        (str(tmp_path / "outside.csv"), "outside the data roots"),
        ("../outside.csv", "outside the data roots"),
        ("missing.csv", "not found|no such file"),
        ("fifo.csv", "not a regular file|FIFO"),
        ("bad.csv", "bad.csv"),
    ):
        with pytest.raises(ResumeError, match=reason):
            read_resume_dataset(roots, requested)
