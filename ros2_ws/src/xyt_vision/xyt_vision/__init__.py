"""xyt_vision."""
