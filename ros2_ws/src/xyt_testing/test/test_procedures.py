"""Collection procedures against a synthetic rig (kinematics + camera model, no ROS)."""

import math

import numpy as np
import pytest
from xyt_core.identification.solver import identify_classical, identify_self_calibration
from xyt_core.model.kinematics import CameraParameters, JointLimits, KinematicParameters
from xyt_core.protocol.procedures import (
    collect_classical,
    collect_scale,
    collect_validation,
    jacobian_from_increments,
    locate_frame,
    measure_noise_floor,
)
from xyt_core.protocol.rig import (
    Cancelled,
    MoveFailed,
    ProcedureError,
    Recorder,
    SphereLost,
    UnidirectionalRig,
    Unreachable,
)
from xyt_core.protocol.self_collection import collect_self_calibration
from xyt_core.protocol.sequences import (
    RobotFrameProbe,
    ScalePath,
    ValidationPlan,
    classical_poses,
    scale_from_path,
    self_calibration_poses,
)
from xyt_core.protocol.servo import image_jacobian, jacobian_to_text, servoed_joints
from xyt_testing.rigs import CAMERA, CENTRE, TRUE, FakeRig


def recorder(sequence="test"):
    rows = []
    return Recorder(sequence, rows.append), rows


def test_scale_path_gives_lambda_and_the_image_jacobian():
    rig = FakeRig(seed=1)
    rec, rows = recorder("scale")
    path = ScalePath.centred(300e-6, 210e-6)
    got = collect_scale(rig, path, rec)
    assert len(rows) == len(path) == 21
    assert all(r["has_centroid"] for r in rows)
    result = scale_from_path(got.joints, got.pixels)
    assert result.scale == pytest.approx(CAMERA.scale, rel=5e-4)
    jac = jacobian_from_increments(np.array(got.joints), np.array(got.pixels))
    true_jac = image_jacobian(CAMERA.scale, CAMERA.zeta, TRUE.gamma)
    np.testing.assert_allclose(jac, true_jac, atol=0.002 * np.abs(true_jac).max())


def test_self_calibration_poses_identify_the_truth_within_3_sigma():
    # Backlash of 0.2 um: without a unidirectional approach tau is biased by ~4 sigma.
    rig = FakeRig(seed=1, backlash=0.2e-6, position_sigma=0.1e-6)
    rec, rows = recorder("self")
    thetas = self_calibration_poses()
    got = collect_self_calibration(
        UnidirectionalRig(rig), thetas, CENTRE, (300e-6, 210e-6), rec,
        jacobian=image_jacobian(CAMERA.scale, CAMERA.zeta),
    )  # fmt: skip
    assert len(got) == len(rows) == 72 and not got.failed
    # the recorded frames follow a fresh approach: off target by the positioning
    # noise (0.1 um ~ 0.1 px), not by the servo's tolerance, and corrected below
    assert max(got.servo_error) <= 1.0
    assert np.mean(got.iterations) <= 3
    assert rows[5]["pose"] == 5 and not math.isnan(rows[5]["servo_error"])
    meta = {
        "target_u_px": str(CENTRE[0]),
        "target_v_px": str(CENTRE[1]),
        "servo_jacobian_px_per_m": jacobian_to_text(image_jacobian(CAMERA.scale, CAMERA.zeta)),
    }
    x, y, how = servoed_joints(got.x, got.y, got.u, got.v, meta)
    assert "corrected" in how
    result = identify_self_calibration(x, y, np.array(got.theta))
    for name in ("gamma", "length", "tau"):
        true = getattr(TRUE, name)
        sigma = result.std_dev[result.names.index(name)]
        assert abs(result.value(name) - true) < 3 * sigma, name


def test_self_calibration_without_jacobian_probes_once():
    rig = FakeRig(seed=3)
    rec, rows = recorder("self")
    got = collect_self_calibration(rig, self_calibration_poses(6), CENTRE, (300e-6, 210e-6), rec)
    assert len(got) == 6
    assert got.iterations[0] >= 4  # two probes, then servo steps
    assert max(got.iterations[1:]) <= 4  # the estimate is reused
    assert got.jacobian is not None


def test_sphere_out_of_view_at_start_is_reported():
    rig = FakeRig()
    rec, rows = recorder("self")
    with pytest.raises(SphereLost, match="touches border"):
        collect_self_calibration(rig, self_calibration_poses(3), CENTRE, (0.0, 0.0), rec)
    assert rows == []


