"""node_runner.watch_parent: a node ends when the process that started it is gone."""

import subprocess
import sys
import threading

import pytest
from xyt_common.node_runner import PARENT_ENV, watch_parent


@pytest.mark.ros
def test_the_callback_runs_once_the_named_process_is_gone():
    starter = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    fired = threading.Event()
    try:
        thread = watch_parent(fired.set, {PARENT_ENV: str(starter.pid)})
        assert thread is not None and thread.daemon
        assert not fired.wait(1.5)  # alive: polled at least once, nothing happens
    finally:
        starter.kill()
        starter.wait(timeout=30)  # reaped: a zombie still answers kill 0
    assert fired.wait(30.0)
    thread.join(timeout=30.0)
    assert not thread.is_alive()


def test_nothing_is_watched_without_a_valid_process_id(capsys):
    assert watch_parent(lambda: None, {}) is None
    for bad in ("abc", "-4", "0"):
        assert watch_parent(lambda: None, {PARENT_ENV: bad}) is None
        assert f"ignoring {PARENT_ENV}" in capsys.readouterr().err


@pytest.mark.parametrize("pid", [2**22 + 12345])  # above Linux's default pid_max: never alive
def test_a_process_already_gone_fires_at_once(pid):
    fired = threading.Event()
    watch_parent(fired.set, {PARENT_ENV: str(pid)})
    assert fired.wait(10.0)


#: a node built, then Ctrl-C before its spin starts (a test or a user stopping a node
#: the moment it logs "active"): run_node's clean path, not a traceback and exit -2
_CTRL_C_BEFORE_SPIN = """
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from xyt_common import node_runner

added = SingleThreadedExecutor.add_node

def add_node(self, node):
    added(self, node)
    raise KeyboardInterrupt

SingleThreadedExecutor.add_node = add_node
rc = node_runner.run_node("t", "t", lambda: Node("ctrl_c_before_spin"), ["t"],
                          single_threaded=True, on_exit=lambda node: print("on_exit ran"))
print("rc", rc)
"""


@pytest.mark.ros
def test_ctrl_c_between_construction_and_spin_ends_cleanly():
    proc = subprocess.run(
        [sys.executable, "-c", _CTRL_C_BEFORE_SPIN],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["on_exit", "ran", "rc", "0"], proc.stdout + proc.stderr
