"""Pipelined collection against a fake rig on a simulated clock: no idle waits, the next
move goes out while the last frame's centroid is found.

`xyt_testing.rigs.ClockedRig` keeps a clock: a move takes its travel, settling and the
driver's round trip; the camera takes a frame every `FRAME` s, its centroid arrives
`VISION` s later (the module says more). Here beside the rig, not in xyt_core's tests:
a package's tests use only packages below it, and xyt_testing is above xyt_core.
"""

import math

import numpy as np
import pytest
from xyt_core.identification.solver import identify_classical
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.protocol.procedures import collect_classical
from xyt_core.protocol.rig import Recorder, SphereLost, UnidirectionalRig, pipelined
from xyt_core.protocol.self_collection import collect_self_calibration
from xyt_core.protocol.sequences import classical_poses, self_calibration_poses
from xyt_core.protocol.servo import PosePredictor, ServoConfig
from xyt_testing.rigs import (
    CAMERA,
    CENTRE,
    FRAME,
    TRUE,
    VISION,
    ClockedRig,
)


def rows_of(rig_wrapped, poses):
    rows = []
    got = collect_classical(rig_wrapped, poses, Recorder("classical", rows.append))
    return got, rows


def test_pipelined_classical_is_the_sequential_run_sooner():
    poses = classical_poses(measurements=60)
    seq, pipe = ClockedRig(capture=False), ClockedRig()
    assert not pipelined(seq) and pipelined(pipe) and pipelined(UnidirectionalRig(pipe))
    got_seq, rows_seq = rows_of(UnidirectionalRig(seq), poses)
    got_pipe, rows_pipe = rows_of(UnidirectionalRig(pipe), poses)
    # the same measurements, recorded in the same order
    assert [r["pose"] for r in rows_pipe] == [r["pose"] for r in rows_seq]
    for name in ("x", "y", "theta", "u", "v"):
        np.testing.assert_array_equal(getattr(got_pipe, name), getattr(got_seq, name), name)
    # every frame used was taken with the stages settled where the row says
    for row in rows_pipe:
        q, moving = pipe.platform_at(row["stamp"])
        assert not moving, row
        assert q[:2] == pytest.approx([row["x"], row["y"]], abs=0.5e-6)
    # the move to the next pose goes out before this pose's centroid has arrived
    moves = [e for e in pipe.events if e[0] == "move"]
    centroids = {e[2]: e[1] for e in pipe.events if e[0] == "centroid"}
    frames = [e[2] for e in pipe.events if e[0] == "frame"]
    assert len(frames) == len(poses) == len(centroids)
    overlapped = sum(1 for f in frames if any(f * FRAME < m[1] < centroids[f] for m in moves))
    assert overlapped == len(poses) - 1
    # the centroid's latency left the critical path (simulated clock)
    assert pipe.t < seq.t - 0.5 * VISION * (len(poses) - 1)


def test_classical_identification_through_the_pipeline_recovers_the_truth():
    rig = ClockedRig()
    got, rows = rows_of(UnidirectionalRig(rig), classical_poses(measurements=300))
    assert len(rows) == 300
    result = identify_classical(
        *(np.array(a) for a in (got.x, got.y, got.theta, got.u, got.v)), scale=CAMERA.scale
    )
    truth = {"gamma": TRUE.gamma, "length": TRUE.length, "tau": TRUE.tau,
             "zeta": CAMERA.zeta, "u0": CAMERA.u0, "v0": CAMERA.v0}  # fmt: skip
    for name, true in truth.items():
        sigma = result.std_dev[result.names.index(name)]
        assert abs(result.value(name) - true) < 3 * sigma, name


def test_a_bad_pipelined_frame_is_measured_again_on_the_sequential_path():
    poses = classical_poses(measurements=12)
    # the frames a run takes, from a dry run of the same schedule; pose 5's is lost
    dry = ClockedRig()
    rows_of(UnidirectionalRig(dry), poses)
    captured = [e[2] for e in dry.events if e[0] == "frame"]
    bad_pose = 5
    rig = ClockedRig()
    rig.bad_frames = {captured[bad_pose]}
    got, rows = rows_of(UnidirectionalRig(rig), poses)
    assert [r["pose"] for r in rows] == [p.pose for p in poses]  # in order, none lost
    assert all(r["has_centroid"] for r in rows)
    assert captured[bad_pose] not in [round(r["stamp"] / FRAME) for r in rows]
    # the bad pose was visited again after the next pose's frame was taken
    targets = [e[2] for e in rig.events if e[0] == "move"]
    bad = (poses[bad_pose].x, poses[bad_pose].y, poses[bad_pose].theta)
    nxt = (poses[bad_pose + 1].x, poses[bad_pose + 1].y, poses[bad_pose + 1].theta)
    first, again = (i for i, t in enumerate(targets) if t == bad)
    assert first < targets.index(nxt) < again
    assert got.u[bad_pose] == pytest.approx(dry_u(poses, bad_pose), abs=1.0)


def dry_u(poses, k):
    """Where pose k's sphere is in the image (px, noise-free), for a sanity check."""
    q = (poses[k].x, poses[k].y, poses[k].theta)
    return float(robot_to_image(tool_tip_position(*q, TRUE), CAMERA)[0])


def test_a_sphere_lost_at_a_pipelined_pose_is_reported_for_that_pose():
    poses = classical_poses(measurements=10)
    rig = ClockedRig()
    rig.bad_frames = set(range(10_000))  # the camera never finds it again
    rows = []
    with pytest.raises(SphereLost, match="at classical pose 0 "):
        collect_classical(rig, poses, Recorder("classical", rows.append))
    assert rows == []


