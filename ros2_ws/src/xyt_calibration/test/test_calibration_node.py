"""calibration_node on the simulated graph: separate processes, simulated clock.

One graph (sim_stage, sim_camera, vision_node, calibration_node) for the module. The
calibrations the later tests need are module fixtures, each run once, when a test first
asks for it: scale -> self -> classical -> validation of both models (`scale_run`,
`self_run`, `classical_run`, `self_validation`, `classical_validation`). The test named
after each asserts on its run; every other test asks for the state it needs, so each
test also runs alone (`pytest path::test`). In file order the runs come in the same
order as their tests; the failure tests follow, then cancel, then vision stopped (last:
it kills the vision node). Sizes are small so the module takes about two minutes;
identified parameters are checked against the simulator's truth at the family-wise
bound of `calibration_graph.assert_matches_truth`.

Truth of u0, v0: the encoders lead the platform by half the backlash in the
direction of motion and every pose is approached moving +X, +Y, so the classical
image offset includes that constant; it is compared with the encoder-frame
truth (`xyt_sim.truth.encoder_frame_truth`), the other parameters with the raw truth.
"""

from __future__ import annotations

import io
import math
import os
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from calibration_graph import (  # noqa: E402
    assert_matches_truth,
    calibration_graph,
    data_params,
    sigma_bound,
)
from geometry_msgs.msg import PointStamped  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402
from xyt_calibration.demo import read_truth  # noqa: E402
from xyt_calibration.self_calib import CalibrationClient  # noqa: E402
from xyt_calibration.sim_graph import SimGraph  # noqa: E402
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    image_to_robot,
    joints_for_image_point,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.records.calibration import read_calibration, write_calibration
from xyt_core.records.dataset import read_dataset
from xyt_interfaces.msg import Calibration as CalibrationMsg  # noqa: E402
from xyt_interfaces.msg import Measurement  # noqa: E402
from xyt_interfaces.srv import (  # noqa: E402
    ForwardKinematics,
    GetCalibration,
    Identify,
    InverseKinematics,
    LoadCalibration,
    SaveCalibration,
)
from xyt_sim.truth import encoder_frame_truth  # noqa: E402
from xyt_testing.ros import RosHarness, wait_for  # noqa: E402

# A test run alone sets up the calibrations it builds on in its own set-up (scale, self,
# classical, both validations: 7 min on a loaded machine): beyond the suite's 300 s per test.
pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(1800)]

TIME_SCALE = 4.0
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATCHED_RELIABLE = QoSProfile(
    depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
)
# sim_stage's X soft limit, unlike xyt_driver/config/driver.yaml's 7.5 mm: the URDF
# must carry the driver's
X_MAX = 7.0e-3


@dataclass
class Sim:
    graph: SimGraph
    ros: RosHarness
    client: CalibrationClient
    truth: dict[str, float]
    work: Path
    measurements: list[Any]
    markers: list[Any] = field(default_factory=list)

    def run(self, kind: str, timeout: float = 600.0, feedback: Any = None, **fields: Any):
        got: list[Any] = []

        def on_feedback(fb: Any) -> None:
            got.append(fb)
            if feedback is not None:
                feedback(fb)

        status, result = self.client.run(
            kind, self.client.goal(kind, **fields), on_feedback, timeout
        )
        return status, result, got

    def log(self) -> str:
        return self.graph.log_tail("calibration_node", 20)


@dataclass
class Run:
    """One action run by a fixture: its status, result and feedback."""

    status: int
    result: Any
    feedback: list[Any]
    measurements_before: int = 0  # Measurement messages received before the run


def _succeeded(sim: Sim, kind: str, **fields: Any) -> Run:
    """Run `kind`; the later tests build on it, so it must succeed (an error in their
    set-up otherwise, with the node's message)."""
    before = len(sim.measurements)
    status, result, feedback = sim.run(kind, **fields)
    assert status == GoalStatus.STATUS_SUCCEEDED, f"{kind} {fields}: {result.message}"
    return Run(status, result, feedback, before)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    work = tmp_path_factory.mktemp("calibration_node")
    params = {
        "calibration_node": data_params(work, vision_timeout=4.0, move_timeout=30.0),
        "sim_stage": {"x_max": X_MAX},
    }
    with calibration_graph(work, "calibration_node", params, time_scale=TIME_SCALE) as g:
        measurements = g.ros.collect(Measurement, "/xyt_calibration/measurements", 500)
        markers = g.ros.collect(MarkerArray, "/xyt_calibration/markers", 50)
        yield Sim(g.graph, g.ros, g.client, read_truth(g.ros.node), work, measurements, markers)


