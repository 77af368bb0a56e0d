"""desim."""
