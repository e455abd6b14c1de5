"""The calibration store: the active calibration, its URDF and every saved version.

`CalibrationStore` keeps the active calibration in `<directory>/calibration.yaml`, the
URDF of it beside it in `<directory>/calibration.urdf`
(`xyt_core.model.urdf.calibration_urdf`) and every saved version in
`<directory>/history/calibration-<UTC timestamp>.yaml`; files are written
atomically (`xyt_core.records.calibration.write_calibration`). No ROS import.
"""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path

from xyt_core.model.kinematics import JointLimits
from xyt_core.model.urdf import DRIVER_LIMITS, write_calibration_urdf
from xyt_core.records.calibration import Calibration, read_calibration, write_calibration

__all__ = ["DEFAULT_DIRECTORY", "CalibrationStore"]

#: Where the calibration node keeps its store unless told otherwise (~ expanded by the user).
DEFAULT_DIRECTORY = "~/.xyt/calibration"


class CalibrationStore:
    """`calibration.yaml` (active, with its `calibration.urdf`) plus `history/` (every version)."""

    ACTIVE = "calibration.yaml"
    URDF = "calibration.urdf"
    HISTORY = "history"

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)

    @property
    def active_path(self) -> Path:
        return self.directory / self.ACTIVE

    @property
    def urdf_path(self) -> Path:
        return self.directory / self.URDF

    @property
    def history_dir(self) -> Path:
        return self.directory / self.HISTORY

    def exists(self) -> bool:
        return self.active_path.is_file()

    def load(self) -> Calibration | None:
        """The active calibration, or None when none was saved yet (malformed: raises)."""
        if not self.exists():
            return None
        return read_calibration(self.active_path)

    def save(self, calibration: Calibration, limits: JointLimits | None = None) -> Path:
        """Make `calibration` active; the version is also kept in history. Returns the path.

        Also writes its URDF to `urdf_path` with the joint `limits` (default: the
        driver configuration's, `urdf.DRIVER_LIMITS`).
        """
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        history = self.history_dir / f"calibration-{stamp}.yaml"
        n = 1
        while history.exists():
            history = self.history_dir / f"calibration-{stamp}-{n}.yaml"
            n += 1
        write_calibration(history, calibration)
        path = write_calibration(self.active_path, calibration)
        write_calibration_urdf(self.urdf_path, calibration, limits or DRIVER_LIMITS)
        return path

    def history(self) -> list[Path]:
        """Saved versions, oldest first."""
        if not self.history_dir.is_dir():
            return []
        return sorted(self.history_dir.glob("calibration-*.yaml"))
