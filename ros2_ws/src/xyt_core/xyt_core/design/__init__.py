"""design: see docs/architecture.md."""