@pytest.fixture(scope="module")
def scale_run(sim) -> Run:
    """The scale factor, applied: the active calibration's lambda."""
    return _succeeded(sim, "scale", repetitions=1, apply=True)


@pytest.fixture(scope="module")
def self_run(sim, scale_run) -> Run:
    """The self-calibration (8 poses, servo from the scale's Jacobian), applied."""
    del scale_run
    return _succeeded(sim, "self", poses=8, theta_step=math.radians(45.0), seed=3, apply=True)


@pytest.fixture(scope="module")
def classical_run(sim, scale_run) -> Run:
    """A classical calibration of 100 measurements (needs lambda), not applied."""
    del scale_run
    return _succeeded(sim, "classical", measurements=100, seed=5, apply=False)


@pytest.fixture(scope="module")
def self_validation(sim, self_run) -> Run:
    """Validate(self): also locates the robot frame in the image (u0, v0 of the active
    self calibration), which the kinematics, move and design tests use."""
    del self_run
    return _succeeded(sim, "validate", model="self", cycles=2)


@pytest.fixture(scope="module")
def classical_validation(sim, classical_run, self_validation) -> Run:
    """Validate(classical), after Validate(self): the last validation the markers show."""
    del classical_run, self_validation
    return _succeeded(sim, "validate", model="classical", cycles=2)


# -- /robot_description and /xyt_calibration/markers ------------------------------------------


def _by_key(array: MarkerArray) -> dict[tuple[str, int], Any]:
    return {(m.ns, m.id): m for m in array.markers}


def _latest_markers(sim, predicate, what: str, timeout: float = 30.0) -> dict:
    """The newest MarkerArray (by key) that satisfies `predicate`, waiting for one."""
    found: list[dict] = []

    def seek() -> bool:
        for array in reversed(list(sim.markers)):
            keyed = _by_key(array)
            if predicate(keyed):
                found.append(keyed)
                return True
        return False

    wait_for(seek, timeout, what)
    return found[0]


def _truth_tip(sim) -> np.ndarray:
    msg = sim.ros.wait_for_message(PointStamped, "/xyt/sim/ground_truth/tool_tip", timeout=20.0)
    return np.array([msg.point.x, msg.point.y])


def _xy(position: Any) -> np.ndarray:
    return np.array([position.x, position.y])


def _urdf_tip_error(xml: str, params: KinematicParameters, n: int = 200) -> float:
    """Largest |tool_tip FK of the URDF (yourdfpy) - kinematics.tool_tip_position| [m]."""
    yourdfpy = pytest.importorskip("yourdfpy")
    robot = yourdfpy.URDF.load(io.BytesIO(xml.encode()), build_scene_graph=True, load_meshes=False)
    rng = np.random.default_rng(15)
    q = np.column_stack(
        [rng.uniform(-5e-3, 5e-3, n), rng.uniform(-5e-3, 5e-3, n), rng.uniform(-6.0, 6.0, n)]
    )
    expected = tool_tip_position(q[:, 0], q[:, 1], q[:, 2], params)
    error = 0.0
    for joints, p in zip(q, expected, strict=True):
        robot.update_cfg(joints)
        t = robot.get_transform("tool_tip", "base_link")
        error = max(error, float(np.abs(t[:2, 3] - p).max()))
    return error


def _x_limit(xml: str) -> float:
    import xml.etree.ElementTree as ET

    joint = ET.fromstring(xml).find("joint[@name='stage_x_joint']")
    return float(joint.find("limit").get("upper"))


def _robot_description(sim, predicate=lambda _m: True, timeout: float = 30.0) -> str:
    """/robot_description as a late subscriber gets it (latched), or the next that matches."""
    return sim.ros.wait_for_message(
        String, "/robot_description", lambda m: predicate(m.data), timeout, LATCHED_RELIABLE
    ).data