def test_servo_failures_are_reported_not_kept():
    rig = FakeRig(seed=4, centroid_sigma=1.0)  # noise far above the tolerance
    rec, rows = recorder("self")
    with pytest.raises(ProcedureError, match=r"visual servo failed at 2 of \d+ poses"):
        collect_self_calibration(
            rig, self_calibration_poses(10), CENTRE, (300e-6, 210e-6), rec,
            jacobian=image_jacobian(CAMERA.scale, CAMERA.zeta), reseat=False,
        )  # fmt: skip
    # Poses that converged are kept; the failed ones are not.
    assert all(r["servo_error"] <= 0.3 for r in rows)


def test_reseated_pose_is_recorded_after_a_fresh_approach_and_a_lost_one_fails():
    jac = image_jacobian(CAMERA.scale, CAMERA.zeta)
    rig = FakeRig(seed=2, position_sigma=0.1e-6)
    uni = UnidirectionalRig(rig)
    rec, rows = recorder("self")
    got = collect_self_calibration(uni, self_calibration_poses(4), CENTRE, (300e-6, 210e-6),
                                   rec, jacobian=jac)  # fmt: skip
    plain = FakeRig(seed=2, position_sigma=0.1e-6)
    collect_self_calibration(
        UnidirectionalRig(plain),
        self_calibration_poses(4),
        CENTRE,
        (300e-6, 210e-6),
        recorder("self")[0],
        jacobian=jac,
        reseat=False,
    )
    # two more moves per pose (from below, then onto the Newton target) and one more frame
    assert rig.moves >= plain.moves + 2 * 4 and rig.frames >= plain.frames + 4
    assert [r["x"] for r in rows] == got.x  # the re-seated joints are the recorded ones

    class Slipping(FakeRig):  # the tool slips by 20 px whenever it is re-seated
        def move(self, x, y, theta):
            joints = super().move(x, y, theta)
            if getattr(self, "approaching", False):
                self.q[0] += 20 * CAMERA.scale
            return joints

    slip = Slipping(seed=2)
    uni = UnidirectionalRig(slip)
    original = uni.approach

    def approach(*a):
        slip.approaching = True
        try:
            return original(*a)
        finally:
            slip.approaching = False

    uni.approach = approach
    with pytest.raises(ProcedureError, match="re-seated .* px off the target"):
        collect_self_calibration(uni, self_calibration_poses(4), CENTRE, (300e-6, 210e-6),
                                 recorder("self")[0], jacobian=jac)  # fmt: skip


def test_classical_measurements_identify_the_truth_within_3_sigma():
    rig = FakeRig(seed=5)
    rec, rows = recorder("classical")
    poses = classical_poses(measurements=300)
    got = collect_classical(rig, poses, rec)
    assert len(rows) == 300
    assert {r["pose"] for r in rows} == {0, 1, 2, 3, 4}
    result = identify_classical(
        *(np.array(a) for a in (got.x, got.y, got.theta, got.u, got.v)), scale=CAMERA.scale
    )
    truth = {"gamma": TRUE.gamma, "length": TRUE.length, "tau": TRUE.tau,
             "zeta": CAMERA.zeta, "u0": CAMERA.u0, "v0": CAMERA.v0}  # fmt: skip
    for name, true in truth.items():
        sigma = result.std_dev[result.names.index(name)]
        assert abs(result.value(name) - true) < 3 * sigma, name


def test_unreachable_classical_pose_is_refused_before_moving():
    rig = FakeRig()
    rec, _ = recorder()
    limits = JointLimits(0.0, 400e-6, 0.0, 400e-6, -7.0, 7.0)
    with pytest.raises(Unreachable, match="X joint"):
        collect_classical(rig, classical_poses(measurements=50), rec, limits=limits)
    assert rig.moves == 0


