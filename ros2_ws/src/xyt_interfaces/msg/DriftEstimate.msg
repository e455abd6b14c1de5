# One estimate of the calibration's drift (xyt_core.protocol.drift), published on
# /xyt_calibration/drift after each re-anchor or drift check (latched history).
std_msgs/Header header     # stamp: when the poses were measured
string source              # "reanchor", "check" or "sequence"
string[] components        # d_x, d_y [m] tool offset in the table frame; du0, dv0 [px]
float64[] offset           # the drift against the active calibration, per component
float64[] covariance       # row-major covariance of offset
float64 tool_drift_m       # [m] |d|
float64 tool_drift_sigma_m # [m]
float64 image_drift_px     # [px] |(du0, dv0)|
float64 tip_shift_m        # [m] the tool tip's shift at the reference Theta
float64 tip_shift_sigma_m  # [m]
float64 temperature_k      # [K] NaN when no temperature topic