def test_high_rate_inputs_are_on_the_side_node(sim):
    """/clock, joint states and centroids reach the calibration node through its single-
    threaded side node, not through the multi-threaded executor of its actions."""

    def subscribers(topic):
        return [i.node_name for i in sim.ros.node.get_subscriptions_info_by_topic(topic)]

    for topic in ("/clock", "/xyt/joint_states", "/xyt/centroid"):
        # discovery of the side node's endpoints may lag behind the graph being ready
        wait_for(lambda t=topic: "calibration_node_io" in subscribers(t), 30, f"{topic} reader")
        assert "calibration_node" not in subscribers(topic)


def test_scale_factor_matches_the_camera(sim, scale_run):
    status, result, feedback = scale_run.status, scale_run.result, scale_run.feedback
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.measurements == 5 and feedback[-1].progress == pytest.approx(1.0)
    # scale_std is the spread of one increment; the estimate averages 4 of them. One
    # parameter at the family rate (calibration_graph.FAMILY_FALSE_ALARM): 3.89 sigma.
    bound = sigma_bound(1) * result.scale_std / 2
    assert abs(result.scale - sim.truth["scale"]) < bound + 1e-12
    data = read_dataset(result.dataset_path)
    assert len(data) == 5 and data.has_centroid.all() and set(data.sequence) == {"scale"}
    assert (Path(result.report_path) / "summary.md").is_file()
    latched = sim.ros.wait_for_message(
        CalibrationMsg, "/xyt_calibration/calibration", lambda m: m.scale > 0, qos=LATCHED
    )
    assert latched.scale == pytest.approx(result.scale)


def test_self_calibration_matches_the_truth(sim, self_run):
    before = self_run.measurements_before
    status, result, feedback = self_run.status, self_run.result, self_run.feedback
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.poses_collected == 8
    assert_matches_truth(result.calibration, sim.truth)
    assert {f.stage for f in feedback} == {"servo", "identify"}
    # The Jacobian comes from the scale path and no model is active: the one-step servo
    # fits the tool tip's circle from the first two poses (a 66 um chord per 45 deg step,
    # servoed out in a few frames) and predicts the rest.
    assert max(f.servo_iterations for f in feedback if f.stage == "servo") <= 6
    data = read_dataset(result.dataset_path)
    assert data.metadata["servo"] == "one-step (circle fitted on line)"
    # each pose's frame is kept within the one-step servo's 1 px acceptance, its residual
    # corrected before identifying
    assert len(data) == 8 and np.all(data.servo_error <= 1.0)
    # lambda and zeta known: the servo's Jacobian is recorded, and the residuals
    # within the tolerance were corrected with it before identification
    assert len(data.metadata["servo_jacobian_px_per_m"].split()) == 4
    wait_for(lambda: len(sim.measurements) - before >= 8, 60, "8 Measurement messages")
    # Every sample went out as a Measurement, with the CSV's values.
    published = [m for m in sim.measurements[before:] if m.sequence == "self"]
    assert [m.index for m in published] == list(range(8))
    assert published[3].x == pytest.approx(data.x[3])
    report = Path(result.report_path)
    assert {"summary.md", "calibration-self.yaml", "self-calibration.png"} <= {
        p.name for p in report.iterdir()
    }
    store = read_calibration(sim.work / "calibration" / "calibration.yaml")
    assert store.method == "self" and store.length == pytest.approx(result.calibration.length)


def test_markers_show_the_self_calibration_circle(sim, self_run):
    """The circle arrived as it was collected and, identified, as fitted; in base_link
    metres, against the simulator's true tool tip (the servo held it still)."""
    collected = ("self_calibration/collected", 0)
    counts = [len(k[collected].points) for k in map(_by_key, list(sim.markers)) if collected in k]
    assert any(0 < n < 8 for n in counts), f"no partial circle while collecting: {counts}"
    last = _latest_markers(
        sim, lambda k: ("self_calibration/fitted", 0) in k, "the fitted self-calibration circle"
    )
    assert all(m.header.frame_id == "base_link" for m in last.values())
    tip = _truth_tip(sim)
    length = sim.truth["length"]
    # the Θ rotation centres of the 8 poses lie at L from the (fixed) true tool tip
    centres = np.array([_xy(p) for p in last[collected].points])
    assert len(centres) == 8
    off_circle = np.abs(np.hypot(*(centres - tip).T) - length)
    assert off_circle.max() < 1.5e-6, off_circle
    centre = _xy(last["self_calibration/centre", 0].pose.position)
    assert np.hypot(*(centre - tip)) < 1.5e-6, (centre, tip)
    ring = np.array([_xy(p) for p in last["self_calibration/fitted", 0].points])
    identified = self_run.result.calibration.length
    assert np.hypot(*(ring - centre).T) == pytest.approx(identified, rel=1e-6)
    # the self calibration is active: the predicted tool tip (eq. 1 of the joint
    # readings) is where the true one is
    now = _latest_markers(sim, lambda k: ("tool_tip/predicted", 0) in k, "a predicted tool tip")
    predicted = _xy(now["tool_tip/predicted", 0].pose.position)
    assert np.hypot(*(predicted - tip)) < 1.5e-6, (predicted, tip)