def test_robot_frame_and_self_model_validation():
    rig = FakeRig(seed=6, centroid_sigma=0.02)
    rec, rows = recorder("validate")
    probe = RobotFrameProbe(x=309e-6, y=212e-6, dx=100e-6)
    frame = locate_frame(rig, probe, TRUE.gamma, CAMERA.scale, rec)
    # zeta from a 100 um X move: ~0.7 mrad for 0.05 um positioning noise, and w0 is
    # extrapolated ~400 px from the probe through it.
    assert frame.zeta == pytest.approx(CAMERA.zeta, abs=2e-3)
    assert frame.u0 == pytest.approx(CAMERA.u0, abs=0.8)
    assert frame.v0 == pytest.approx(CAMERA.v0, abs=0.8)
    given = locate_frame(rig, probe, TRUE.gamma, CAMERA.scale, rec, zeta=CAMERA.zeta)
    assert given.zeta == CAMERA.zeta
    assert given.u0 == pytest.approx(CAMERA.u0, abs=0.3)
    located = CameraParameters(CAMERA.scale, frame.zeta, frame.u0, frame.v0)
    plan = ValidationPlan.paper("self", cycles=4)
    got = collect_validation(rig, plan, TRUE, located, rec)
    assert len(rows) == 8 + 20
    assert rig.moves == 8 + 40  # approach + point
    for target, attained in zip(plan.points, got.attained, strict=True):
        err = np.array(attained) - np.array(target)
        assert np.abs(err).max() < 0.6e-6


def test_classical_model_validation_in_the_image():
    rig = FakeRig(seed=7)
    rec, rows = recorder("validate")
    plan = ValidationPlan.paper("classical", cycles=3)
    got = collect_validation(rig, plan, TRUE, CAMERA, rec)
    for target, attained in zip(plan.points, got.attained, strict=True):
        assert np.abs(np.array(attained) - np.array(target)).max() < 0.5


def test_unreachable_test_point_names_it():
    rig = FakeRig()
    rec, rows = recorder("validate")
    plan = ValidationPlan("robot", ((200e-6, 150e-6), (9e-3, 0.0)), cycles=2)
    limits = JointLimits(-7.5e-3, 7.5e-3, -7.5e-3, 7.5e-3, -7.0, 7.0)
    with pytest.raises(Unreachable, match=r"P2 \(9000.0, 0.0\) um is unreachable: X joint"):
        collect_validation(rig, plan, TRUE, CAMERA, rec, limits=limits)
    assert rig.moves == 0 and rows == []


def test_cancel_keeps_what_was_collected():
    rig = FakeRig(seed=8)
    rig.cancel_after = 7
    rec, rows = recorder("classical")
    with pytest.raises(Cancelled):
        collect_classical(rig, classical_poses(measurements=50), rec)
    assert len(rows) == 7


def test_driver_abort_and_vision_timeout_propagate():
    rig = FakeRig()
    rig.abort_move = 3
    rec, rows = recorder("scale")
    with pytest.raises(MoveFailed, match="stuck"):
        collect_scale(rig, ScalePath.centred(300e-6, 210e-6), rec)
    assert len(rows) == 3
    rig = FakeRig()
    rig.vision_dead = True
    from xyt_core.protocol.rig import VisionTimeout

    with pytest.raises(VisionTimeout, match="no centroid"):
        collect_scale(rig, ScalePath.centred(300e-6, 210e-6), rec)


def test_unidirectional_rig_always_ends_moving_up():
    rig = FakeRig(backlash=1e-6, position_sigma=0.0)
    uni = UnidirectionalRig(rig, margin=5e-6)
    targets = [(100e-6, 100e-6), (90e-6, 120e-6), (95e-6, 110e-6), (80e-6, 80e-6)]
    readings = []
    for x, y in targets:
        uni.move(x, y, 0.0)
        assert list(rig.direction) == [1.0, 1.0]
        readings.append(rig.reading()[:2])
        # The platform sits the same half backlash below every target.
        assert rig.q[:2] == pytest.approx(np.array([x, y]) - 0.5e-6, abs=1e-12)
    assert np.array(readings) == pytest.approx(np.array(targets), abs=1e-12)
    assert uni.extra_moves == 4  # first move, and every move with a decreasing axis


def test_unidirectional_rig_keeps_the_target_for_a_quantised_reading():
    rig = FakeRig(position_sigma=0.0)
    uni = UnidirectionalRig(rig, margin=5e-6)
    uni.move(100e-6, 100e-6, 0.0)
    moves = rig.moves
    uni.move(100e-6 - 3e-9, 100e-6 + 2e-9, 0.5)  # a reading 3 nm below the target
    assert rig.moves == moves + 1 and uni.extra_moves == 1  # no pre-move this time
    assert rig.q[:2] == pytest.approx([100e-6, 100e-6], abs=1e-15)


def _one_step(rig, prior, camera, poses=72):
    from xyt_core.protocol.servo import PosePredictor

    rec, rows = recorder("self")
    predictor = PosePredictor(prior, camera, *CENTRE)
    got = collect_self_calibration(
        UnidirectionalRig(rig), self_calibration_poses(poses), CENTRE, (0.0, 0.0), rec,
        predictor=predictor,
    )  # fmt: skip
    return got, rows


