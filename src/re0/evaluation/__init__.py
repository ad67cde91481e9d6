"""re0.evaluate stage."""
