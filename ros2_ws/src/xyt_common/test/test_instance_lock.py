"""One node per resource (`xyt_common.instance_lock`): a second taker is refused naming the
live holder; a lock left by a killed process is taken over."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
from xyt_common.instance_lock import InstanceLock, InstanceLockError, port_lock_path


def test_a_second_taker_is_refused_naming_the_holder(tmp_path):
    path = tmp_path / "store.lock"
    first = InstanceLock(path, "/calibration_node", what="the store").acquire()
    with pytest.raises(InstanceLockError) as err:
        InstanceLock(path, "/other_node", what="the store").acquire()
    assert f"pid {os.getpid()} (/calibration_node)" in str(err.value)
    assert str(err.value).startswith("the store is in use by")
    first.release()
    with InstanceLock(path, "/other_node") as second:  # released: free again
        assert second.held
        assert path.read_text() == f"{os.getpid()} /other_node\n"


def test_a_lock_file_that_is_a_symlink_is_not_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep\n")
    (tmp_path / "store.lock").symlink_to(victim)
    with pytest.raises(InstanceLockError, match="cannot lock"):
        InstanceLock(tmp_path / "store.lock", "/calibration_node").acquire()
    assert victim.read_text() == "keep\n"


def test_two_names_of_one_port_share_one_lock(tmp_path):
    device = tmp_path / "ttyUSB0"
    device.write_text("")
    (tmp_path / "pi_x").symlink_to(device)
    assert port_lock_path(str(tmp_path / "pi_x"), tmp_path) == port_lock_path(str(device), tmp_path)
    url = port_lock_path("socket://10.0.0.2:4001", tmp_path)
    assert url.name == "xyt-port-socket_10.0.0.2_4001.lock"


HOLD = """
import sys, time
from xyt_common.instance_lock import InstanceLock
InstanceLock(sys.argv[1], "/driver_node").acquire()
print("held", flush=True)
time.sleep(600)
"""


@pytest.mark.ros  # starts a process
def test_a_killed_holders_lock_is_taken_over(tmp_path):
    path = tmp_path / "port.lock"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(InstanceLockError, match=rf"pid {holder.pid} \(/driver_node\)"):
            InstanceLock(path, "/driver_node").acquire()
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
        lock = InstanceLock(path, "/driver_node").acquire()  # stale: taken over
        assert path.read_text() == f"{os.getpid()} /driver_node\n"
        lock.release()
    finally:
        if holder.poll() is None:
            holder.kill()
        holder.wait(timeout=30)
        holder.stdout.close()
