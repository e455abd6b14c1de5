"""Child process of test_bag_recovery: writes a session bag until it is killed.

Usage: python bag_kill_writer.py BAG PAUSE_AT. Writes joint states at 50 Hz of
receive time (20 ms apart) and, every 25th message, a Measurement, printing
``written <n> <stamp_ns>`` after each message. After PAUSE_AT messages it
stops writing and waits on stdin (an idle recorder between poses) until the
test kills it with SIGKILL; it never closes the bag.
"""

from __future__ import annotations

import sys

import numpy as np
from xyt_bags.bag_typestore import default_message, ns_to_stamp
from xyt_bags.bag_writer import BagWriter

START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 20_000_000  # 50 Hz


def main() -> None:
    path, pause_at = sys.argv[1], int(sys.argv[2])
    with BagWriter(path, custom_data={"xyt_calibration.seed": "7"}) as writer:
        store = writer.typestore
        writer.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
        writer.add_topic("/xyt_calibration/measurements", "xyt_interfaces/msg/Measurement")
        for n in range(pause_at):
            t = START_NS + n * PERIOD_NS
            header = default_message("std_msgs/msg/Header", store, stamp=ns_to_stamp(t, store))
            js = default_message(
                "sensor_msgs/msg/JointState",
                store,
                header=header,
                name=["x", "y", "theta"],
                position=np.array([n * 1e-6, -n * 1e-6, n * 1e-3]),
            )
            writer.write("/xyt/joint_states", js, t)
            if n % 25 == 0:
                m = default_message(
                    "xyt_interfaces/msg/Measurement",
                    store,
                    header=header,
                    sequence="self",
                    index=n // 25,
                    x=n * 1e-6,
                    y=-n * 1e-6,
                    theta=n * 1e-3,
                )
                writer.write("/xyt_calibration/measurements", m, t)
            print(f"written {n} {t}", flush=True)
        print("paused", flush=True)
        sys.stdin.readline()  # killed here
        raise SystemExit("the test should have killed this process")


if __name__ == "__main__":
    main()
