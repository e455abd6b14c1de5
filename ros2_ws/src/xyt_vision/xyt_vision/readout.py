"""How fast an interline CCD reads an area of interest: frame rate against AOI height. No ROS.

A CCD shifts every row of the sensor out; rows inside the AOI are read (digitised, slow),
rows outside it are only dumped (fast). Allied Vision's technical manuals give, per model,
the sensor's theoretical maximum frame rate as

    frame rate = 1 / (t0 + h * t_row + (H - h) * t_dump)

against the AOI height h (Stingray Technical Manual V4.4.4, "Frame rates Format_7":
one formula, figure and table per model, e.g. Stingray F-080, 222 us + h x 40.50 us +
(778 - h) x 7.00 us; F-145, 450.00 us + h x 59.36 us + (1051 - h) x 10.92 us). The
paper's bench camera is of the F-125 class: Sony ICX445, 1292 x 964 px, 3.75 um pixels.
Its figures here are the Guppy PRO F-125 technical manual's (V4.x, Formula 14; the same
ICX445 sensor): t0 = 189.28 us, t_row = 33.19 us, t_dump = 5.03 us, H = 978 rows (the
964 active rows and the dummy rows the formula counts), 31.00 frames/s at the full 964
rows, 37.40 at 768, 84.27 at 240, 193.61 at 2 (the manual's table). The rate is also
limited by the exposure (a frame cannot be shorter than its exposure) and by the
configured frame rate; the bus bandwidth limit is left out (the manuals' RAW8 columns sit
within 1 frame/s of the CCD column at these sizes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class CcdReadout:
    """The readout-time model of one CCD (seconds; rows)."""

    name: str
    t0_s: float
    t_row_s: float
    t_dump_s: float
    total_rows: int  # H: the rows the formula counts (active plus dummy)
    active_rows: int  # the sensor's image height
    active_columns: int

    def readout_s(self, aoi_height: int) -> float:
        """Seconds to read an AOI of `aoi_height` rows (the formula's denominator)."""
        if not 1 <= aoi_height <= self.active_rows:
            raise ValueError(f"AOI height {aoi_height} outside 1..{self.active_rows} rows")
        h = int(aoi_height)
        return self.t0_s + h * self.t_row_s + (self.total_rows - h) * self.t_dump_s

    def max_frame_rate(self, aoi_height: int, exposure_s: float = 0.0) -> float:
        """Frames per second at that AOI height, also limited by the exposure [Hz]."""
        if not (math.isfinite(exposure_s) and exposure_s >= 0.0):
            raise ValueError(f"exposure must be >= 0 s, got {exposure_s}")
        return 1.0 / max(self.readout_s(aoi_height), exposure_s)


STINGRAY_F125 = CcdReadout(
    name="stingray_f125",
    t0_s=189.28e-6,
    t_row_s=33.19e-6,
    t_dump_s=5.03e-6,
    total_rows=978,
    active_rows=964,
    active_columns=1292,
)
"""The paper's F-125 class of sensor (Sony ICX445; figures in the module text)."""

READOUT_MODELS = {"stingray_f125": STINGRAY_F125}


def frame_rate(
    model: CcdReadout | None, configured_hz: float, aoi_height: int, exposure_s: float = 0.0
) -> float:
    """The simulated camera's frame rate [Hz]: the configured one, capped by the exposure
    and, with a readout model, by the CCD reading `aoi_height` rows (the simulated
    1024 x 768 image is itself an AOI of the 964-row CCD: 37.40 frames/s at most)."""
    rate = float(configured_hz)
    if exposure_s > 0.0:
        rate = min(rate, 1.0 / exposure_s)
    if model is not None:
        rate = min(rate, model.max_frame_rate(aoi_height, exposure_s))
    return rate
