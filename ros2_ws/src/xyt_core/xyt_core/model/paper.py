"""The paper's constants: its protocol, its bench and its published figures (one home).

Tan, Clévy, Laurent and Chaillet, *Calibration and Validation of XYΘ
Micropositioners with Vision*. Sizes of the protocol (§II-B, §IV), the camera
and sphere of the bench (§III-A, §IV), and the identified parameters and ISO 9283
figures it reports (Tables II, III, IV; Figs. 11, 12). Everything that defaults to
"what the paper did" takes it from here. No ROS import.
"""

from __future__ import annotations

import math

from xyt_core.model.kinematics import CameraParameters, KinematicParameters

__all__ = [
    "CLASSICAL_CENTRE_M",
    "CLASSICAL_MEASUREMENTS",
    "CLASSICAL_SIDE_M",
    "CLASSICAL_SQUARES",
    "IMAGE_CENTRE_PX",
    "IMAGE_HEIGHT_PX",
    "IMAGE_SIZE",
    "IMAGE_WIDTH_PX",
    "PAPER_AP_UM",
    "PAPER_CAMERA",
    "PAPER_CLASSICAL_KINEMATICS",
    "PAPER_CLASSICAL_POINTS_PX",
    "PAPER_FIGURES",
    "PAPER_RP_UM",
    "PAPER_SELF_CALIBRATION",
    "PAPER_SELF_POINTS_M",
    "SELF_CALIBRATION_POSES",
    "SELF_CALIBRATION_STEP_RAD",
    "SPHERE_DIAMETER_M",
]

# -- the bench ---------------------------------------------------------------------------

IMAGE_WIDTH_PX = 1024
IMAGE_HEIGHT_PX = 768
#: (width, height) of the camera's image [px]
IMAGE_SIZE = (IMAGE_WIDTH_PX, IMAGE_HEIGHT_PX)
#: Image centre; pixel coordinates have their origin at the centre of the top-left pixel.
IMAGE_CENTRE_PX = ((IMAGE_WIDTH_PX - 1) / 2, (IMAGE_HEIGHT_PX - 1) / 2)
#: Diameter of the glass microsphere used as tool tip (paper §IV).
SPHERE_DIAMETER_M = 200.9e-6

# -- the protocol ------------------------------------------------------------------------

#: Self-calibration (§II-B): 72 poses, Θ 5° apart.
SELF_CALIBRATION_POSES = 72
SELF_CALIBRATION_STEP_RAD = math.radians(5.0)
#: Classical calibration (§IV): 1081 measurements on five concentric squares.
CLASSICAL_MEASUREMENTS = 1081
CLASSICAL_SQUARES = 5
#: Side of the largest square [m]; the others are 4/5, 3/5, 2/5, 1/5 of it.
CLASSICAL_SIDE_M = 300e-6
#: Joint-space centre (X, Y) of the squares [m]; with PAPER_CAMERA the tool tip is
#: then near the image centre.
CLASSICAL_CENTRE_M = (300e-6, 210e-6)

# Table IV: test points P1..P5 (centre, then the four corners).
PAPER_SELF_POINTS_M: tuple[tuple[float, float], ...] = tuple(
    (a * 1e-6, b * 1e-6) for a, b in ((200, 150), (360, 270), (360, 30), (40, 30), (40, 270))
)
PAPER_CLASSICAL_POINTS_PX: tuple[tuple[float, float], ...] = (
    (500.0, 350.0),
    (340.0, 470.0),
    (340.0, 230.0),
    (660.0, 230.0),
    (660.0, 470.0),
)

# -- the published figures ---------------------------------------------------------------

#: Table II of the paper: self-calibration with 72 measurements.
PAPER_SELF_CALIBRATION = KinematicParameters(gamma=-0.0096, length=86.9e-6, tau=4.310)
#: Table III of the paper: classical calibration with 1081 measurements (kinematic part).
PAPER_CLASSICAL_KINEMATICS = KinematicParameters(gamma=-0.006, length=17.027e-6, tau=2.530)
#: Table III (ζ, u0, v0) and §III-A (λ = 0.9379 µm/pixel) of the paper.
PAPER_CAMERA = CameraParameters(scale=0.9379e-6, zeta=-0.025, u0=841.093, v0=157.548)
#: ISO 9283 accuracy and repeatability of each model (Figs. 11, 12) [µm].
PAPER_AP_UM = {"self": 3.0, "classical": 5.0}
PAPER_RP_UM = {"self": 0.8, "classical": 0.5}

#: The figures by method, for the tables (Tables II, III; §III-A; Figs. 11, 12).
PAPER_FIGURES: dict[str, dict[str, float]] = {
    "self": {
        "gamma": PAPER_SELF_CALIBRATION.gamma,
        "length": PAPER_SELF_CALIBRATION.length,
        "tau": PAPER_SELF_CALIBRATION.tau,
        "AP_um": PAPER_AP_UM["self"],
        "RP_um": PAPER_RP_UM["self"],
    },
    "classical": {
        "gamma": PAPER_CLASSICAL_KINEMATICS.gamma,
        "length": PAPER_CLASSICAL_KINEMATICS.length,
        "tau": PAPER_CLASSICAL_KINEMATICS.tau,
        "zeta": PAPER_CAMERA.zeta,
        "u0": PAPER_CAMERA.u0,
        "v0": PAPER_CAMERA.v0,
        "AP_um": PAPER_AP_UM["classical"],
        "RP_um": PAPER_RP_UM["classical"],
    },
    "scale": {"scale": PAPER_CAMERA.scale},
}
