"""The calibration store: the active calibration, its URDF and every saved version.

`CalibrationStore` keeps the active calibration in `<directory>/calibration.yaml`, the
URDF of it beside it in `<directory>/calibration.urdf`
(`xyt_core.model.urdf.calibration_urdf`) and every saved version in
`<directory>/history/calibration-<UTC timestamp>.yaml`. The directory is a data root
of its own (`DataRoots`): every file is read and written through it, so a
`calibration.yaml` or `history` that is a symbolic link out of it is refused, never
followed. A save writes the history version, `calibration.yaml` and the URDF all or
none (`DataRoots.write_many`): a full disk, a file size limit or a read-only
directory (mode bits checked, also for root) leaves the store as it was. No ROS import.
"""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path

from xyt_core.model.kinematics import JointLimits
from xyt_core.model.urdf import DRIVER_LIMITS, calibration_urdf
from xyt_core.records.calibration import (
    Calibration,
    CalibrationFileError,
    calibration_yaml,
    read_calibration,
)
from xyt_core.records.data_roots import DataPathError, DataRoots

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

    def _roots(self, create: bool = False) -> DataRoots | None:
        """The directory as a data root; None when it does not exist (and not `create`)."""
        if not create and not self.directory.expanduser().is_dir():
            return None
        return DataRoots({"store": self.directory}, create=create)

    def exists(self) -> bool:
        return self.active_path.is_file()

    def load(self) -> Calibration | None:
        """The active calibration, or None when none was saved yet.

        CalibrationFileError when it is malformed, not physical, not a regular file, or a
        symbolic link out of the directory.
        """
        try:
            roots = self._roots()
        except DataPathError as exc:
            raise CalibrationFileError(f"calibration store: {exc}") from None
        if roots is None:
            return None
        try:
            os.stat(self.active_path, follow_symlinks=False)
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise CalibrationFileError(f"{self.active_path}: {exc.strerror}") from None
        return read_calibration(self.active_path, roots)

    def save(self, calibration: Calibration, limits: JointLimits | None = None) -> Path:
        """Make `calibration` active; the version is also kept in history. Returns the path.

        Also writes its URDF to `urdf_path` with the joint `limits` (default: the
        driver configuration's, `urdf.DRIVER_LIMITS`). All three files or none:
        DataPathError (a ValueError) says why nothing was saved.
        """
        roots = self._roots(create=True)
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        history = f"{self.HISTORY}/calibration-{stamp}.yaml"
        n = 1
        while os.path.lexists(self.directory / history):
            history = f"{self.HISTORY}/calibration-{stamp}-{n}.yaml"
            n += 1
        text = calibration_yaml(calibration).encode("utf-8")
        urdf = calibration_urdf(calibration, limits or DRIVER_LIMITS).xml.encode("utf-8")
        roots.write_many(
            [(history, text), (self.ACTIVE, text), (self.URDF, urdf)],
            parents=True,
            overwrite=(False, True, True),
        )
        return self.active_path

    def history(self) -> list[Path]:
        """Saved versions, oldest first (none when `history` is not a folder of the store)."""
        if self.history_dir.is_symlink() or not self.history_dir.is_dir():
            return []
        return sorted(p for p in self.history_dir.glob("calibration-*.yaml") if not p.is_symlink())
