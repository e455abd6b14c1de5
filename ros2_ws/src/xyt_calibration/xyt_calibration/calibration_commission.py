"""calibration_node's Commission action: the goal -> `commissioning.CommissionRequest`, the
node as its `commissioning.CommissionHost`, progress -> feedback, outcome -> result.

The orchestration is ROS-free (``xyt_core.protocol.commissioning``); each step is one of
the runs the other actions serve, on a session of the node's (`CalibrationActions`'
``new_session``), in the one session bag of the goal. What is ROS here: the driver's
referenced flags (``/xyt/controller_info``) and its ``/xyt/reference`` action.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from action_msgs.msg import GoalStatus
from xyt_common import requests
from xyt_common.rclpy_fixes import SafeActionClient
from xyt_core.model.names import AXES
from xyt_core.protocol.commissioning import (
    MAX_RECORD_BYTES,
    STEPS,
    CommissionRequest,
    new_record,
    read_record,
    run_commissioning,
)
from xyt_core.protocol.resume import ResumeError, read_resume_dataset
from xyt_core.protocol.rig import Cancelled, MoveFailed, ProcedureError
from xyt_core.protocol.run_classical import ClassicalRequest
from xyt_core.protocol.run_common import DESIGN_OPTIMAL, DESIGN_PAPER
from xyt_core.protocol.run_scale import ScaleRequest
from xyt_core.protocol.run_self import SelfRequest
from xyt_core.protocol.session import SessionSettings
from xyt_core.protocol.state import Refused
from xyt_core.records.data_roots import DataPathError
from xyt_interfaces.action import Commission, Reference
from xyt_interfaces.srv import GetControllerInfo

from xyt_calibration.calibration_context import CalibrationContext

__all__ = ["NodeHost", "execute_commission", "make_reference_client", "request_of"]

#: [s] the longest a reference run may take (the M-111's 15 mm at its reference speed)
REFERENCE_TIMEOUT_S = 300.0


def request_of(goal: Any, roots: Any) -> CommissionRequest:
    """The goal's per-step options as a request (Refused if malformed), its record read."""
    default = CommissionRequest()
    design = str(goal.classical_design) or DESIGN_OPTIMAL
    if design not in (DESIGN_OPTIMAL, DESIGN_PAPER):
        raise Refused(f"classical_design must be '', 'optimal' or 'paper', got {design[:20]!r}")
    budget = float(goal.classical_max_bench_s) or default.classical.max_bench_s
    classical = ClassicalRequest(
        measurements=int(goal.classical_measurements), seed=int(goal.seed), design=design,
        max_bench_s=budget if design == DESIGN_OPTIMAL else 0.0,
    )  # fmt: skip
    resume = None
    if goal.resume:
        try:
            path = roots.resolve(goal.resume, root="sessions")
            text = roots.read_text(goal.resume, max_bytes=MAX_RECORD_BYTES, root="sessions")
        except DataPathError as exc:
            raise Refused(f"cannot resume: {exc}") from exc
        resume = read_record(Path(path), text)
    return CommissionRequest(
        scale=ScaleRequest(repetitions=int(goal.scale_repetitions)),
        self_request=SelfRequest(
            poses=int(goal.self_poses), theta_step=float(goal.self_theta_step), seed=int(goal.seed)
        ),  # fmt: skip
        classical=classical,
        cycles=int(goal.cycles) or default.cycles,
        error_model=str(goal.error_model) or default.error_model,
        reference=not goal.skip_reference,
        resume=resume,
    )