def _one_step(rig, prior, camera, poses=24, accept_px=1.0):
    rows = []
    predictor = PosePredictor(prior, camera, *CENTRE)
    got = collect_self_calibration(
        UnidirectionalRig(rig), self_calibration_poses(poses), CENTRE, (0.0, 0.0),
        Recorder("self", rows.append), predictor=predictor,
        servo=ServoConfig(accept_px=accept_px),
    )  # fmt: skip
    return got, rows


def test_pipelined_one_step_self_calibration_matches_the_sequential_one():
    # noise-free: the predictor (exact prior) learns nothing, so its one pose's lag
    # (pose n+1 is predicted before pose n is learned) changes nothing
    seq = ClockedRig(capture=False, position_sigma=0.0, centroid_sigma=0.0)
    pipe = ClockedRig(position_sigma=0.0, centroid_sigma=0.0)
    got_seq, rows_seq = _one_step(seq, TRUE, CAMERA)
    got_pipe, rows_pipe = _one_step(pipe, TRUE, CAMERA)
    assert len(got_pipe) == len(got_seq) == 24 and not got_pipe.failed
    assert got_pipe.frames == got_seq.frames == [1] * 24
    assert [r["pose"] for r in rows_pipe] == list(range(24))
    for name in ("x", "y", "theta", "u", "v"):
        np.testing.assert_allclose(getattr(got_pipe, name), getattr(got_seq, name), atol=1e-12)
    assert pipe.t < seq.t - 0.5 * VISION * 23


def test_pipelined_one_step_servo_revisits_off_target_and_lost_frames():
    rig = ClockedRig()
    nominal = KinematicParameters(gamma=0.0, length=80e-6, tau=4.41)
    camera = CameraParameters(CAMERA.scale, CAMERA.zeta, CAMERA.u0 + 5.0, CAMERA.v0 - 3.0)
    dry = ClockedRig()
    _one_step(dry, nominal, camera)
    captured = [e[2] for e in dry.events if e[0] == "frame"]
    rig.bad_frames = {captured[10]}  # pose 10's first frame is lost (dropped)
    got, rows = _one_step(rig, nominal, camera)
    assert len(got) == 24 and not got.failed
    assert [r["pose"] for r in rows] == list(range(24))
    assert max(got.frames[:3]) >= 2  # the nominal prior's first poses need a Newton move
    assert got.frames[10] == 2  # the lost frame and a fresh one
    assert got.frames_per_pose <= 1.4
    assert max(got.servo_error) <= 1.0
    for row in rows:  # every kept frame was taken settled at the recorded joints
        q, moving = rig.platform_at(row["stamp"])
        assert not moving and q[:2] == pytest.approx([row["x"], row["y"]], abs=0.5e-6)


def test_pipelined_one_step_servo_without_a_prior_pipelines_once_the_circle_is_fitted():
    """No model, λ and ζ known: the first two poses go sequentially (the circle is fitted
    from them), then each next move goes out before the last frame's centroid is in."""
    from xyt_core.protocol.servo import CirclePredictor, image_jacobian

    rig, seq = ClockedRig(), ClockedRig(capture=False)
    jac = image_jacobian(CAMERA.scale, CAMERA.zeta)
    got = {}
    for name, r in (("pipelined", rig), ("sequential", seq)):
        got[name] = collect_self_calibration(
            UnidirectionalRig(r), self_calibration_poses(24), CENTRE, (0.0, 0.0),
            Recorder("self"), predictor=CirclePredictor(*CENTRE, jac, (300e-6, 210e-6)),
        )  # fmt: skip
    pipe = got["pipelined"]
    assert len(pipe) == 24 and not pipe.failed and max(pipe.servo_error) <= 1.0
    assert pipe.frames[:2] == [2, 2] and pipe.frames[2:] == [1] * 22, pipe.frames
    moves = [e[1] for e in rig.events if e[0] == "move"]
    centroids = {e[2]: e[1] for e in rig.events if e[0] == "centroid"}
    # the first two poses' frames are measured, each centroid waited for (two frames a
    # pose); the later poses' frames are captured, and the move to the next pose goes out
    # before the centroid (all but the last)
    frames = [e[2] for e in rig.events if e[0] == "frame"]
    assert len(frames) == 22 and len(centroids) == 22 + 4
    assert min(frames) > sorted(centroids)[3]
    overlapped = sum(1 for f in frames if any(f * FRAME < m < centroids[f] for m in moves))
    assert overlapped == 22 - 1
    assert rig.t < seq.t - 0.5 * VISION * 21


def test_the_designs_bench_time_takes_the_node_move_overhead():
    from xyt_core.design.bench_time import BenchTiming, LatencyLog
    from xyt_core.protocol.session import SessionSettings

    settings = SessionSettings.from_parameters(
        {"move_overhead": 0.04, "approach_margin": 0.0, "pipeline": True}
    )
    timing = settings.timing()
    assert timing.move_overhead_s == 0.04 and timing.approach_margin_m == 0.0
    x, y, theta = np.array([0.0, 1e-4, 2e-4]), np.zeros(3), np.zeros(3)
    plain = BenchTiming(approach_margin_m=0.0).sequence_s(x, y, theta)
    assert timing.sequence_s(x, y, theta) == pytest.approx(plain + 3 * 0.04)
    log = LatencyLog()
    for seconds in (0.01, 0.03, math.nan):
        log.add("frame to centroid", seconds)
    assert log.summary() == {"frame to centroid": (pytest.approx(0.02), 0.03, 2)}
    assert "frame to centroid 20 ms (max 30, n=2)" in log.text()
