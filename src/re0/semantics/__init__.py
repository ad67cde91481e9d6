"""re0.semantics stage."""