def test_self_calibration_session_bag_reidentifies_to_the_live_result(self_run):
    """The sequence was recorded as a rosbag2 session bag; offline identification from
    it (same seed) gives the parameters of the live run."""
    from xyt_bags.bag_dataset import reidentify_from_bag
    from xyt_bags.bag_reader import BagReader

    live = self_run.result
    bag = Path(live.message.rsplit("(session bag: ", 1)[1].rstrip(")"))
    with BagReader(bag) as reader:
        topics = reader.topics
        assert topics["/xyt_calibration/measurements"].message_count == 8
        assert topics["/xyt/joint_states"].message_count > 0
        # every frame's camera_info, so that a replay pipelines as the live session did
        assert topics["/camera/camera_info"].message_count >= 8
    from xyt_bags.bag_dataset import read_session

    recorded = read_dataset(live.dataset_path).metadata["servo_jacobian_px_per_m"]
    assert read_session(bag).dataset.metadata["servo_jacobian_px_per_m"] == recorded
    offline = reidentify_from_bag(bag, seed=3, method="self")
    for name in ("gamma", "length", "tau"):
        assert offline.value(name) == pytest.approx(getattr(live.calibration, name), rel=1e-9)


def test_classical_calibration_matches_the_truth(sim, classical_run):
    status, result, feedback = classical_run.status, classical_run.result, classical_run.feedback
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.measurements_collected == 100
    assert_matches_truth(result.calibration, encoder_frame_truth(sim.truth))
    assert any(f.stage == "identify" for f in feedback)
    data = read_dataset(result.dataset_path)
    assert len(data) == 100 and set(np.unique(data.pose)) == {0, 1, 2, 3, 4}
    assert (Path(result.report_path) / "classical-residuals.png").is_file()


@pytest.mark.parametrize("model", ["self", "classical"])
def test_iso9283_validation(request, model):
    run = request.getfixturevalue(f"{model}_validation")
    status, result = run.status, run.result
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.frame == ("robot" if model == "self" else "image")
    assert len(result.points) == 5 and all(len(p.attained_a) == 2 for p in result.points)
    assert result.ap_max_m < 1e-6, result.message
    assert result.rp_max_m < 1.5e-6, result.message
    p1 = result.points[0]
    expected = (200e-6, 150e-6) if model == "self" else (500.0, 350.0)
    assert (p1.target_a, p1.target_b) == pytest.approx(expected)
    metres_per_unit = (
        1.0
        if model == "self"
        else request.getfixturevalue("classical_run").result.calibration.scale
    )
    ap = math.hypot(np.mean(p1.attained_a) - p1.target_a, np.mean(p1.attained_b) - p1.target_b)
    assert p1.ap_m == pytest.approx(ap * metres_per_unit, rel=1e-9)
    assert (Path(result.report_path) / f"iso9283-{model}.png").is_file()
    # the predicted σ beside AP / RP (parameters + repeatability; ideal bench)
    assert all(0 < p.predicted_sigma_m < 1e-6 for p in result.points), result.points
    # the centroid's noise measured at rest (noise_frames 10): sim_camera's photon and read
    # noise through find_sphere give a few 1e-3 px; a floor that moved between its frames
    # would read the stage's repeatability, ~0.1 px, and an assumed one 0.1 px
    assert 3e-4 < result.centroid_sigma_px < 0.02, result.centroid_sigma_px


