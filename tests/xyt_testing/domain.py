"""Give each test process its own ROS_DOMAIN_ID, with discovery kept on localhost.

Concurrent pytest runs on one machine (CI, developers, benchmarks) must not see
each other's nodes. A domain is claimed by holding an exclusive `flock` on a
file under the system temp dir for the life of the process; the lock is
released by the kernel when the process ends, however it ends.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

# 0 is the default domain a user's own ROS graph is likely on; stay clear of it.
# Domains 1..101 are valid on Linux with the default port mapping.
_FIRST, _LAST = 1, 101
_held: list[int] = []  # file descriptors kept open while the process lives


def claim_domain_id() -> int:
    """Claim a free ROS_DOMAIN_ID for this process and export it (idempotent)."""
    if os.environ.get("XYT_TEST_DOMAIN_CLAIMED") == str(os.getpid()):
        return int(os.environ["ROS_DOMAIN_ID"])
    lock_dir = Path(tempfile.gettempdir()) / "xyt-ros-domains"
    lock_dir.mkdir(exist_ok=True)
    start = _FIRST + os.getpid() % (_LAST - _FIRST + 1)
    for k in range(_LAST - _FIRST + 1):
        domain = _FIRST + (start - _FIRST + k) % (_LAST - _FIRST + 1)
        fd = os.open(lock_dir / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _held.append(fd)
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ["XYT_TEST_DOMAIN_CLAIMED"] = str(os.getpid())
        return domain
    raise RuntimeError(f"no free ROS domain id in {_FIRST}..{_LAST} (lock files in {lock_dir})")
