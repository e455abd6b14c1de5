# A calibration of the XYTheta micropositioner and its camera (paper eqs. 1, 8).
# Published latched (TRANSIENT_LOCAL) on /xyt_calibration/calibration.

string METHOD_NONE=none
string METHOD_SELF=self
string METHOD_CLASSICAL=classical

std_msgs/Header header     # stamp: time the calibration was identified
string method              # none | self | classical
float64 gamma              # [rad] deviation of the X-Y axes from perpendicular
float64 length             # [m] L, tool tip distance from the Theta rotation centre
float64 tau                # [rad] direction of the tool tip in the rotary stage frame
float64 scale              # [m/px] lambda, image scale factor (eq. 7)
float64 zeta               # [rad] rotation of the image frame w.r.t. the robot frame (eq. 8)
float64 u0                 # [px] image position of the robot frame origin, column (eq. 8)
float64 v0                 # [px] image position of the robot frame origin, row (eq. 8)
string[] parameter_names   # identified parameters, in the order of std_dev and covariance
float64[] std_dev          # standard deviations, SI units (m, rad) or px, per parameter_names
float64[] covariance       # row-major n x n covariance of the identified parameters
float64 residual_rms_m     # [m] RMS residual in the robot frame (self) or converted with lambda (classical)
float64 residual_rms_px    # [px] RMS residual in the image (classical; NaN for self)
uint32 measurement_count   # number of measurements used
string identifiability     # "ok" or a warning naming the parameters the data cannot separate
string dataset_path        # dataset (CSV or bag) the parameters were identified from

# Extensions (appended: a client reading the fields above is unaffected).
string model_version       # "" = the plain model; else the extended model's version
string[] term_names        # extended terms' coefficients (extended_model), ...
float64[] term_values      # ... their values (SI units or px) ...
float64[] term_std_dev     # ... and standard deviations
string[] drift_components  # drift state (d_x, d_y [m], du0, dv0 [px]) ...
float64[] drift_offset     # ... its current estimate, applied by FK, IK and MoveToolTip ...
float64[] drift_covariance # ... row-major covariance
uint32 drift_observations  # re-anchors the drift model holds
