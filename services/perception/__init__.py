"""perception service."""
