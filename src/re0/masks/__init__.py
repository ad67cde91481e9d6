"""re0.masks stage."""
