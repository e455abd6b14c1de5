"""identification: see docs/architecture.md."""
