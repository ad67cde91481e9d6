"""re0.lift stage."""