def test_markers_show_the_validation_points(sim, classical_run, classical_validation):
    """The last validation's ISO 9283 points (classical: image frame, mapped to base_link
    through its camera model), AP and RP circles in metres; and the measured tool tip
    (centroid through the active camera model) at the true one."""
    result = classical_validation.result
    cal = classical_run.result.calibration
    camera = CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0)
    targets = [image_to_robot(np.array([p.target_a, p.target_b]), camera) for p in result.points]

    def shows_classical(keyed: dict) -> bool:
        cube = keyed.get(("validation/target", 0))
        return cube is not None and np.hypot(*(_xy(cube.pose.position) - targets[0])) < 1e-12

    keyed = _latest_markers(sim, shows_classical, "the classical validation's markers")
    for i, (p, target) in enumerate(zip(result.points, targets, strict=True)):
        assert _xy(keyed["validation/target", i].pose.position) == pytest.approx(target, abs=1e-12)
        ap = np.array([_xy(q) for q in keyed["validation/accuracy", i].points])
        assert np.hypot(*(ap - target).T) == pytest.approx(p.ap_m, rel=1e-6)
        barycentre = image_to_robot(np.array([p.barycentre_a, p.barycentre_b]), camera)
        rp = np.array([_xy(q) for q in keyed["validation/repeatability", i].points])
        assert np.hypot(*(rp - barycentre).T) == pytest.approx(p.rp_m, rel=1e-6)
        assert len(keyed["validation/attained", i].points) == len(p.attained_a)
    # Validate(self) located the robot frame in the image: the tool tip is measured too
    now = _latest_markers(sim, lambda k: ("tool_tip/measured", 0) in k, "a measured tool tip")
    tip = _truth_tip(sim)
    for name in ("tool_tip/measured", "tool_tip/predicted"):
        at = _xy(now[name, 0].pose.position)
        assert np.hypot(*(at - tip)) < 1.5e-6, (name, at, tip)


def test_classical_frames_are_pipelined_and_matched_by_stamp(sim, scale_run):
    """A classical run moves on once a pose's frame is taken (its
    /camera/camera_info); each recorded centroid is that frame's (same stamp, same u, v in
    the session bag), and the true tool tip when the frame was exposed (sim_camera stamps
    a frame with its tool-tip sample) is where the recorded joints put it: no frame taken
    while the stages moved to or away from a pose was used."""
    del scale_run  # lambda, which a classical run needs
    from xyt_bags.bag_reader import BagReader

    tips: list[Any] = []
    # reliable and deep (sim_stage publishes reliably at 50 Hz): a best-effort subscription
    # received only 15 of the 30 frames' samples beside two CPU hogs
    sub = sim.ros.node.create_subscription(
        PointStamped, "/xyt/sim/ground_truth/tool_tip", tips.append,
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
    )  # fmt: skip
    try:
        status, result, _ = sim.run("classical", measurements=30, seed=9, apply=False)
    finally:
        sim.ros.node.destroy_subscription(sub)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    text = (sim.graph.log_dir / "calibration_node.log").read_text(errors="replace")
    log = [line for line in text.splitlines() if "classical: " in line and "bench s" in line]
    assert log and "(pipelined)" in log[-1], log

    def seconds(stamp: Any) -> int:
        return round((stamp.sec + stamp.nanosec * 1e-9) * 1e6)  # [us], as the dataset has it

    bag = Path(result.message.rsplit("(session bag: ", 1)[1].rstrip(")"))
    with BagReader(bag) as reader:
        centroids = {
            seconds(m.message.header.stamp): m.message for m in reader.messages(["/xyt/centroid"])
        }
    tip_at = sorted((seconds(m.header.stamp), m.point.x, m.point.y) for m in tips)
    tip_us = np.array([t for t, _, _ in tip_at])
    data = read_dataset(result.dataset_path)
    assert len(data) == 30
    params = KinematicParameters(sim.truth["gamma"], sim.truth["length"], sim.truth["tau"])
    off, checked = [], 0
    for i in range(len(data)):
        stamp = round(float(data.stamp[i]) * 1e6)
        msg = centroids.get(stamp)
        assert msg is not None, f"row {i}: no centroid stamped {data.stamp[i]}"
        assert (msg.u, msg.v) == pytest.approx((data.u[i], data.v[i]), abs=1e-9), i
        # the frame's own sample, or (a best-effort sample the harness missed) the one
        # before it, at most 20 ms earlier: the stages must be on the pose then too
        k = int(np.searchsorted(tip_us, stamp, side="right")) - 1
        if k < 0 or stamp - tip_us[k] > 20_000:
            continue
        checked += 1
        expected = tool_tip_position(data.x[i], data.y[i], data.theta[i], params)
        error = float(np.hypot(*(np.array(tip_at[k][1:]) - np.asarray(expected))))
        if error > 1.0e-6:
            off.append((i, round(error * 1e6, 2)))
    assert checked >= 10, f"only {checked} of 30 frames' tool-tip samples received"
    assert not off, f"frames away from the recorded pose (row, um): {off}"


