"""xyt_driver."""
