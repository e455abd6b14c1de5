"""A simulated graph ends when the process that started it is killed (even by SIGKILL).

A benchmark or `self_calib --sim` killed from outside used to leave its four nodes
running (and loading the 2-core machine for every later run). Real processes, no mock.
"""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from xyt_testing.wait import wait_for

pytestmark = pytest.mark.ros

STARTER = """
import sys, time
from pathlib import Path
from xyt_calibration.sim_graph import SimGraph
graph = SimGraph(nodes=["sim_stage"], log_dir=Path(sys.argv[1])).start()
print(graph.processes["sim_stage"].pid, flush=True)
time.sleep(600)
"""


def _gone(pid: int) -> bool:
    """No such process, or a zombie (exited, not yet reaped by its new parent)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return True
    return state in ("Z", "X")


def test_graph_nodes_exit_when_their_starter_is_killed(tmp_path):
    starter = subprocess.Popen(
        [sys.executable, "-c", STARTER, str(tmp_path)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    node_pid = None
    try:
        line = starter.stdout.readline()  # the starter prints as soon as the node is spawned
        node_pid = int(line)
        log = tmp_path / "sim_stage.log"
        # up and spinning first (its start-up line), so the kill is not during start-up
        wait_for(lambda: log.is_file() and "sim_stage" in log.read_text(errors="replace"),
                 120.0, "sim_stage started")  # fmt: skip
        assert not _gone(node_pid)
        starter.send_signal(signal.SIGKILL)
        starter.wait(timeout=30)
        wait_for(lambda: _gone(node_pid), 60.0, "sim_stage ended after its starter was killed")
        assert "the process that started this node is gone" in log.read_text(errors="replace")
    finally:
        if starter.poll() is None:
            starter.kill()
            starter.wait(timeout=30)
        if node_pid is not None and not _gone(node_pid):
            os.killpg(node_pid, signal.SIGKILL)