def test_robot_description_has_the_active_calibration(sim, self_run):
    """A late subscriber gets the URDF of the active calibration (latched): its
    tool-tip FK (yourdfpy) is kinematics.tool_tip_position with the active γ, L, τ; the
    joint limits are the driver's; the same file is beside the store's YAML."""
    got = sim.ros.call(GetCalibration, "/xyt_calibration/get_calibration", GetCalibration.Request())
    cal = got.calibration
    params = KinematicParameters(cal.gamma, cal.length, cal.tau)
    xml = _robot_description(sim)
    assert _urdf_tip_error(xml, params) < 1e-12
    assert _x_limit(xml) == X_MAX
    assert (sim.work / "calibration" / "calibration.urdf").read_text() == xml
    report = Path(self_run.result.report_path) / "calibration-self.urdf"
    assert _x_limit(report.read_text()) == X_MAX


def test_kinematics_services_use_the_active_calibration(sim, self_validation):
    del self_validation  # the active calibration: self, with u0, v0 located by Validate
    got = sim.ros.call(GetCalibration, "/xyt_calibration/get_calibration", GetCalibration.Request())
    assert got.success and got.calibration.method == "self"
    cal = got.calibration
    assert math.isfinite(cal.u0), "Validate(self) located the robot frame in the image"
    fk = sim.ros.call(
        ForwardKinematics,
        "/xyt_calibration/forward_kinematics",
        ForwardKinematics.Request(x=250e-6, y=200e-6, theta=0.3),
    )
    params = KinematicParameters(cal.gamma, cal.length, cal.tau)
    p = tool_tip_position(250e-6, 200e-6, 0.3, params)
    assert fk.success and (fk.robot_x, fk.robot_y) == pytest.approx(tuple(p), abs=1e-12)
    camera = CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0)
    assert fk.has_image and (fk.u, fk.v) == pytest.approx(tuple(robot_to_image(p, camera)))
    # predicted covariances, symmetric PSD, of the repeatability's size and more
    for flat, low, high in ((fk.robot_covariance, 1e-8, 1e-6), (fk.image_covariance, 1e-2, 2.0)):
        c = np.asarray(flat).reshape(2, 2)
        assert np.allclose(c, c.T, rtol=1e-9, atol=0) and np.linalg.eigvalsh(c).min() >= 0, c
        assert low < math.sqrt(np.trace(c)) < high, c
    ik = sim.ros.call(
        InverseKinematics,
        "/xyt_calibration/inverse_kinematics",
        InverseKinematics.Request(frame="image", a=fk.u, b=fk.v, theta=0.3),
    )
    assert ik.success and (ik.x, ik.y) == pytest.approx((250e-6, 200e-6), abs=1e-12)
    np.testing.assert_allclose(ik.robot_covariance, fk.robot_covariance, rtol=1e-6)
    far = sim.ros.call(
        InverseKinematics,
        "/xyt_calibration/inverse_kinematics",
        InverseKinematics.Request(frame="robot", a=0.05, b=0.0, theta=0.0),
    )
    assert not far.success and "X joint" in far.message


def test_identify_from_the_dataset_reproduces_the_live_result(sim, classical_run):
    live = classical_run.result
    response = sim.ros.call(
        Identify,
        "/xyt_calibration/identify",
        Identify.Request(method="classical", dataset_path=live.dataset_path, seed=5),
        timeout=120.0,
    )
    assert response.success, response.message
    for name in live.calibration.parameter_names:
        assert getattr(response.calibration, name) == pytest.approx(
            getattr(live.calibration, name), rel=1e-9, abs=1e-12
        ), name
    bad = sim.ros.call(
        Identify,
        "/xyt_calibration/identify",
        Identify.Request(method="classical", dataset_path="nonexistent.csv"),
    )
    assert not bad.success and "not found" in bad.message
    outside = sim.ros.call(
        Identify,
        "/xyt_calibration/identify",
        Identify.Request(method="classical", dataset_path="/nonexistent.csv"),
    )
    assert not outside.success and "outside the data roots" in outside.message