def test_one_step_servo_needs_one_frame_per_pose_and_identifies_the_truth():
    # prior = last calibration (the truth); backlash and 0.1 um repeatability as above
    rig = FakeRig(seed=1, backlash=0.2e-6, position_sigma=0.1e-6)
    got, rows = _one_step(rig, TRUE, CAMERA)
    assert len(got) == len(rows) == 72 and not got.failed
    assert max(got.frames) <= 2 and got.frames_per_pose <= 1.05
    assert rig.frames == sum(got.frames)
    meta = {
        "target_u_px": str(CENTRE[0]),
        "target_v_px": str(CENTRE[1]),
        "servo_jacobian_px_per_m": jacobian_to_text(got.jacobian),
    }
    x, y, how = servoed_joints(got.x, got.y, got.u, got.v, meta)
    assert "corrected" in how
    result = identify_self_calibration(x, y, np.array(got.theta))
    for name in ("gamma", "length", "tau"):
        true = getattr(TRUE, name)
        sigma = result.std_dev[result.names.index(name)]
        assert abs(result.value(name) - true) < 3 * sigma, name


def test_one_step_servo_from_a_nominal_prior_learns_within_three_poses():
    rig = FakeRig(seed=2, backlash=0.2e-6, position_sigma=0.1e-6)
    nominal = KinematicParameters(gamma=0.0, length=80e-6, tau=4.41)
    camera = CameraParameters(CAMERA.scale, CAMERA.zeta, CAMERA.u0 + 5.0, CAMERA.v0 - 3.0)
    got, _ = _one_step(rig, nominal, camera)
    assert len(got) == 72 and not got.failed
    assert max(got.frames[3:]) <= 2 and got.frames_per_pose <= 1.1
    assert max(got.frames[:3]) <= 3


def test_one_step_servo_that_cannot_reach_the_target_fails_the_pose():
    rig = FakeRig(seed=4, centroid_sigma=3.0)  # every frame is ~4 px off
    rec, rows = recorder("self")
    from xyt_core.protocol.servo import PosePredictor, ServoConfig

    with pytest.raises(ProcedureError, match="one-step servo still .* after 4 frames"):
        collect_self_calibration(
            rig, self_calibration_poses(10), CENTRE, (0.0, 0.0), rec,
            servo=ServoConfig(max_iterations=4), predictor=PosePredictor(TRUE, CAMERA, *CENTRE),
        )  # fmt: skip


def test_frames_per_pose_of_the_iterative_servo_count_the_reseat():
    rig = FakeRig(seed=2, position_sigma=0.1e-6)
    rec, rows = recorder("self")
    got = collect_self_calibration(
        UnidirectionalRig(rig), self_calibration_poses(6), CENTRE, (300e-6, 210e-6), rec,
        jacobian=image_jacobian(CAMERA.scale, CAMERA.zeta),
    )  # fmt: skip
    assert got.frames == [i + 1 for i in got.iterations]
    assert sum(got.frames) == rig.frames


# -- the centroid's noise, measured at rest --------------------------------------------------


def test_noise_floor_measures_the_cameras_noise_not_the_stages_repeatability():
    # the stage's end-of-move scatter (0.5 um ~ 0.5 px) is 10x the camera's: a floor that
    # moved between frames would read ~0.5 px
    rig = FakeRig(seed=11, position_sigma=0.5e-6, centroid_sigma=0.05)
    floor = measure_noise_floor(rig, 300e-6, 210e-6, 0.0, frames=200)
    assert rig.moves == 1 and rig.frames == 200 and len(floor.pixels) == 200
    # successive differences of 200 frames: SE ~ sqrt(3 / 1600) = 4.3 %
    assert floor.sigma_px == pytest.approx(0.05, rel=0.15)


def test_noise_floor_is_cancellable_and_says_where_the_sphere_was_lost():
    rig = FakeRig(seed=12)
    rig.cancel_after = 1  # cancelled once the first move is made
    with pytest.raises(Cancelled):
        measure_noise_floor(rig, 300e-6, 210e-6, 0.0, frames=5)
    with pytest.raises(SphereLost, match="centroid noise"):
        measure_noise_floor(FakeRig(seed=13), 5e-3, 5e-3, 0.0, frames=5)  # out of view
