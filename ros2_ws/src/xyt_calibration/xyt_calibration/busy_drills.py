"""Drills of a busy cell: request bursts and a second instance (its tests, benchmarks).

- `busy_files(folder)`: a store with a physical calibration and a sessions folder with a
  short self-calibration dataset (`DATASET`).
- `busy_node(files)`: calibration_node on them (no driver, no camera needed).
- `second_instance(files)`: a second calibration_node on the same store: "refused" (it
  ended at start, naming the holder) or "served".

The bursts themselves: `xyt_testing.bursts`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from xyt_testing.ros import NodeProcess

#: the dataset the identification bursts use (a file in the sessions folder)
DATASET = "self.csv"


@dataclass
class BusyFiles:
    """The data roots of a busy drill."""

    work: Path
    store: Path
    sessions: Path
    reports: Path

    def params(self) -> dict[str, Any]:
        """calibration_node's parameters for these roots."""
        return {
            "store_dir": str(self.store),
            "data_dir": str(self.sessions),
            "report_dir": str(self.reports),
            "record_sessions": False,
            "service_timeout": 0.5,
            "identify_timeout": 60.0,
        }


def busy_files(folder: Path) -> BusyFiles:
    """A store with an active physical calibration and a 12-pose self-calibration dataset."""
    import numpy as np
    from xyt_core.protocol.synthetic import self_calibration_dataset
    from xyt_core.records.calibration import Calibration, calibration_yaml

    work = Path(folder)
    files = BusyFiles(work, work / "store", work / "sessions", work / "reports")
    for d in (files.store, files.sessions, files.reports):
        d.mkdir(parents=True, exist_ok=True)
    cal = Calibration(method="self", gamma=0.01, length=0.012, tau=1.0, scale=1.2e-6)
    (files.store / "calibration.yaml").write_text(calibration_yaml(cal))
    syn = self_calibration_dataset(thetas=np.radians(np.arange(12) * 30.0), seed=4)
    syn.write_csv(files.sessions / DATASET)
    return files


def busy_node(files: BusyFiles, **params: Any) -> NodeProcess:
    """calibration_node on `files`' roots."""
    return NodeProcess("xyt_calibration", "calibration_node", params={**files.params(), **params})


def second_instance(
    files: BusyFiles, ready: Callable[[], None] | None = None, timeout: float = 60.0
) -> tuple[str, str]:
    """A second calibration_node on `files`' store beside a running one: ("refused", its
    output) when it ended at start, ("served", its output) when it was still up after
    `ready()` (a call that the first one answered) returned."""
    second = NodeProcess("xyt_calibration", "calibration_node", params=files.params())
    try:
        try:
            second.wait(timeout)
        except TimeoutError:
            if ready is not None:
                ready()
            return ("served" if second.returncode is None else "refused"), second.output()
        return "refused", second.output()
    finally:
        second.stop()