def test_save_and_load_calibration(sim, self_validation, tmp_path):
    del self_validation  # the active calibration: the validated self calibration
    outside = sim.ros.call(
        SaveCalibration,
        "/xyt_calibration/save_calibration",
        SaveCalibration.Request(path=str(tmp_path / "copy.yaml")),
    )
    assert not outside.success and "outside the data roots" in outside.message
    assert not (tmp_path / "copy.yaml").exists()
    saved = sim.ros.call(
        SaveCalibration,
        "/xyt_calibration/save_calibration",
        SaveCalibration.Request(path="copy.yaml"),  # relative: in the store
    )
    assert saved.success and Path(saved.path) == (sim.work / "calibration" / "copy.yaml")
    assert Path(saved.path).is_file()
    loaded = sim.ros.call(
        LoadCalibration,
        "/xyt_calibration/load_calibration",
        LoadCalibration.Request(path=saved.path),
    )
    assert loaded.success and loaded.calibration.method == "self"
    (sim.work / "calibration" / "bad.yaml").write_text("format: xyt_calibration/1\nmethod: self\n")
    bad = sim.ros.call(
        LoadCalibration,
        "/xyt_calibration/load_calibration",
        LoadCalibration.Request(path="bad.yaml"),
    )
    assert not bad.success and "parameters" in bad.message


def test_loading_another_calibration_republishes_the_urdf(sim, self_validation):
    """LoadCalibration of other values gives a new /robot_description with them;
    loading the stored one back restores it (the tests after this one use it)."""
    del self_validation  # the stored calibration
    stored = sim.work / "calibration" / "calibration.yaml"
    original = read_calibration(stored)
    other = original.with_updates(
        gamma=original.gamma + 2e-3, length=original.length + 40e-6, tau=original.tau + 0.3
    )
    path = write_calibration(sim.work / "sessions" / "other-geometry.yaml", other)
    for cal, where in ((other, path), (original, stored)):
        params = KinematicParameters(cal.gamma, cal.length, cal.tau)
        loaded = sim.ros.call(
            LoadCalibration,
            "/xyt_calibration/load_calibration",
            LoadCalibration.Request(path=str(where)),
        )
        assert loaded.success, loaded.message
        xml = _robot_description(sim, lambda text, p=params: _urdf_tip_error(text, p, 20) < 1e-12)
        assert _urdf_tip_error(xml, params) < 1e-12


def test_move_tool_tip_in_the_image(sim, self_validation):
    del self_validation  # the active calibration's image relation
    status, result, _ = sim.run("move", frame="image", a=520.0, b=400.0, theta=0.0, measure=True)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.measured and result.error_m < 1.0e-6, result.message
    cal = sim.ros.call(
        GetCalibration, "/xyt_calibration/get_calibration", GetCalibration.Request()
    ).calibration
    x, y = joints_for_image_point(
        (520.0, 400.0),
        0.0,
        KinematicParameters(cal.gamma, cal.length, cal.tau),
        CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0),
    )
    assert (result.x, result.y) == pytest.approx((x, y), abs=0.05e-6)


def test_designed_self_calibration_one_step_servo_matches_the_truth(sim, self_validation):
    """Design 'optimal' from the active (validated self) calibration as prior; the
    predicted sigma comes before any motion, the one-step servo takes at most two settled
    frames per pose, and the result says the bench time it took."""
    del self_validation  # the prior
    status, result, feedback = sim.run("self", design="optimal", poses=8, seed=3, apply=False)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.poses_collected == 8
    assert_matches_truth(result.calibration, sim.truth)
    assert feedback[0].stage == "design", [f.stage for f in feedback[:3]]
    assert list(feedback[0].predicted_names) == ["gamma", "length", "tau"]
    assert list(result.predicted_sigma) == pytest.approx(list(feedback[0].predicted_sigma))
    assert all(s > 0 for s in result.predicted_sigma) and result.predicted_bench_s > 0
    assert 8 <= result.frames <= 16 and result.frames_per_pose <= 2.0
    assert math.isfinite(result.bench_s) and result.bench_s > 0
    data = read_dataset(result.dataset_path)
    assert len(data) == 8 and data.metadata["servo"] == "one-step"


