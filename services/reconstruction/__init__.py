"""reconstruction service."""
