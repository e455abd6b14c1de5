"""xyt_calibration."""