class NodeHost:
    """The node as a `commissioning.CommissionHost` for one goal."""

    def __init__(self, actions: Any, goal_handle: Any, bag: Any) -> None:
        self.actions, self.goal_handle, self.bag = actions, goal_handle, bag
        ctx: CalibrationContext = actions.ctx
        self.ctx = ctx
        self.state = ctx.state
        self.settings = SessionSettings.from_parameters(ctx.p)
        self.sessions_dir = ctx.roots.roots["sessions"]
        self.reports_dir = ctx.roots.roots["reports"]

    def unreferenced(self) -> tuple[str, ...]:
        driver = self.ctx.driver
        try:
            info = driver._call(driver.info_client, GetControllerInfo.Request(),
                                "/xyt/controller_info")  # fmt: skip
        except MoveFailed as exc:
            raise MoveFailed(f"cannot ask the driver which axes are referenced: {exc}") from exc
        flags = list(info.referenced)
        if len(flags) != len(AXES):
            return ()  # the driver does not say: its move refusals will
        return tuple(a for a, ok in zip(AXES, flags, strict=True) if not ok)

    def reference(self, axes: tuple[str, ...]) -> float:
        client = self.actions.reference_client
        if not client.wait_for_server(timeout_sec=self.ctx.p["service_timeout"]):
            raise MoveFailed("the driver's /xyt/reference action is not available")
        goal = Reference.Goal(**{a: a in axes for a in AXES})
        start = self.ctx.now_s()

        def abort() -> str | None:
            if self.goal_handle.is_cancel_requested:
                raise Cancelled("cancelled while referencing")
            return None

        try:
            handle = requests.wait_future(client.send_goal_async(goal),
                                          self.ctx.p["service_timeout"], "the reference goal",
                                          abort=abort)  # fmt: skip
            if not handle.accepted:
                raise MoveFailed("the driver rejected the reference goal")
            response = requests.wait_result(handle, REFERENCE_TIMEOUT_S, "the reference",
                                            abort=abort)  # fmt: skip
        except Cancelled:
            self.ctx.driver.stop_stages()
            raise
        except requests.RequestTimeout as exc:
            self.ctx.driver.stop_stages()
            raise MoveFailed(str(exc)) from exc
        if response.status != GoalStatus.STATUS_SUCCEEDED:
            raise MoveFailed(f"the reference failed: {response.result.message or 'no reason'}")
        return self.ctx.now_s() - start

    def session(self, sequence: str, settings: SessionSettings, progress: Any) -> Any:
        rig = self.actions.new_rig(self.goal_handle)
        return self.actions.new_session(sequence, rig, self.bag, progress, settings)

    def resume_dataset(self, path: str) -> Any:
        try:
            return read_resume_dataset(self.ctx.roots, path)
        except ResumeError as exc:
            raise Refused(f"cannot resume: {exc}") from exc

    def urdf_path(self) -> str:
        return str(self.state.store.urdf_path)


def make_reference_client(ctx: CalibrationContext) -> Any:
    """The driver's /xyt/reference action client (one for the node's life)."""
    return SafeActionClient(ctx.node, Reference, "/xyt/reference", callback_group=ctx.group)


def execute_commission(actions: Any, goal_handle: Any, result: Any, bag: Any) -> Any:
    """The Commission goal on the node (run under `CalibrationActions._guarded`)."""
    request = request_of(goal_handle.request, actions.ctx.roots)
    host = NodeHost(actions, goal_handle, bag)
    feedback = Commission.Feedback(steps=len(STEPS))
    last = {"t": 0.0}

    def progress(p: Any) -> None:
        now = time.monotonic()
        if p.status == "running" and p.fraction not in (0.0, 1.0) and now - last["t"] < 0.2:
            return  # at most 5 feedbacks a second: a DE's generations come faster
        last["t"] = now
        feedback.step, feedback.step_index, feedback.status = p.step, p.index, p.status
        feedback.step_progress = float(p.fraction)
        feedback.step_eta_s, feedback.eta_s = float(p.eta_s), float(p.total_eta_s)
        feedback.detail = p.event.stage if p.event is not None else p.status
        goal_handle.publish_feedback(feedback)

    record = request.resume or new_record(host.sessions_dir)
    try:
        out = run_commissioning(host, replace(request, resume=record), progress)
    except (ProcedureError, Refused) as exc:
        _fill_steps(result, record)
        if record.path.exists():  # (a goal refused before the first step left none)
            exc.args = (f"{exc}; resume with the record {record.path}",)
        raise
    _fill_steps(result, out.record)
    v = out.verdict
    result.active_model, result.ap_m, result.rp_m = v.model, v.ap_m, v.rp_m
    result.predicted_sigma_m = [float(s) for s in v.predicted_sigma_m]
    result.measured_sigma_m = [float(s) for s in v.measured_sigma_m]
    result.calibration = actions.ctx.outputs.calibration_msg(out.calibration)
    result.report_path, result.urdf_path = out.report_path, out.urdf_path
    result.message = out.message
    goal_handle.succeed()
    return result


def _fill_steps(result: Any, record: Any) -> None:
    """Each step's status, bench seconds and report; where the record is."""
    result.steps = list(STEPS)
    result.step_status = [record.steps[s].status for s in STEPS]
    result.step_bench_s = [float(record.steps[s].bench_s) for s in STEPS]
    result.step_reports = [record.steps[s].report_path for s in STEPS]
    result.bench_s = float(sum(b for b in result.step_bench_s if math.isfinite(b)))
    result.record_path = str(record.path)
