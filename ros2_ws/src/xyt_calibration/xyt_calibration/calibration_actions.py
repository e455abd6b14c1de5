"""calibration_node's actions: thin adapters over the sessions, around the node's
`calibration_context.CalibrationContext`.

Each action callback turns its goal into a request of `xyt_core.protocol.run_common`, the
session's progress events into feedback and its outcome (or the partial result of
a failure: what was collected stays in the dataset, and the result says where)
into the result. One sequence runs at a time, each in its session bag
(record_sessions). Refusals end the goal accepted-then-aborted with
"refused: <reason>" (docs/conventions.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from xyt_common.guard import guard_cancel, guard_execute, guard_goal
from xyt_common.rclpy_fixes import SafeActionServer
from xyt_common.serving import Busy, request_problem
from xyt_core.model.kinematics import UnreachableError, image_to_robot
from xyt_core.model.paper import SELF_CALIBRATION_POSES
from xyt_core.protocol.drift import DRIFT_COMPONENTS, DriftObservation
from xyt_core.protocol.resume import ResumeError, read_resume_dataset
from xyt_core.protocol.rig import Cancelled, ProcedureError, UnidirectionalRig, measure_found
from xyt_core.protocol.run_classical import ClassicalRequest, run_classical
from xyt_core.protocol.run_common import target_sigma_pairs
from xyt_core.protocol.run_reanchor import ReanchorRequest, run_reanchor
from xyt_core.protocol.run_scale import ScaleRequest, run_scale
from xyt_core.protocol.run_self import SelfRequest, run_self
from xyt_core.protocol.run_validate import ValidateRequest, run_validate
from xyt_core.protocol.session import CalibrationSession, ProgressEvent, SessionSettings, utc_slug
from xyt_core.protocol.state import Refused, camera_of
from xyt_core.records.text import MESSAGE_LIMIT, bounded
from xyt_interfaces.action import (
    CalibrateScale,
    ClassicalCalibrate,
    Commission,
    IdentifyDataset,
    MoveToolTip,
    Reanchor,
    SelfCalibrate,
    Validate,
)
from xyt_interfaces.msg import Iso9283Point

from xyt_calibration.calibration_commission import execute_commission, make_reference_client
from xyt_calibration.calibration_context import CalibrationContext
from xyt_calibration.calibration_io import RosRig
from xyt_calibration.calibration_outputs import NS
from xyt_calibration.calibration_services import fill_covariances, repeatability, tool_tip_joints
from xyt_calibration.dataset_identify import IdentifyRequest, identify_dataset

#: the result field that holds what a failed run of each action kept
_KEPT_FIELD = {
    "scale": "measurements",
    "self": "poses_collected",
    "classical": "measurements_collected",
    "validate": None,
    "reanchor": "poses",
}


class CalibrationActions:
    """calibration_node's actions around its `CalibrationContext` (`serve` creates them)."""

    def __init__(self, ctx: CalibrationContext) -> None:
        self.ctx = ctx
        self._last_drift_check: float | None = None  # [s, node clock] see drift_check
        self.reference_client = make_reference_client(ctx)  # Commission's reference step

    def serve(self) -> None:
        """The action servers, under ``/xyt_calibration``."""
        node, group = self.ctx.node, self.ctx.group
        for action_type, name, execute in (
            (CalibrateScale, "calibrate_scale", self._execute_scale),
            (SelfCalibrate, "self_calibrate", self._execute_self),
            (ClassicalCalibrate, "classical_calibrate", self._execute_classical),
            (Validate, "validate", self._execute_validate),
            (MoveToolTip, "move_tool_tip", self._execute_move_tool_tip),
            (Reanchor, "reanchor", self._execute_reanchor),
            (Commission, "commission", self._execute_commission),
        ):
            SafeActionServer(
                node,
                action_type,
                f"{NS}/{name}",
                guard_execute(
                    node,
                    name,
                    self._guarded(action_type, execute),
                    action_type.Result,
                    check=request_problem,
                ),  # fmt: skip
                goal_callback=guard_goal(node, name),
                cancel_callback=guard_cancel(node, name),
                callback_group=group,
            )
        SafeActionServer(
            node,
            IdentifyDataset,
            f"{NS}/identify_dataset",
            guard_execute(
                node,
                "identify_dataset",
                self._execute_identify_dataset,
                IdentifyDataset.Result,
                check=request_problem,
            ),
            goal_callback=guard_goal(node, "identify_dataset"),
            cancel_callback=guard_cancel(node, "identify_dataset"),
            callback_group=group,
        )

    # -- goal plumbing -----------------------------------------------------------------------

    def _guarded(self, action_type: Any, execute: Callable[..., Any]) -> Callable:
        """One sequence at a time, in its session bag; the goal ends with a reason."""
        label = action_type.__name__

        def run(goal_handle: Any) -> Any:
            result = action_type.Result()
            try:
                with self.ctx.state.running(label):
                    bag = self._start_recording(label, goal_handle.request)
                    try:
                        return self._outcome(label, goal_handle, result, execute, bag)
                    finally:
                        if bag is not None:
                            self._stop_recording(bag, result)
            except Refused as exc:  # another sequence is running
                return self._end(goal_handle, result, "abort", f"refused: busy: {exc}")

        return run

    def _outcome(
        self, label: str, goal_handle: Any, result: Any, execute: Callable, bag: Any
    ) -> Any:
        try:
            return execute(goal_handle, result, bag)
        except Refused as exc:
            return self._end(goal_handle, result, "abort", f"refused: {exc}")
        except Cancelled as exc:
            self.ctx.driver.stop_stages()
            return self._end(goal_handle, result, "cancel", str(exc))
        except ProcedureError as exc:
            self.ctx.driver.stop_stages()
            return self._end(goal_handle, result, "abort", str(exc))
        except Exception as exc:  # noqa: BLE001 - a goal must end, with the reason
            self.ctx.log().error(f"{label} failed: {exc!r}")
            self.ctx.driver.stop_stages()
            return self._end(goal_handle, result, "abort", f"internal error: {exc!r}")

    def _start_recording(self, label: str, goal: Any) -> Any:
        """A rosbag2 bag of the session's topics beside the dataset (record_sessions)."""
        if not self.ctx.p["record_sessions"] or label == "MoveToolTip":
            return None
        from xyt_bags.record_session import SessionRecorder

        path = self.ctx.roots.roots["sessions"] / f"{utc_slug()}-{label.lower()}-bag"
        try:
            recorder = SessionRecorder(self.ctx.side.node, path, images=self.ctx.p["record_images"])
            recorder.set_metadata("sequence", label)
            if hasattr(goal, "seed"):
                recorder.set_metadata("seed", int(goal.seed))
            return recorder.start()
        except Exception as exc:  # noqa: BLE001 - a sequence runs without its bag, and says so
            self.ctx.log().error(f"session recording to {path} could not start: {exc}")
            return None

    def _stop_recording(self, recorder: Any, result: Any) -> None:
        """Close the session bag and name it in the result; the bag of a refused goal (no
        session ran: nothing to replay) is deleted instead of left as clutter."""
        refused = getattr(result, "message", "").startswith("refused: ")
        try:
            report = recorder.stop(quiet=0.0 if refused else 0.05)
        except Exception as exc:  # noqa: BLE001 - the dataset CSV still holds every sample
            self.ctx.log().error(f"session recording failed: {exc}")
            return
        if refused:
            import shutil

            shutil.rmtree(report.path, ignore_errors=True)
            self.ctx.log().info(f"session bag of a refused goal discarded: {report.path}")
            return
        self.ctx.log().info(report.summary())
        if hasattr(result, "message"):
            result.message = f"{result.message} (session bag: {report.path})".lstrip()

    def _end(self, goal_handle: Any, result: Any, how: str, message: str) -> Any:
        message = bounded(message, 2 * MESSAGE_LIMIT)  # a goal's reason may echo its input
        result.message = message
        # (rclpy refuses one call site logging at two severities: two calls.)
        if how == "cancel":
            self.ctx.log().info(f"goal cancelled: {message}")
            goal_handle.canceled()
        else:
            self.ctx.log().warning(f"goal aborted: {message}")
            goal_handle.abort()
        return result

    def _run(
        self,
        sequence: str,
        procedure: Callable[[CalibrationSession, Any], Any],
        request: Any,
        goal_handle: Any,
        result: Any,
        bag: Any,
        progress: Callable[[ProgressEvent], None],
    ) -> Any:
        """`procedure(request)` on a new session; a failure's partial result goes in `result`."""
        rig = self.new_rig(goal_handle)
        session = self.new_session(sequence, rig, bag, progress)
        try:
            return session.run(procedure, request)
        except ProcedureError:
            kept, field = session.partial, _KEPT_FIELD[sequence]
            if kept is not None:
                result.dataset_path = kept.dataset_path
                if field is not None:
                    setattr(result, field, kept.collected)
            raise
        finally:
            if rig.moves:
                mode = "pipelined" if rig.pipeline else "sequential"
                self.ctx.log().info(
                    f"{sequence}: {rig.moves} moves, {rig.frames_used} frames, "
                    f"{rig.bench_span_s():.2f} bench s ({mode}); {rig.latency.text()}"
                )

    def new_rig(self, goal_handle: Any) -> RosRig:
        """The rig of one goal: the node's driver and inputs, the goal's cancel, the node's stop."""
        return RosRig(self.ctx.node, self.ctx.driver, self.ctx.inputs, self.ctx.p, goal_handle,
                      self.ctx.stopping)  # fmt: skip

    def new_session(
        self,
        sequence: str,
        rig: RosRig,
        bag: Any,
        progress: Callable[[ProgressEvent], None],
        settings: SessionSettings | None = None,
    ) -> CalibrationSession:
        """A session of one run on `rig` (settings: the node's parameters unless given)."""
        return CalibrationSession(
            sequence,
            rig,
            self.ctx.state,
            self.ctx.runner,
            sessions_dir=self.ctx.roots.roots["sessions"],
            reports_dir=self.ctx.roots.roots["reports"],
            settings=settings or SessionSettings.from_parameters(self.ctx.p),
            limits=self.ctx.driver.limits,
            recording=bag,
            events=self.ctx.outputs,
            progress=progress,
        )

    # -- the actions: goal -> request, progress -> feedback, outcome -> result ------------------

    def _execute_commission(self, goal_handle: Any, result: Any, bag: Any) -> Any:
        return execute_commission(self, goal_handle, result, bag)

    def _execute_scale(self, goal_handle: Any, result: Any, bag: Any) -> Any:
        goal, feedback = goal_handle.request, CalibrateScale.Feedback()

        def progress(e: ProgressEvent) -> None:
            feedback.progress, feedback.measurements, feedback.stage = (
                e.fraction, e.measurements, e.stage
            )  # fmt: skip
            goal_handle.publish_feedback(feedback)

        request = ScaleRequest(goal.width, goal.height, goal.repetitions, goal.apply)
        out = self._run("scale", run_scale, request, goal_handle, result, bag, progress)
        result.scale, result.scale_std = out.scale.scale, out.scale.scale_std
        result.scale_x, result.scale_y = out.scale.scale_x, out.scale.scale_y
        result.measurements = out.measurements
        result.dataset_path, result.report_path = out.dataset_path, out.report_path
        result.message = out.message
        goal_handle.succeed()
        return result

    def _execute_self(self, goal_handle: Any, result: Any, bag: Any) -> Any:
        goal = goal_handle.request
        feedback = SelfCalibrate.Feedback(poses=goal.poses or SELF_CALIBRATION_POSES)
        feedback.stage = "servo"

        def progress(e: ProgressEvent) -> None:
            feedback.progress, feedback.stage = e.fraction, e.stage
            if e.stage == "identify":
                feedback.cost = e.cost
            elif e.stage == "design":
                _design_feedback(feedback, e)
            else:
                feedback.pose, feedback.servo_iterations = e.pose, e.servo_iterations
                feedback.servo_error = e.servo_error
            goal_handle.publish_feedback(feedback)

        request = SelfRequest(
            goal.poses, goal.theta_step, goal.theta_start,
            (goal.target_u, goal.target_v) if goal.use_target else None,
            goal.tolerance, int(goal.seed), goal.apply, **_design_fields(goal),
            resume=self._resume_dataset(goal.resume_dataset),
        )  # fmt: skip
        out = self._run("self", run_self, request, goal_handle, result, bag, progress)
        result.poses_collected, result.poses_resumed = out.collected, out.resumed
        _bench_result(result, out.bench)
        return self._calibrated(goal_handle, result, out)

    def _execute_classical(self, goal_handle: Any, result: Any, bag: Any) -> Any:
        goal, feedback = goal_handle.request, ClassicalCalibrate.Feedback()
        feedback.stage = "collect"

        def progress(e: ProgressEvent) -> None:
            feedback.progress, feedback.stage = e.fraction, e.stage
            feedback.measurements = e.measurements
            if e.stage == "identify":
                feedback.cost = e.cost
            elif e.stage == "design":
                _design_feedback(feedback, e)
            goal_handle.publish_feedback(feedback)

        request = ClassicalRequest(
            goal.squares, goal.measurements, goal.side, int(goal.seed), goal.apply,
            **_design_fields(goal), resume=self._resume_dataset(goal.resume_dataset),
        )  # fmt: skip
        out = self._run("classical", run_classical, request, goal_handle, result, bag, progress)
        result.measurements_collected, result.measurements_resumed = out.collected, out.resumed
        _bench_result(result, out.bench)
        return self._calibrated(goal_handle, result, out)

    def _resume_dataset(self, requested: str) -> Any:
        """The goal's resume_dataset read inside the data roots (None: a fresh run)."""
        if not requested:
            return None
        try:
            return read_resume_dataset(self.ctx.roots, requested)
        except ResumeError as exc:
            raise Refused(f"cannot resume: {exc}") from exc

    def _calibrated(self, goal_handle: Any, result: Any, out: Any) -> Any:
        result.calibration = self.ctx.outputs.calibration_msg(out.calibration)
        result.dataset_path, result.report_path = out.dataset_path, out.report_path
        if out.not_applied:  # apply refused by the activation gate: aborted, the data kept
            return self._end(goal_handle, result, "abort", out.message)
        result.message = out.message
        goal_handle.succeed()
        return result

    def _execute_validate(self, goal_handle: Any, result: Any, bag: Any) -> Any:
        goal, feedback = goal_handle.request, Validate.Feedback()

        def progress(e: ProgressEvent) -> None:
            feedback.progress, feedback.point, feedback.cycle = e.fraction, e.point, e.cycle
            goal_handle.publish_feedback(feedback)

        request = ValidateRequest.from_lists(
            goal.model, goal.points_a, goal.points_b, goal.cycles, goal.theta
        )
        out = self._run("validate", run_validate, request, goal_handle, result, bag, progress)
        result.frame, summary = out.frame, out.summary
        for i, p in enumerate(summary.iso.points):
            sigma = summary.predicted_sigma_m[i] if summary.predicted_sigma_m else math.nan
            result.points.append(_iso_point(p, summary.to_m, sigma))
        result.ap_max_m, result.rp_max_m = summary.ap_max_m, summary.rp_max_m
        result.centroid_sigma_px = float(summary.centroid_sigma_px)
        if out.drift is not None:  # settings.validation_drift: one more drift observation
            self.ctx.outputs.publish_drift(out.drift)
        result.dataset_path, result.report_path = out.dataset_path, out.report_path
        result.message = out.message
        goal_handle.succeed()
        return result

    def _execute_reanchor(self, goal_handle: Any, result: Any, bag: Any) -> Any:
        goal, feedback = goal_handle.request, Reanchor.Feedback(stage="servo")

        def progress(e: ProgressEvent) -> None:
            feedback.progress, feedback.pose = e.fraction, e.pose
            goal_handle.publish_feedback(feedback)

        request = ReanchorRequest(
            int(goal.poses), goal.theta_start, goal.target_sigma,
            (goal.target_u, goal.target_v) if goal.use_target else None, goal.apply,
        )  # fmt: skip
        self._reanchored(goal_handle, result, bag, request, progress, "reanchor")
        goal_handle.succeed()
        return result

    def _reanchored(
        self, goal_handle: Any, result: Any, bag: Any, request: Any, progress: Any, source: str
    ) -> Any:
        """Run a re-anchor, fill `result` (a Reanchor.Result), publish the drift estimate."""
        out = self._run("reanchor", run_reanchor, request, goal_handle, result, bag, progress)
        r = out.result
        result.success = True
        result.tool_drift_m, result.tool_drift_sigma_m = r.tool_drift_m, r.tool_drift_sigma_m
        result.image_drift_px = r.image_drift_px
        result.image_drift_sigma_px = r.image_drift_sigma_px
        result.tip_shift_m, result.tip_shift_sigma_m = r.tip_shift_m, r.tip_shift_sigma_m
        result.components = list(DRIFT_COMPONENTS)
        result.offset = [float(v) for v in r.offset]
        result.covariance = [float(v) for row in r.covariance for v in row]
        result.poses, result.bench_s = r.n_poses, out.bench_s
        result.residual_rms_px = r.residual_rms_px
        result.calibration = self.ctx.outputs.calibration_msg(self.ctx.state.snapshot()[0])
        result.dataset_path, result.message = out.dataset_path, out.message
        self.ctx.outputs.publish_drift(
            DriftObservation(out.t_s, tuple(float(v) for v in r.offset),
                             tuple(tuple(float(v) for v in row) for row in r.covariance),
                             out.temperature_k, source),
            r,
        )  # fmt: skip
        return out

    def drift_check(self) -> None:
        """Timer: a re-anchor (apply) drift_check_period s after the last one ended, while no
        sequence runs."""
        period = float(self.ctx.p["drift_check_period"])
        now = self.ctx.now_s()
        cal, _ = self.ctx.state.snapshot()
        if period <= 0 or cal is None or not (cal.has_kinematics and cal.has_image):
            return
        last = self._last_drift_check
        if last is None or now < last:
            self._last_drift_check = now  # the period counts from when the check is on
            return
        if now - last < period or self.ctx.state.busy is not None:
            return
        self._last_drift_check = now
        result = Reanchor.Result()
        try:
            with self.ctx.state.running("drift check"):
                self._reanchored(
                    None, result, None, ReanchorRequest(apply=True), lambda _e: None, "check"
                )
            self.ctx.log().info(f"drift check: {result.message}")
        except Refused as exc:  # a sequence started meanwhile, or no calibration to check
            self.ctx.log().info(f"drift check skipped: {exc}")
        except Exception as exc:  # noqa: BLE001 - a failed check is logged, the node goes on
            self.ctx.driver.stop_stages()
            self.ctx.log().warning(f"drift check failed: {bounded(str(exc), MESSAGE_LIMIT)}")
        finally:
            # the period is the idle time between checks: a period shorter than a check
            # would otherwise run them back to back and refuse every sequence's goal
            self._last_drift_check = self.ctx.now_s()

    def _execute_identify_dataset(self, goal_handle: Any) -> Any:
        """IdentifyDataset: any size, feedback per DE generation, cancel stops the DE."""
        goal, result = goal_handle.request, IdentifyDataset.Result()
        feedback = IdentifyDataset.Feedback()

        def progress(generation: int, cost: float) -> None:
            feedback.generation, feedback.cost = int(generation), float(cost)
            goal_handle.publish_feedback(feedback)

        request = IdentifyRequest(
            goal.method, goal.dataset_path, goal.scale, int(goal.seed), goal.apply
        )
        result.calibration = self.ctx.outputs.calibration_msg(None)
        try:
            ctx = self.ctx
            with ctx.identifications.admit():  # beyond the bound: "refused: busy: ..."
                outcome = identify_dataset(
                    request, ctx.roots, ctx.state, ctx.runner, timeout=ctx.p["identify_timeout"],
                    cancelled=lambda: goal_handle.is_cancel_requested, progress=progress,
                    error_model=ctx.p["error_model"], repeatability=repeatability(ctx.p),
                )  # fmt: skip
        except Busy as exc:
            return self._end(goal_handle, result, "abort", f"refused: {exc}")
        except Cancelled as exc:
            return self._end(goal_handle, result, "cancel", str(exc))
        result.success = outcome.success
        result.calibration = self.ctx.outputs.calibration_msg(outcome.calibration)
        if not outcome.success:  # refused (the reason says why), or not made active
            return self._end(goal_handle, result, "abort", outcome.message)
        result.message = outcome.message
        goal_handle.succeed()
        return result

    def _execute_move_tool_tip(self, goal_handle: Any, result: Any, _bag: Any) -> Any:
        goal = goal_handle.request
        cal, drift_cov = self.ctx.state.compensated_with_covariance()  # drift model applied
        result.drift_compensated = drift_cov is not None
        if cal is None or not cal.has_kinematics:
            raise Refused("no active calibration with kinematic parameters")
        if not all(math.isfinite(v) for v in (goal.a, goal.b, goal.theta)):
            raise Refused("target and theta must be finite")
        if goal.frame not in ("robot", "image"):
            raise Refused(f"frame must be 'robot' or 'image', got {bounded(repr(goal.frame), 40)}")
        if goal.frame == "image" and not cal.has_image:
            raise Refused("the active calibration does not relate robot and image frames")
        try:
            x, y, pred = tool_tip_joints(
                cal, goal.frame, goal.a, goal.b, goal.theta, self.ctx.driver.limits,
                repeatability(self.ctx.p), drift_cov,
            )  # fmt: skip
        except UnreachableError as exc:
            raise ProcedureError(f"target unreachable: {exc}") from exc
        feedback = MoveToolTip.Feedback(stage="move")
        goal_handle.publish_feedback(feedback)
        rig = self.new_rig(goal_handle)
        joints = UnidirectionalRig(rig, self.ctx.p["approach_margin"]).move(x, y, goal.theta)
        result.x, result.y, result.theta = joints.x, joints.y, joints.theta
        result.u = result.v = result.error_m = math.nan
        fill_covariances(result, pred)
        if goal.measure:
            feedback.stage = "measure"
            goal_handle.publish_feedback(feedback)
            self._measure_tool_tip(rig, cal, goal, result)
        result.message = (
            f"tool tip moved to ({goal.a:.6g}, {goal.b:.6g}) {goal.frame} frame"
            + (f", measured error {result.error_m * 1e6:.3f} um" if goal.measure else "")
            + (" (extended model)" if pred.extended else "")
        )
        goal_handle.succeed()
        return result

    def _measure_tool_tip(self, rig: RosRig, cal: Any, goal: Any, result: Any) -> None:
        """The sphere after a MoveToolTip: its centroid and the error from the target [m]."""
        centroid, _ = measure_found(rig, "after the move")
        result.measured = True
        result.u, result.v = centroid.u, centroid.v
        if goal.frame == "image":
            result.error_m = math.hypot(centroid.u - goal.a, centroid.v - goal.b) * cal.scale
        elif cal.has_image:
            p = image_to_robot(np.array([centroid.u, centroid.v]), camera_of(cal))
            result.error_m = math.hypot(p[0] - goal.a, p[1] - goal.b)