def test_unreachable_target_sigma_is_refused_before_any_motion(sim, self_validation):
    del self_validation  # the prior of the optimal design
    csvs = set((sim.work / "sessions").glob("*.csv"))
    bags = set((sim.work / "sessions").glob("*-bag"))
    t0, before, _ = _joint_state(sim)
    status, result, feedback = sim.run(
        "self", design="optimal", target_sigma_names=["length"], target_sigma_values=[1e-12]
    )
    assert status == GoalStatus.STATUS_ABORTED
    assert result.message.startswith("refused: ") and "best achievable" in result.message
    assert "length" in result.message and not feedback
    assert result.dataset_path == "" and set((sim.work / "sessions").glob("*.csv")) == csvs
    # record_sessions is on: a refused goal's bag (no session ran) is not left behind
    assert set((sim.work / "sessions").glob("*-bag")) == bags
    assert "session bag" not in result.message
    _, after, velocity = _joint_state(sim, after=t0 + 0.5)
    assert np.all(velocity == 0.0) and after == pytest.approx(before, abs=1e-9)


def test_unreachable_validation_point_is_reported(sim, self_validation):
    del self_validation  # a self calibration to validate
    status, result, _ = sim.run(
        "validate", model="self", cycles=2, points_a=[200e-6, 9e-3], points_b=[150e-6, 0.0]
    )
    assert status == GoalStatus.STATUS_ABORTED
    assert "P2" in result.message and "unreachable" in result.message, result.message


def test_sphere_leaving_the_field_of_view_is_reported(sim):
    status, result, _ = sim.run("scale", width=800e-6, height=100e-6, repetitions=1)
    assert status == GoalStatus.STATUS_ABORTED
    assert "not in the field of view" in result.message, result.message
    assert "touches border" in result.message or "no sphere" in result.message


def _set_sim_stage(sim, name, value):
    param = ParameterMsg(
        name=name, value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    )
    response = sim.ros.call(
        SetParameters, "/sim_stage/set_parameters", SetParameters.Request(parameters=[param])
    )
    assert response.results[0].successful, response.results[0].reason


def test_driver_aborting_a_move_ends_the_action(sim):
    _set_sim_stage(sim, "fault_abort_next_move", True)
    status, result, _ = sim.run("scale", repetitions=1)
    assert status == GoalStatus.STATUS_ABORTED
    assert "driver aborted the move" in result.message, result.message
    assert result.dataset_path and read_dataset(result.dataset_path).truncated is False


def _joint_state(sim, after=None):
    msg = sim.ros.wait_for_message(
        JointState,
        "/xyt/joint_states",
        (lambda m: True) if after is None else (lambda m: _seconds(m.header.stamp) > after),
        timeout=20.0,
    )
    return _seconds(msg.header.stamp), np.array(msg.position), np.array(msg.velocity)


def _seconds(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def test_cancel_stops_the_stages_and_keeps_the_samples(sim, scale_run):
    del scale_run  # lambda, which a classical run needs
    from xyt_testing.ros import wait_future, wait_result

    client = sim.client.clients["classical"]
    goal = sim.client.goal("classical", measurements=1081, seed=1)
    seen = []
    handle = wait_future(
        client.send_goal_async(goal, feedback_callback=lambda m: seen.append(m.feedback)),
        30,
        "goal response",
    )
    assert handle.accepted
    wait_for(lambda: seen and seen[-1].measurements >= 6, 120, "6 classical measurements")
    wait_future(handle.cancel_goal_async(), 30, "cancel response")
    response = wait_result(handle, 60, "result after cancel")
    assert response.status == GoalStatus.STATUS_CANCELED, response.result.message
    result = response.result
    assert "cancelled" in result.message and result.dataset_path
    data = read_dataset(result.dataset_path)
    assert data.truncated is False
    assert result.measurements_collected == len(data) >= 6
    assert len(data) < 1081
    # The stages stand still: no motion, and the joints do not change any more.
    t0, first, velocity = _joint_state(sim)
    assert np.all(velocity == 0.0)
    _, later, _ = _joint_state(sim, after=t0 + 1.0)
    assert later == pytest.approx(first, abs=1e-9)


def test_vision_node_that_stops_publishing_ends_the_action(sim):
    proc = sim.graph.processes["vision_node"]
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(timeout=20)
    status, result, _ = sim.run("scale", repetitions=1)
    assert status == GoalStatus.STATUS_ABORTED
    assert "no centroid" in result.message and "vision node" in result.message, result.message
