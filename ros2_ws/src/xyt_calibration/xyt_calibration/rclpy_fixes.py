"""Workarounds for races in rclpy (Jazzy), in one place: every node, CLI and test uses these.

- `SafeActionClient`: an ActionClient that never loses a goal, result or cancel response.
- `spin`: `executor.spin()` that survives a subscription destroyed while spinning.
"""

from __future__ import annotations

import threading
from typing import Any

from rclpy.action import ActionClient


class SafeActionClient(ActionClient):
    """rclpy's ActionClient with its request bookkeeping serialised.

    In Jazzy's rclpy, `send_goal_async` sends the request *before* it registers the
    sequence number, so with a multi-threaded executor the response can be
    processed in between and is dropped ("Ignoring unexpected goal response"),
    leaving the future pending forever; the same holds for result and cancel
    requests. Sending and processing under one lock closes the gap.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._xyt_lock = threading.RLock()

    def send_goal_async(self, *args: Any, **kwargs: Any) -> Any:
        with self._xyt_lock:
            return super().send_goal_async(*args, **kwargs)

    def _cancel_goal_async(self, goal_handle: Any) -> Any:
        with self._xyt_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle: Any) -> Any:
        with self._xyt_lock:
            return super()._get_result_async(goal_handle)

    async def execute(self, taken_data: Any) -> None:
        with self._xyt_lock:
            await super().execute(taken_data)


def spin(executor: Any) -> None:
    """`executor.spin()` that survives rclpy's destroy race.

    rclpy (Jazzy) raises InvalidHandle out of `spin()` when a subscription (or
    its event handler) is destroyed while another executor thread is building
    its wait set; the executor itself is intact, so spinning simply resumes.
    """
    import rclpy
    from rclpy.exceptions import InvalidHandle

    while True:
        try:
            executor.spin()
            return
        except InvalidHandle:
            if not rclpy.ok(context=executor.context):
                return