def _design_fields(goal: Any) -> dict[str, Any]:
    """A self or classical goal's design fields as request fields (Refused if malformed)."""
    return {
        "design": str(goal.design),
        "target_sigma": target_sigma_pairs(goal.target_sigma_names, goal.target_sigma_values),
        "max_bench_s": float(goal.max_bench_s),
    }


def _design_feedback(feedback: Any, e: ProgressEvent) -> None:
    """Stage "design": the σ the design predicts, before any motion."""
    feedback.predicted_names = [n for n, _ in e.predicted]
    feedback.predicted_sigma = [float(v) for _, v in e.predicted]


def _bench_result(result: Any, bench: Any) -> None:
    """A run's `run_common.BenchRecord` in a SelfCalibrate / ClassicalCalibrate result."""
    result.predicted_names = list(bench.predicted_sigma)
    result.predicted_sigma = [float(v) for v in bench.predicted_sigma.values()]
    result.predicted_bench_s = float(bench.predicted_bench_s)
    result.bench_s = float(bench.bench_s)
    result.frames = int(bench.frames)
    result.frames_per_pose = float(bench.frames_per_pose)


def _iso_point(
    p: Any, to_m: Callable[[float], float], predicted_sigma_m: float = math.nan
) -> Iso9283Point:
    """One ISO 9283 test point (`iso9283.PointResult`) as a message, with its predicted σ [m]."""
    msg = Iso9283Point()
    msg.target_a, msg.target_b = float(p.commanded[0]), float(p.commanded[1])
    msg.barycentre_a, msg.barycentre_b = float(p.barycentre[0]), float(p.barycentre[1])
    msg.attained_a = [float(v) for v in p.attained[:, 0]]
    msg.attained_b = [float(v) for v in p.attained[:, 1]]
    msg.ap, msg.rp = float(p.ap), float(p.rp)
    msg.ap_m, msg.rp_m = to_m(p.ap), to_m(p.rp)
    msg.predicted_sigma_m = float(predicted_sigma_m)
    return msg
